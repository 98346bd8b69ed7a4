//! Dense Levenberg–Marquardt for the calibration's small least-squares problems
//! (tens of parameters, thousands of residuals), with a forward-difference Jacobian.

use nalgebra::{DMatrix, DVector};

/// The outcome of a minimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub params: Vec<f64>,
    /// Root mean square of the residuals at `params`.
    pub rms: f64,
    pub iterations: usize,
}

/// Minimises ‖f(p)‖² over the parameters whose `free` flag is set, from `p0`.
pub fn minimise(
    p0: &[f64],
    free: &[bool],
    max_iterations: usize,
    f: impl Fn(&[f64]) -> Vec<f64>,
) -> Fit {
    let idx: Vec<usize> = (0..p0.len()).filter(|&i| free[i]).collect();
    let mut p = p0.to_vec();
    let mut r = DVector::from_vec(f(&p));
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        let m = r.len();
        let mut jac = DMatrix::<f64>::zeros(m, idx.len());
        for (c, &i) in idx.iter().enumerate() {
            let h = 1e-7 * p[i].abs().max(1e-2);
            let mut q = p.clone();
            q[i] += h;
            let rq = f(&q);
            for k in 0..m {
                jac[(k, c)] = (rq[k] - r[k]) / h;
            }
        }
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let g = &jt * &r;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for d in 0..idx.len() {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let mut q = p.clone();
            for (c, &i) in idx.iter().enumerate() {
                q[i] += step[c];
            }
            let rq = DVector::from_vec(f(&q));
            let cq = rq.norm_squared();
            if cq.is_finite() && cq < cost {
                let small = (cost - cq) < 1e-12 * cost.max(1e-300);
                p = q;
                r = rq;
                cost = cq;
                lambda = (lambda * 0.3).max(1e-12);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Fit {
        rms: (cost / r.len().max(1) as f64).sqrt(),
        params: p,
        iterations: it,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn fits_an_exponential() {
        let xs: Vec<f64> = (0..30).map(|i| i as f64 * 0.1).collect();
        let ys: Vec<f64> = xs.iter().map(|x| 2.5 * (-1.3 * x).exp() + 0.4).collect();
        let fit = super::minimise(&[1.0, -0.5, 0.0], &[true; 3], 100, |p| {
            xs.iter()
                .zip(&ys)
                .map(|(x, y)| p[0] * (p[1] * x).exp() + p[2] - y)
                .collect()
        });
        assert!(fit.rms < 1e-8, "{fit:?}");
        assert!((fit.params[0] - 2.5).abs() < 1e-6 && (fit.params[1] + 1.3).abs() < 1e-6);
        // a fixed parameter stays put
        let fit = super::minimise(&[1.0, -1.3, 0.4], &[true, false, false], 100, |p| {
            xs.iter()
                .zip(&ys)
                .map(|(x, y)| p[0] * (p[1] * x).exp() + p[2] - y)
                .collect()
        });
        assert_eq!(fit.params[1], -1.3);
        assert!((fit.params[0] - 2.5).abs() < 1e-6);
    }
}

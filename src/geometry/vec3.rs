//! Arithmetic on plain `[f64; 3]` points and directions, one definition each (the stages
//! keep geometry as arrays; nalgebra's `Vector3` serves where matrices and transforms are).
//!
//! - `add`, `sub`, `scale`, `axpy(a, t, d)` = a + t·d
//! - `dot`, `cross`
//! - `norm(a)` = |a| (a length; never a unit vector), `dist(a, b)` = |a − b|
//! - `unit(a)` = a / max(|a|, 10⁻³⁰⁰) and `unit_recip(a)` = a · (1 / max(|a|, 10⁻³⁰⁰)): the
//!   same direction, rounded differently in the last bit; each stage keeps the one its
//!   recorded outputs were computed with (`verify --recompute` compares bit for bit).

pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|v| v * s)
}
pub fn axpy(a: [f64; 3], t: f64, d: [f64; 3]) -> [f64; 3] {
    [a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2]]
}
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
pub fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}
pub fn unit(a: [f64; 3]) -> [f64; 3] {
    let l = norm(a).max(1e-300);
    a.map(|v| v / l)
}
pub fn unit_recip(a: [f64; 3]) -> [f64; 3] {
    scale(a, 1.0 / norm(a).max(1e-300))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn identities() {
        let (a, b) = ([1.0, 2.0, 2.0], [0.0, 0.0, 1.0]);
        assert_eq!(norm(a), 3.0);
        assert_eq!(dist(a, b), norm(sub(a, b)));
        assert_eq!(dot(cross(a, b), a), 0.0);
        assert_eq!(axpy(a, 2.0, b), add(a, scale(b, 2.0)));
        for u in [unit(a), unit_recip(a)] {
            assert!((norm(u) - 1.0).abs() < 1e-15);
        }
        assert_eq!(unit([0.0; 3]), [0.0; 3]);
    }
}

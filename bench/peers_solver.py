"""Solver peers (run by bench/run): the same skin net read from the archive with h5py,
the same case (bench/solver.rs wrote case.json: fixed nodes, prescribed positions,
regularisation weight, tolerance), the same energy

    E = sum k/2 (|x_b - x_a| - d)^2 + w/2 sum_i |L x_i - L x0_i|^2,   L x_i = x_i - mean(nbrs),

solved with scipy's L-BFGS-B and with Newton's method (definiteness fix: compressed springs
keep only their axial stiffness; Hessian factored by CHOLMOD through scikit-sparse<0.5;
backtracking line search). Stop: the largest node force <= tol * mean(k) * mean(rest), as
ours. Prints one JSON object per line with the time, the iterations, the residual, the
energy and how far the answer is from our equilibrium at a tolerance of 1e-6.

Usage: python bench/peers_solver.py OUT_DIR OURS.jsonl
"""

import json
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import scipy
import scipy.optimize
import scipy.sparse as sp


def load(out):
    case = json.loads((out / "case.json").read_text())
    with h5py.File(case["archive"], "r") as f:
        g = f["skin/net"]
        nodes = g["nodes"][...].astype(np.float64)
        springs = g["springs"][...].astype(np.int64)
        rest = g["rest"][...].astype(np.float64)
        k = g["k"][...].astype(np.float64)
    return case, nodes, springs, rest, k


class Problem:
    def __init__(self, case, nodes, springs, rest, k):
        n = len(nodes)
        self.n = n
        self.a, self.b = springs[:, 0], springs[:, 1]
        self.rest, self.k = rest, k
        self.w = float(case["weight"])
        fixed = np.zeros(n, bool)
        fixed[case["fixed"]] = True
        self.fixed = fixed
        self.free = np.flatnonzero(~fixed)
        x = nodes.copy()
        x[case["fixed"]] = np.asarray(case["fixed_positions"], np.float64)
        self.start = x
        # the Laplacian L = I - D^-1 A over the springs' adjacency
        adj = sp.coo_matrix((np.ones(2 * len(springs)), (np.r_[self.a, self.b], np.r_[self.b, self.a])), shape=(n, n)).tocsr()
        adj.data[:] = 1.0
        deg = np.asarray(adj.sum(axis=1)).ravel()
        self.L = (sp.identity(n, format="csr") - sp.diags(1.0 / np.maximum(deg, 1)) @ adj).tocsr()
        self.LtL = (self.L.T @ self.L).tocsr()
        self.lap0 = self.L @ nodes
        self.scale = k.mean() * rest.mean()
        self.tol = float(case["tol"])

    def full(self, z):
        x = self.start.copy()
        x[self.free] = z.reshape(-1, 3)
        return x

    def energy_grad(self, z):
        x = self.full(z)
        d = x[self.b] - x[self.a]
        l = np.linalg.norm(d, axis=1)
        e = 0.5 * np.sum(self.k * (l - self.rest) ** 2)
        c = np.where(l > 1e-12, self.k * (l - self.rest) / np.maximum(l, 1e-300), 0.0)
        f = d * c[:, None]
        g = np.zeros_like(x)
        np.add.at(g, self.a, -f)
        np.add.at(g, self.b, f)
        r = self.L @ x - self.lap0
        e += 0.5 * self.w * np.sum(r * r)
        g += self.w * (self.L.T @ r)
        return e, g[self.free].ravel()

    def residual(self, grad):
        return np.linalg.norm(grad.reshape(-1, 3), axis=1).max() / self.scale

    def hessian(self, z):
        """Spring Hessian with compressed springs' transverse part dropped (PSD), plus w LtL,
        over the free coordinates."""
        x = self.full(z)
        d = x[self.b] - x[self.a]
        l = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        u = d / l[:, None]
        alpha = np.maximum(1.0 - self.rest / l, 0.0)  # transverse factor, clamped
        blocks = self.k[:, None, None] * (alpha[:, None, None] * np.eye(3) + (1 - alpha)[:, None, None] * (u[:, :, None] * u[:, None, :]))
        n = self.n
        ia = (3 * self.a[:, None] + np.arange(3))
        ib = (3 * self.b[:, None] + np.arange(3))
        rows, cols, vals = [], [], []
        for (p, q, sgn) in ((ia, ia, 1.0), (ib, ib, 1.0), (ia, ib, -1.0), (ib, ia, -1.0)):
            rows.append(np.repeat(p, 3, axis=1).ravel())
            cols.append(np.tile(q, (1, 3)).ravel())
            vals.append((sgn * blocks).ravel())
        H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n)).tocsc()
        H = H + sp.kron(self.w * self.LtL, sp.identity(3), format="csc")
        dofs = (3 * self.free[:, None] + np.arange(3)).ravel()
        return H[dofs][:, dofs].tocsc()


def lbfgs(pb):
    z0 = pb.start[pb.free].ravel()
    it = [0]

    def cb(_):
        it[0] += 1

    # scipy bounds each gradient component; |force| <= tol*scale is met with gtol/sqrt(3)
    r = scipy.optimize.minimize(
        pb.energy_grad, z0, jac=True, method="L-BFGS-B", callback=cb,
        options={"maxiter": 100000, "maxfun": 200000, "gtol": pb.tol * pb.scale / np.sqrt(3), "ftol": 0.0, "maxcor": 8},
    )
    return r.x, it[0]


def newton(pb):
    from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze

    z = pb.start[pb.free].ravel()
    e, g = pb.energy_grad(z)
    factor = None
    pattern = None
    it = 0
    while pb.residual(g) > pb.tol and it < 500:
        H = pb.hessian(z)
        H.sum_duplicates()
        # the symbolic analysis is reused while the pattern stays the same
        if pattern is None or not (np.array_equal(pattern[0], H.indptr) and np.array_equal(pattern[1], H.indices)):
            factor = analyze(H)
            pattern = (H.indptr.copy(), H.indices.copy())
        # definiteness fix: a shift, grown tenfold until the factorization succeeds
        beta = 1e-8 * pb.k.mean()
        while True:
            try:
                factor.cholesky_inplace(H, beta=beta)
                break
            except CholmodNotPositiveDefiniteError:
                beta *= 10.0
        step = -factor(g)
        slope = g @ step
        t = 1.0
        while True:
            e_new, g_new = pb.energy_grad(z + t * step)
            if e_new <= e + 1e-4 * t * slope or t < 1e-10:
                break
            t *= 0.5
        z, e, g = z + t * step, e_new, g_new
        it += 1
    return z, it


def main():
    out = Path(sys.argv[1])
    ours = [json.loads(l) for l in Path(sys.argv[2]).read_text().splitlines() if l.startswith("{")]
    ours_net = next(o for o in ours if o.get("bench") == "solver" and o["model"] == "net" and o["method"] == "lbfgs")
    # our net's equilibrium at a tolerance of 1e-6
    reference = np.fromfile(out / ours_net["reference_file"], dtype="<f8").reshape(-1, 3)
    case, nodes, springs, rest, k = load(out)
    pb = Problem(case, nodes, springs, rest, k)
    for name, fn in (("scipy_lbfgs", lbfgs), ("cholmod_newton", newton)):
        t = time.perf_counter()
        z, iterations = fn(pb)
        secs = time.perf_counter() - t
        e, g = pb.energy_grad(z)
        x = pb.full(z)
        apart = np.linalg.norm(x - reference, axis=1)
        print(json.dumps({
            "bench": "solver", "impl": name, "model": "net", "start": "pushed", "threads": 1, "nodes": pb.n,
            "springs": len(springs), "seconds": round(secs, 4), "iterations": int(iterations),
            "residual": float(pb.residual(g)), "energy": float(e),
            "converged": bool(pb.residual(g) <= pb.tol),
            "apart_from_reference_max_mm": round(float(apart.max()), 4),
            "apart_from_reference_median_mm": round(float(np.median(apart)), 5),
            "scipy": scipy.__version__,
        }), flush=True)


if __name__ == "__main__":
    main()

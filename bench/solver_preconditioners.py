"""Which preconditioner would cut the solver's L-BFGS iterations? (an experiment, not run by
bench/run; its results are in docs/pipeline.md, "Speed").

The solver bench's case (bench/solver.rs wrote OUT_DIR/case.json: the VHF phantom's skin net at
3.5 mm, knee rows and sole fixed, 37 calf nodes pushed 20 mm, w = 1 k, tol 1e-3), solved by a
numpy copy of our L-BFGS (8 pairs, the initial inverse Hessian a preconditioner, a step moving
no node more than half the mean rest length, Armijo backtracking) with each preconditioner:

  K0      the springs' rest stiffness sum k A^T A, one scalar matrix for x, y and z (ours);
  H_rest  the exact rest Hessian: each spring's axial stiffness k u u^T (3 x 3 blocks) plus the
          regularisation's w L^T L;
  split   node normals n (area-weighted): tangential part T K0^-1 T, normal part N B^-1 N^T
          with B = N^T H_rest N exact (membrane and bending of normal motion);

and K0 again from a warm start, the K0-harmonic extension of the push (u_free = -K_ff^-1 K_fc u_c).
Prints iterations, energy, residual and seconds per run.

Usage: python bench/solver_preconditioners.py OUT_DIR [K0 H_rest split harmonic]
"""

import sys
import time
from pathlib import Path

import h5py
import numpy as np
import scipy.sparse as sp
from sksparse.cholmod import cholesky

sys.path.insert(0, str(Path(__file__).parent))
from peers_solver import Problem, load  # noqa: E402


def axial_hessian(pb, x, k):
    """Springs' axial stiffness at x (3n x 3n) plus w L^T L."""
    a, b, n = pb.a, pb.b, pb.n
    d = x[b] - x[a]
    u = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    blocks = k[:, None, None] * (u[:, :, None] * u[:, None, :])
    ia, ib = 3 * a[:, None] + np.arange(3), 3 * b[:, None] + np.arange(3)
    rows, cols, vals = [], [], []
    for p, q, s in ((ia, ia, 1.0), (ib, ib, 1.0), (ia, ib, -1.0), (ib, ia, -1.0)):
        rows.append(np.repeat(p, 3, axis=1).ravel())
        cols.append(np.tile(q, (1, 3)).ravel())
        vals.append((s * blocks).ravel())
    H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n)).tocsr()
    return H + sp.kron(pb.w * pb.LtL, sp.identity(3), format="csr")


def lbfgs(pb, z0, P, m=8, maxit=5000):
    hbar = pb.rest.mean()
    z = z0.copy()
    e, g = pb.energy_grad(z)
    hist, it = [], 0
    while pb.residual(g) > pb.tol and it < maxit:
        q, al = g.copy(), []
        for s, y, rho in reversed(hist):
            a = rho * (s @ q)
            q -= a * y
            al.append(a)
        q = P(q.reshape(-1, 3)).ravel()
        for (s, y, rho), a in zip(hist, reversed(al)):
            q += (a - rho * (y @ q)) * s
        slope = -g @ q
        if slope >= 0:
            hist = []
            q = P(g.reshape(-1, 3)).ravel()
            slope = -g @ q
        t = min(1.0, 0.5 * hbar / np.linalg.norm(q.reshape(-1, 3), axis=1).max())
        while True:
            e2, g2 = pb.energy_grad(z - t * q)
            if e2 <= e + 1e-4 * t * slope or t < 1e-10:
                break
            t *= 0.5
        s, y = -t * q, g2 - g
        if s @ y > 1e-300:
            hist.append((s, y, 1.0 / (s @ y)))
            hist = hist[-m:]
        z, e, g = z - t * q, e2, g2
        it += 1
    return it, e, pb.residual(g)


def main():
    out = Path(sys.argv[1])
    which = sys.argv[2:] or ["K0", "H_rest", "harmonic", "split"]
    case, nodes, springs, rest, k = load(out)
    with h5py.File(case["archive"], "r") as f:
        faces = f["skin/net/faces"][...].astype(np.int64)
    pb = Problem(case, nodes, springs, rest, k)
    free, fixed = pb.free, np.flatnonzero(pb.fixed)
    nf, shift = len(free), 1e-9 * k.max()
    a, b = pb.a, pb.b
    K = sp.coo_matrix((np.r_[k, k, -k, -k], (np.r_[a, b, a, b], np.r_[a, b, b, a])), shape=(pb.n, pb.n)).tocsr()
    FK = cholesky((K[free][:, free] + shift * sp.identity(nf)).tocsc())
    H = axial_hessian(pb, nodes, k)
    fd = (3 * free[:, None] + np.arange(3)).ravel()
    Hff = H[fd][:, fd].tocsc()
    z0 = pb.start[free].ravel()
    for name in which:
        t = time.perf_counter()
        start = z0
        if name in ("K0", "harmonic"):
            P = FK
            if name == "harmonic":
                uc = pb.start[fixed] - nodes[fixed]
                start = (nodes[free] - FK(K[free][:, fixed] @ uc)).ravel()
        elif name == "H_rest":
            FH = cholesky(Hff + shift * sp.identity(3 * nf, format="csc"))
            P = lambda g: FH(g.ravel()[:, None])[:, 0].reshape(-1, 3)  # noqa: E731
        elif name == "split":
            fn = np.cross(nodes[faces[:, 1]] - nodes[faces[:, 0]], nodes[faces[:, 2]] - nodes[faces[:, 0]])
            vn = np.zeros_like(nodes)
            for j in range(3):
                np.add.at(vn, faces[:, j], fn)
            N = (vn / np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None])[free]
            Nm = sp.coo_matrix((N.ravel(), (np.arange(3 * nf), np.repeat(np.arange(nf), 3))), shape=(3 * nf, nf)).tocsc()
            FB = cholesky((Nm.T @ Hff @ Nm + shift * sp.identity(nf)).tocsc())

            def P(g, N=N, FB=FB):
                tang = lambda v: v - N * np.sum(N * v, axis=1)[:, None]  # noqa: E731
                return tang(FK(tang(g))) + N * FB(np.sum(N * g, axis=1)[:, None])
        else:
            raise SystemExit(f"unknown preconditioner {name}")
        it, e, res = lbfgs(pb, start, P)
        print(f"{name}: {it} iterations, energy {e:.6f}, residual {res:.2e}, {time.perf_counter() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()

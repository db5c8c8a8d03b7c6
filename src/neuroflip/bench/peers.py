"""The peers our PCG is measured against: scipy's CG and pyamg's smoothed-aggregation CG.

``scipy_cg`` and ``pyamg_cg`` solve A x = b on an assembled matrix; ``ScipyCGSolver`` and
``PyAMGSolver`` put them behind the simulator's solver interface, so they can solve the
identical systems of a bench and also run in the loop. Both assemble A = -L as a scipy CSR
matrix each step (the mask changes every step) and solve A p = -d_hat to a relative
residual ``tol``; pyamg builds its hierarchy each step too: its setup is part of the cost a
simulator would pay. ``compare_peers`` times all three on identical systems.
"""

from __future__ import annotations

import time

import numpy as np

from neuroflip.bench.timing import median, timed
from neuroflip.sim.poisson import project_out_mean
from neuroflip.sim.solvers import PCGSolver, PressureSolver


def csr_matrix(system):
    """A = -L of the system as a scipy CSR matrix (symmetric positive definite)."""
    import scipy.sparse as sp

    data, idx, ptr = system.matrix_csr()
    return sp.csr_matrix((data, idx, ptr), shape=(system.n, system.n))


def scipy_cg(A, b, tol, max_iters, x0=None):
    """Unpreconditioned CG to a relative residual tol -> (x, iterations)."""
    import scipy.sparse.linalg as spla

    count = [0]

    def cb(_):
        count[0] += 1

    x, _info = spla.cg(A, b, x0=x0, rtol=tol, atol=0.0, maxiter=max_iters, callback=cb)
    return x, count[0]


def pyamg_cg(A, b, tol, max_iters, x0=None):
    """Smoothed-aggregation setup, then CG preconditioned by it -> (x, iterations)."""
    import pyamg

    ml = pyamg.smoothed_aggregation_solver(A, symmetry="symmetric")
    residuals = []
    x = ml.solve(b, x0=x0, tol=tol, accel="cg", maxiter=max_iters, residuals=residuals)
    return x, max(len(residuals) - 1, 0)


class _MatrixPeer(PressureSolver):
    """A peer behind the solver interface: assemble A = -L, call ``method`` (A, b, tol,
    max_iters, x0) -> (x, iterations), and fix the closed regions' mean like our PCG."""

    method = None
    default_max_iters = 0

    def __init__(self, tol=1e-5, max_iters=None, warm_start=False):
        self.tol, self.warm_start = float(tol), bool(warm_start)
        self.max_iters = int(self.default_max_iters if max_iters is None else max_iters)

    def _solve(self, system, x0):
        x, iters = self.method(csr_matrix(system), -system.d_hat, self.tol, self.max_iters, x0)
        x = np.ascontiguousarray(x, dtype=np.float64)
        if system.has_singular:  # the closed regions' nullspace: fix their mean to 0
            project_out_mean(x, system.label, system.singular, system.counts)
        res = system.relative_residual(x)
        return x, iters, res, res <= self.tol * 1.0001


class ScipyCGSolver(_MatrixPeer):
    """scipy.sparse.linalg.cg, unpreconditioned."""

    name = "scipy_cg"
    method = staticmethod(scipy_cg)
    default_max_iters = 20000


class PyAMGSolver(_MatrixPeer):
    """pyamg smoothed aggregation as a CG preconditioner (setup + solve every step)."""

    name = "pyamg"
    method = staticmethod(pyamg_cg)
    default_max_iters = 500


def compare_peers(systems, tol, repeats, pause_s=0.5):
    """Our MIC(0)-PCG against scipy CG and pyamg SA-CG on identical systems, all to tol;
    the peers' times leave out the matrix assembly (theirs to share, not ours to count).
    Each solver runs on every system in a block of its own, after a pause of ``pause_s``:
    a solver's threads (numba's, the BLAS's) spin on the cores for a while after it
    returns, and one timed right after another ran 1.3-1.6x slower here (R = 80, ours:
    7.0 ms fresh, 11.0 right after scipy CG, 7.7 after a 0.5 s pause)."""
    # (peers would need the nullspace treatment too; keep it fair)
    systems = [s for s in systems if not s.has_singular]
    ours = PCGSolver(tol=tol)
    mats = [(csr_matrix(s), -s.d_hat) for s in systems]

    def block(run):
        time.sleep(pause_s)
        return [timed(lambda i=i: run(i), repeats) for i in range(len(systems))]

    mine = block(lambda i: ours.solve(systems[i]))
    sc = block(lambda i: scipy_cg(*mats[i], tol, 20000))
    amg = block(lambda i: pyamg_cg(*mats[i], tol, 500))
    out = []
    for s, (ms_ours, r), (ms_sc, (x_sc, it_sc)), (ms_amg, (x_amg, it_amg)) in zip(
            systems, mine, sc, amg):
        out.append({
            "unknowns": s.n,
            "ours_ms": ms_ours, "ours_iters": r.iterations, "ours_residual": r.residual,
            "scipy_cg_ms": ms_sc, "scipy_cg_iters": it_sc,
            "scipy_cg_residual": s.relative_residual(x_sc),
            "pyamg_ms": ms_amg, "pyamg_iters": it_amg,
            "pyamg_residual": s.relative_residual(x_amg),
        })
    return out


def speedups(peers):
    """Median speedup of our PCG over each peer."""
    return {"speedup_vs_scipy_cg": median([p["scipy_cg_ms"] / p["ours_ms"] for p in peers]),
            "speedup_vs_pyamg": median([p["pyamg_ms"] / p["ours_ms"] for p in peers])}

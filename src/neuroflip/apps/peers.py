"""The peers our PCG is measured against, behind the simulator's solver interface, so they
can solve the identical systems of a bench and also run in the loop.

Both assemble A = -L as a scipy CSR matrix each step (the mask changes every step) and
solve A p = -d_hat to a relative residual ``tol``. pyamg builds its smoothed-aggregation
hierarchy each step too: its setup is part of the cost a simulator would pay.
"""

from __future__ import annotations

import numpy as np

from neuroflip.sim.poisson import project_out_mean
from neuroflip.sim.solvers import PressureSolver


def _matrix(system):
    import scipy.sparse as sp

    data, idx, ptr = system.matrix_csr()
    return sp.csr_matrix((data, idx, ptr), shape=(system.n, system.n))


def _finish(system, x, iters, tol):
    x = np.ascontiguousarray(x, dtype=np.float64)
    if system.has_singular:  # the closed regions' nullspace: fix their mean to 0
        project_out_mean(x, system.label, system.singular, system.counts)
    res = system.relative_residual(x)
    return x, iters, res, res <= tol * 1.0001


class ScipyCGSolver(PressureSolver):
    """scipy.sparse.linalg.cg, unpreconditioned."""

    name = "scipy_cg"

    def __init__(self, tol=1e-5, max_iters=20000, warm_start=False):
        self.tol, self.max_iters, self.warm_start = float(tol), int(max_iters), bool(warm_start)

    def _solve(self, system, x0):
        import scipy.sparse.linalg as spla

        count = [0]

        def cb(_):
            count[0] += 1

        x, _info = spla.cg(_matrix(system), -system.d_hat, x0=x0, rtol=self.tol, atol=0.0,
                           maxiter=self.max_iters, callback=cb)
        return _finish(system, x, count[0], self.tol)


class PyAMGSolver(PressureSolver):
    """pyamg smoothed aggregation as a CG preconditioner (setup + solve every step)."""

    name = "pyamg"

    def __init__(self, tol=1e-5, max_iters=500, warm_start=False):
        self.tol, self.max_iters, self.warm_start = float(tol), int(max_iters), bool(warm_start)

    def _solve(self, system, x0):
        import pyamg

        ml = pyamg.smoothed_aggregation_solver(_matrix(system), symmetry="symmetric")
        residuals = []
        x = ml.solve(-system.d_hat, x0=x0, tol=self.tol, accel="cg", maxiter=self.max_iters,
                     residuals=residuals)
        return _finish(system, x, max(len(residuals) - 1, 0), self.tol)

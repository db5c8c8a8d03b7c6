"""Pressure solvers behind one interface.

Every solver takes one step's :class:`PoissonSystem` and an optional initial
guess (per FLUID cell) and returns a :class:`SolveResult`: p_hat per FLUID cell
(dimensionless), iterations, the final relative residual
||d_hat - L p|| / ||d_hat|| and wall time. ``needs`` names the extra fields a
solver wants the system to carry (the NN solver asks for phi, u_star, ...);
the classical solvers need none, so none are built for them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from neuroflip.sim.errors import ConfigError
from neuroflip.sim.poisson import (
    PoissonSystem,
    laplacian_at,
    norm2,
    project_out_mean,
)


@dataclass
class SolveResult:
    p: np.ndarray  # p_hat per FLUID cell
    iterations: int
    residual: float
    ms: float
    converged: bool = True
    fallback: bool = False  # a learned solver handed this step to PCG
    corrected: bool = False  # a guarded learned solver corrected this step with PCG


class PressureSolver:
    """Base class: subclasses implement ``_solve``; ``solve`` times it."""

    name = "base"
    needs: frozenset = frozenset()
    # whether it reads the level set's distances away from the surface (the simulator's
    # live phi): False (the step then sweeps the surface cells only), "inside" (the
    # liquid's side: the step sweeps that side only) or True (every distance)
    reads_phi = False
    warm_start = False
    # whether it solves to a tolerance (sim.volume_mode=auto corrects the volume through
    # the velocity for such a solver, by moving the particles for any other)
    exact = False

    def solve(self, system: PoissonSystem, x0: np.ndarray | None = None) -> SolveResult:
        t0 = time.perf_counter()
        if system.n == 0:
            return SolveResult(np.zeros(0), 0, 0.0, 0.0)
        p, iters, res, ok = self._solve(system, x0)
        return SolveResult(p, iters, res, (time.perf_counter() - t0) * 1e3, ok)

    def _solve(self, system, x0):  # pragma: no cover - abstract
        raise NotImplementedError


# ---------------------------------------------------------------- MIC(0)-PCG


@njit(cache=True)
def mic0_factor(nbr, diag, tau, sigma):
    """Modified incomplete Cholesky, level 0 (Bridson 2015, Fluid Simulation, ch. 5).

    A has diag k_c and -1 between FLUID neighbours, so A_plus(x) = -1 where x has a
    FLUID +i (+j, +k) neighbour. Returns precon = 1 / sqrt(e) per cell. The -k
    neighbour's value, the last term and the chain's link, is carried in a register where
    it is the cell before (as in ``mic0_apply``; the same bits, 303 -> 256 us at 19k cells).
    """
    n = diag.shape[0]
    precon = np.zeros(n)
    last = 0.0  # precon[c - 1]
    for c in range(n):
        if diag[c] == 0.0:
            last = 0.0
            continue
        e = diag[c]
        for a in range(3):  # lower neighbour along axis a: slot 2a
            m = nbr[c, 2 * a]
            if m < 0:
                continue
            # A_plus_a(m) = -1 since m -> c is a FLUID pair
            pm = last if (a == 2 and m == c - 1) else precon[m]
            e -= pm * pm
            other = 0.0
            for b in range(3):
                if b != a and nbr[m, 2 * b + 1] >= 0:
                    other += 1.0
            e -= tau * other * pm * pm
        if e < sigma * diag[c]:
            e = diag[c]
        last = 1.0 / np.sqrt(e)
        precon[c] = last
    return precon


@njit(cache=True)
def mic0_factor_reference(nbr, diag, tau, sigma):
    """``mic0_factor`` as written before 2026-12-22, every neighbour's value read from
    memory: the reference the test and ``scripts/issue12_mic0.py`` check it against (the
    same bits)."""
    precon = np.zeros(diag.shape[0])
    for c in range(diag.shape[0]):
        if diag[c] == 0.0:
            continue
        e = diag[c]
        for a in range(3):
            m = nbr[c, 2 * a]
            if m < 0:
                continue
            pm = precon[m]
            e -= pm * pm
            other = 0.0
            for b in range(3):
                if b != a and nbr[m, 2 * b + 1] >= 0:
                    other += 1.0
            e -= tau * other * pm * pm
        if e < sigma * diag[c]:
            e = diag[c]
        precon[c] = 1.0 / np.sqrt(e)
    return precon


@njit(cache=True)
def mic0_apply_reference(nbr, precon, r, z, q):
    """``mic0_apply`` as written before 2026-12-22, every neighbour's term read from memory,
    in the order -i, -j, -k (forward) and +i, +j, +k (backward): the reference the test and
    ``scripts/issue12_mic0.py`` check it against (the same bits)."""
    n = r.shape[0]
    for c in range(n):
        t = r[c]
        for a in range(3):
            m = nbr[c, 2 * a]
            if m >= 0:
                t += precon[m] * q[m]
        q[c] = t * precon[c]
    for c in range(n - 1, -1, -1):
        t = q[c]
        for a in range(3):
            m = nbr[c, 2 * a + 1]
            if m >= 0:
                t += precon[c] * z[m]
        z[c] = t * precon[c]


@njit(cache=True)
def mic0_apply(nbr, precon, r, z, q):
    """z = (L L^T)^-1 r with the MIC(0) factor: forward then backward substitution.

    Each substitution is a chain along k: a cell waits on the one before it in the
    numbering (its -k, then its +k neighbour, the last term of its sum). That neighbour's
    term is carried in a register (precon[c-1] * q[c-1] forward, z[c+1] backward), not
    stored and loaded again: the same operations in the same order, so the same bits, but
    no store-to-load wait in the chain (1.9x faster here, 200 -> 106 us at 19k cells).
    A -k / +k neighbour elsewhere in the numbering is read from memory as before."""
    n = r.shape[0]
    y = 0.0  # precon[c - 1] * q[c - 1]
    for c in range(n):
        t = r[c]
        for a in range(2):
            m = nbr[c, 2 * a]
            if m >= 0:
                t += precon[m] * q[m]  # - A_plus(m) * precon[m] * q[m], A_plus = -1
        m = nbr[c, 4]
        if m >= 0:
            t += y if m == c - 1 else precon[m] * q[m]
        pc = precon[c]
        qc = t * pc
        q[c] = qc
        y = pc * qc
    w = 0.0  # z[c + 1]
    for c in range(n - 1, -1, -1):
        t = q[c]
        pc = precon[c]
        for a in range(2):
            m = nbr[c, 2 * a + 1]
            if m >= 0:
                t += pc * z[m]
        m = nbr[c, 5]
        if m >= 0:
            t += pc * (w if m == c + 1 else z[m])
        zc = t * pc
        z[c] = zc
        w = zc


@njit(inline="always", cache=True)
def _row_A(p, nbr, diag, c):
    """(A p)[c] with A = -L (SPD)."""
    s = diag[c] * p[c]
    for d in range(6):
        m = nbr[c, d]
        if m >= 0:
            s -= p[m]
    return s


@njit(parallel=True, cache=True)
def _matvec_A(p, nbr, diag, out):
    """out = A p with A = -L (SPD)."""
    for c in prange(p.shape[0]):
        out[c] = _row_A(p, nbr, diag, c)


@njit(parallel=True, cache=True)
def _dot(a, b):
    s = 0.0
    for i in prange(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(parallel=True, cache=True)
def _axpy(alpha, x, y):
    for i in prange(x.shape[0]):
        y[i] += alpha * x[i]


@njit(parallel=True, cache=True)
def _xpby(x, beta, y):
    for i in prange(x.shape[0]):
        y[i] = x[i] + beta * y[i]


# The same on the calling thread alone, for ``pcg_kernel(serial=True)`` (its loop's
# matvec, updates and dots fused in two passes below): a task of a parallel region
# (sim/overlap.py) that called the parallel ones would start a nested team of threads for
# each (numba's omp layer enables nesting): more threads than cores, spinning at every
# barrier.
@njit(cache=True)
def _matvec_A_serial(p, nbr, diag, out):
    for c in range(p.shape[0]):
        out[c] = _row_A(p, nbr, diag, c)


@njit(cache=True)
def _dot_serial(a, b):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(cache=True)
def _xpby_serial(x, beta, y):
    for i in range(x.shape[0]):
        y[i] = x[i] + beta * y[i]


@njit(cache=True)
def _matvec_dot_serial(p, nbr, diag, out):
    """out = A p and returns p . out, in one pass (the serial matvec and dot's
    operations, in their order)."""
    s = 0.0
    for c in range(p.shape[0]):
        v = _row_A(p, nbr, diag, c)
        out[c] = v
        s += p[c] * v
    return s


@njit(cache=True)
def _advance_serial(alpha, s, z, x, r):
    """x += alpha s, r -= alpha z, and returns r . r, in one pass (the serial axpys' and
    dot's operations, in their order)."""
    rr = 0.0
    a = -alpha
    for i in range(x.shape[0]):
        x[i] += alpha * s[i]
        ri = r[i] + a * z[i]
        r[i] = ri
        rr += ri * ri
    return rr


@njit(inline="always", cache=True)
def _mv(p, nbr, diag, out, serial):
    if serial:
        _matvec_A_serial(p, nbr, diag, out)
    else:
        _matvec_A(p, nbr, diag, out)


@njit(inline="always", cache=True)
def _dt(a, b, serial):
    return _dot_serial(a, b) if serial else _dot(a, b)


@njit(inline="always", cache=True)
def _xpby_on(x, beta, y, serial):
    """y = x + beta y, on the calling thread alone where ``serial``."""
    if serial:
        _xpby_serial(x, beta, y)
    else:
        _xpby(x, beta, y)


@njit(cache=True)
def pcg_kernel(nbr, diag, b, x, tol, max_iters, precon, label, singular, counts, use_mean,
               serial=False):
    """Preconditioned CG on A x = b; returns (iterations, relative residual). ``serial``:
    its vector kernels on the calling thread only (the same sums, in one order)."""
    n = b.shape[0]
    r = np.empty(n)
    _mv(x, nbr, diag, r, serial)
    for i in range(n):
        r[i] = b[i] - r[i]
    if use_mean:
        project_out_mean(r, label, singular, counts)
    bnorm = np.sqrt(_dt(b, b, serial))
    if bnorm == 0.0:
        for i in range(n):
            x[i] = 0.0
        return 0, 0.0
    res = np.sqrt(_dt(r, r, serial)) / bnorm
    if res <= tol:
        return 0, res
    z = np.empty(n)
    q = np.empty(n)
    mic0_apply(nbr, precon, r, z, q)
    if use_mean:
        project_out_mean(z, label, singular, counts)
    s = z.copy()
    rho = _dt(z, r, serial)
    it = 0
    while it < max_iters:
        it += 1
        if serial:  # (on one thread, the vector kernels fused in passes: the same bits)
            sz = _matvec_dot_serial(s, nbr, diag, z)
        else:
            _matvec_A(s, nbr, diag, z)
            sz = _dot(s, z)
        if sz <= 0.0:
            break
        alpha = rho / sz
        if serial:
            rr = _advance_serial(alpha, s, z, x, r)
        else:
            _axpy(alpha, s, x)
            _axpy(-alpha, z, r)
            rr = _dot(r, r)
        res = np.sqrt(rr) / bnorm
        if res <= tol:
            break
        mic0_apply(nbr, precon, r, z, q)
        if use_mean:
            project_out_mean(z, label, singular, counts)
        rho_new = _dt(z, r, serial)
        _xpby_on(z, rho_new / rho, s, serial)
        rho = rho_new
    if use_mean:
        project_out_mean(x, label, singular, counts)
    return it, res


class PCGSolver(PressureSolver):
    """MIC(0)-preconditioned conjugate gradient; the ground truth at tol 1e-5."""

    name = "pcg"
    exact = True

    def __init__(self, tol=1e-5, max_iters=2000, warm_start=False, tau=0.97, sigma=0.25):
        self.tol, self.max_iters, self.warm_start = float(tol), int(max_iters), bool(warm_start)
        self.tau, self.sigma = float(tau), float(sigma)

    def _solve(self, system, x0):
        x = np.zeros(system.n) if x0 is None else np.array(x0, dtype=np.float64)
        precon = mic0_factor(system.nbr, system.diag, self.tau, self.sigma)
        return self.finish(system, x, precon, self._pass(system, x, precon, 0))

    def _pass(self, system, x, precon, total):
        """One pcg_kernel pass from x (in place), within what is left of max_iters; returns
        the iterations so far."""
        it, _ = pcg_kernel(system.nbr, system.diag, -system.d_hat, x, self.tol,
                           self.max_iters - total, precon, system.label, system.singular,
                           system.counts, system.has_singular)
        return total + it

    def finish(self, system, x, precon, total, passes=1):
        """After ``passes`` pcg_kernel passes (``total`` iterations) from x with the
        factor ``precon``: the recurrence's residual drifts from the true one, so judge by
        the true residual of DESIGN.md's system, and restart from x while it is not yet
        met (four passes at most). Returns ``_solve``'s (p, iterations, residual, ok)."""
        while True:
            res = system.relative_residual(x)
            if res <= self.tol or total >= self.max_iters or passes >= 4:
                return x, total, res, res <= self.tol
            total = self._pass(system, x, precon, total)
            passes += 1


# ---------------------------------------------------------------- stationary


@njit(inline="always", cache=True)
def _relaxed(p, c, nbr, diag, d, omega):
    """The Jacobi / Gauss-Seidel update of cell c: (sum of FLUID neighbours - d) / k_c."""
    if diag[c] == 0.0:
        return 0.0
    # sum of FLUID neighbours = (L p)_c + k_c p_c
    s = laplacian_at(p, c, nbr, diag) + diag[c] * p[c] - d[c]
    return (1.0 - omega) * p[c] + omega * s / diag[c]


@njit(parallel=True, cache=True)
def _jacobi_sweep(p, p_new, nbr, diag, d, omega):
    for c in prange(p.shape[0]):
        p_new[c] = _relaxed(p, c, nbr, diag, d, omega)


@njit(parallel=True, cache=True)
def _gs_colour(p, cells_of_colour, nbr, diag, d, omega):
    for t in prange(cells_of_colour.shape[0]):
        c = cells_of_colour[t]
        p[c] = _relaxed(p, c, nbr, diag, d, omega)


class _Stationary(PressureSolver):
    """``warmup_frames`` > 0: the first frames are PCG's (to 1e-5), as the network's are in
    the loop, so that a few warm-started sweeps per step can be compared with it there."""

    def __init__(self, tol=1e-4, max_iters=2000, check_every=10, omega=1.0, warm_start=False,
                 warmup_frames=0):
        if tol is None and max_iters is None:
            raise ConfigError("solver.max_iters", max_iters, "give tol, max_iters or both")
        self.tol = None if tol is None else float(tol)
        self.exact = self.tol is not None  # it iterates to a tolerance (the paper's 1e-4)
        self.max_iters = 2000 if max_iters is None else int(max_iters)
        self.check_every, self.omega = max(1, int(check_every)), float(omega)
        self.warm_start = bool(warm_start)
        self.warmup_frames = int(warmup_frames)
        self._warmup = PCGSolver() if self.warmup_frames > 0 else None

    def _solve(self, system, x0):
        if self._warmup is not None and system.frame < self.warmup_frames:
            return self._warmup._solve(system, x0)
        p = np.zeros(system.n) if x0 is None else np.array(x0, dtype=np.float64)
        state = self._prepare(system, p)
        if norm2(system.d_hat) == 0.0:
            return np.zeros_like(p), 0, 0.0, True
        it = 0
        res = system.relative_residual(p)
        while it < self.max_iters and (self.tol is None or res > self.tol):
            n = min(self.check_every, self.max_iters - it)
            for _ in range(n):
                p = self._sweep(system, p, state)
            if system.has_singular:
                project_out_mean(p, system.label, system.singular, system.counts)
            it += n
            if self.tol is not None or it >= self.max_iters:
                res = system.relative_residual(p)
        return p, it, res, self.tol is None or res <= self.tol


class JacobiSolver(_Stationary):
    """(Weighted) Jacobi iteration, to a tolerance or a fixed iteration count."""

    name = "jacobi"

    def _prepare(self, system, p):
        return [np.empty_like(p)]  # the other half of a double buffer

    def _sweep(self, system, p, spare):
        new = spare[0]
        _jacobi_sweep(p, new, system.nbr, system.diag, system.d_hat, self.omega)
        spare[0] = p
        return new


class GaussSeidelSolver(_Stationary):
    """Red-black Gauss-Seidel (SOR with omega), each colour updated in parallel."""

    name = "gauss_seidel"

    def _prepare(self, system, p):
        parity = system.cells.sum(axis=1) % 2
        return (np.nonzero(parity == 0)[0], np.nonzero(parity == 1)[0])

    def _sweep(self, system, p, colours):
        for cells in colours:
            _gs_colour(p, cells, system.nbr, system.diag, system.d_hat, self.omega)
        return p


class WarmPCGSolver(PCGSolver):
    """PCG started from the previous step's pressure (rescaled to this dt)."""

    name = "warm_pcg"

    def __init__(self, tol=1e-5, max_iters=2000, **kw):
        kw.pop("warm_start", None)
        super().__init__(tol=tol, max_iters=max_iters, warm_start=True, **kw)


SOLVERS = {"pcg": PCGSolver, "warm_pcg": WarmPCGSolver, "jacobi": JacobiSolver,
           "gauss_seidel": GaussSeidelSolver}


def make_solver(name: str, **options) -> PressureSolver:
    """A classical solver by name; the NN solvers register themselves from ``learn``."""
    if name not in SOLVERS:
        raise ConfigError("solver.name", name, f"one of {sorted(SOLVERS)}")
    return SOLVERS[name](**options)

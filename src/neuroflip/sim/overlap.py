"""Two latency-bound pieces of the network's step side by side on this machine's two
cores (``sim.overlap``).

The network's step has two stages that no other stage of the step reads and that gain
little from a second thread: the level set's sweep inside the liquid (the network's
inputs alone read those distances; eight Gauss-Seidel-ordered sweeps, whose updates wait
on the one before along k: 1.2x from two threads here) and the position correction's
MIC(0)-PCG (serial factorisation and triangular solves). Each needs only what the step
has assembled, so one parallel region runs them as two tasks: the sweep serially on one
thread, the factorisation and the first PCG pass on the other, each calling only serial
kernels. The sweep gives the same distances bit for bit (its order is the serial
sweep's, which the pipelined one equals); the PCG pass the same solution to round-off
(1e-18 here: its dot products sum in one order on one thread), within the position
solve's tolerance of 0.1.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from neuroflip.sim import poisson
from neuroflip.sim.levelset import sweep_serial
from neuroflip.sim.solvers import mic0_factor, pcg_kernel

# serial builds of the parallel kernels task 0 calls after its PCG pass (prange runs as
# range: the same arithmetic per cell; the norms sum in one order). Not cached on their
# own: the region's cache holds their code. The gradient's is built without numba's
# reference counting (numba's _nrt option; it allocates nothing): with it, the serial
# build kept reference-count updates of its array arguments in the loop over the cells
# and took 3.2 ms where the parallel build on one thread takes 0.22 (0.24 without).
_norm2 = njit(poisson.norm2.py_func)
_residual_norm = njit(poisson.residual_norm.py_func)
_rescatter = njit(poisson.rescatter_to_grid.py_func)
_gradient = njit(_nrt=False)(poisson._apply_gradient_cells.py_func)


@njit(cache=True)
def position_task(nbr, diag, b, x, tol, max_iters, precon, label, singular, counts, use_mean,
                  tau, sigma, it_out, d_hat, finish, scatter, q_prev, old_cells, cells, du, dv,
                  dw, index, lo, dx, flags, open_mask, phi, theta_min, done):
    """``sweep_beside_pcg``'s task 0 on the calling thread, serial kernels only: precon =
    MIC(0)(nbr, diag), one ``pcg_kernel`` pass from x, and with ``finish`` the potential's
    rescatter and the displacement's gradient where the pass is done (its arguments and
    what it writes are the region's, below). A function of its own so that a script can
    build it nogil for another thread (``scripts/issue12_overlap_bounds.py``)."""
    precon[:] = mic0_factor(nbr, diag, tau, sigma)
    it, _ = pcg_kernel(nbr, diag, b, x, tol, max_iters, precon, label, singular, counts,
                       use_mean, True)
    it_out[0] = it
    if finish:
        nd = _norm2(d_hat)
        nr = _residual_norm(d_hat, x, nbr, diag)
        res = nr / nd if nd > 0.0 else (0.0 if nr == 0.0 else np.inf)
        if res <= tol or it >= max_iters:
            if scatter:
                _rescatter(x, cells, old_cells, q_prev)
            _gradient(du, dv, dw, cells, nbr, index, x, lo, dx, flags, open_mask, phi,
                      theta_min, True)
            done[0] = 1


@njit(parallel=True, cache=True)
def sweep_beside_pcg(dist, state, dirty, rlo, rhi, band, nbr, diag, b, x, tol, max_iters,
                     precon, label, singular, counts, use_mean, tau, sigma, it_out,
                     d_hat, finish, scatter, q_prev, old_cells, cells, du, dv, dw, index, lo, dx,
                     flags, open_mask, phi, theta_min, done):
    """Task 1: the eight sweeps over (dist, state, dirty, rlo, rhi) on its thread
    (``levelset.sweep_serial``). Task 0: precon = MIC(0)(nbr, diag) and one
    ``pcg_kernel`` pass on A x = b from x (in place), its vector kernels on its thread;
    its iterations in it_out[0]. Then, with ``finish``, what the step does next with a
    solution that ``PCGSolver.finish`` would take at once (its true relative residual
    ||d_hat - L x|| / ||d_hat|| within tol, or the iterations spent): with ``scatter``,
    x rescattered into q_prev (zero but at old_cells before); its displacement gradient
    assigned to (du, dv, dw) at the FLUID cells' faces (``poisson.
    apply_displacement_gradient``, assign=True); done[0] = 1. That reads phi at the seeds
    only, which the sweep leaves as they are, and fills task 0's slack: at R = 80 the sweep
    takes 1.48 ms, the factor and pass 1.07, this finish about 0.3. Neither task calls a
    parallel kernel: numba's omp layer enables nesting, so each would start a team of two
    more threads (four spinning on two cores: 2-28 ms a call, where the work is 1.2; a
    process whose torch had run a parallel op first did not show it)."""
    for t in prange(2):
        if t == 1:
            sweep_serial(dist, state, dirty, rlo, rhi, band)
        else:  # (task 0: the calling thread under omp's static schedule, whose caches
            # hold the system it just built: 1.12-1.15 against 1.22-1.25 ms with the tasks
            # the other way round, 19k cells)
            position_task(nbr, diag, b, x, tol, max_iters, precon, label, singular, counts,
                          use_mean, tau, sigma, it_out, d_hat, finish, scatter, q_prev,
                          old_cells, cells, du, dv, dw, index, lo, dx, flags, open_mask, phi,
                          theta_min, done)

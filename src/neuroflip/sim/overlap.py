"""Two latency-bound pieces of the network's step side by side on this machine's two
cores (``sim.overlap``).

The network's step has two stages that no other stage of the step reads and that gain
little from a second thread: the level set's sweep inside the liquid (the network's
inputs alone read those distances; eight Gauss-Seidel-ordered sweeps, whose updates wait
on the one before along k: 1.2x from two threads here) and the position correction's
MIC(0)-PCG (serial factorisation and triangular solves). Each needs only what the step
has assembled, so one parallel region runs them as two tasks: the sweep serially on one
thread, the factorisation and the first PCG pass on the other (its vector kernels,
parallel functions called inside a task, run on that thread). The sweep gives the same
distances bit for bit (its order is the serial sweep's, which the pipelined one equals);
the PCG pass the same solution to round-off (1e-18 here: its dot products' partial sums
split otherwise on one thread), within the position solve's tolerance of 0.1.
"""

from __future__ import annotations

from numba import get_num_threads, njit, prange, set_num_threads

from neuroflip.sim.levelset import _sweep_pipelined
from neuroflip.sim.solvers import mic0_factor, pcg_kernel


@njit(parallel=True, cache=True)
def sweep_beside_pcg(dist, state, dirty, rlo, rhi, band, cuts, block, nbr, diag, b, x, tol,
                     max_iters, precon, label, singular, counts, use_mean, tau, sigma,
                     it_out):
    """Task 0: the eight sweeps over (dist, state, dirty, rlo, rhi) with one chunk and one
    block (``levelset.PendingSweep``'s serial cuts). Task 1: precon = MIC(0)(nbr, diag)
    and one ``pcg_kernel`` pass on A x = b from x (in place); its iterations in
    it_out[0]."""
    for t in prange(2):
        # each task on its own thread: a parallel kernel called inside runs on it alone
        # (without this, numba's omp layer, which enables nesting, starts a team of two
        # for each inner region: four threads spin on two cores, 2-28 ms a call where
        # 1.5-3 ms is the work; a process whose torch had run a parallel op first did not
        # see it). The count is the thread's own: put back, or the caller's later kernels
        # run on one thread
        n = get_num_threads()
        set_num_threads(1)
        if t == 0:
            _sweep_pipelined(dist, state, dirty, rlo, rhi, band, cuts, block)
        else:
            precon[:] = mic0_factor(nbr, diag, tau, sigma)
            it, _ = pcg_kernel(nbr, diag, b, x, tol, max_iters, precon, label, singular,
                               counts, use_mean)
            it_out[0] = it
        set_num_threads(n)

"""MIC(0)'s kernels on one R = 80 dam_break system (issue 12, 2026-12-22): the factor
and the two substitutions as they are now (the -k / +k neighbour's term in a register)
against the same loops reading every neighbour from memory (as before, kept as
``solvers.mic0_factor_reference`` and ``mic0_apply_reference``), the same bits checked,
each timed as the least and median of 300 calls; then the network's position solve
beside the inside sweep (``overlap.sweep_beside_pcg``) against its two tasks alone.

    .venv/bin/python scripts/issue12_mic0.py
"""

import time

import numpy as np

from neuroflip.pipeline.config import build_simulation, compose
from neuroflip.sim import levelset, overlap, solvers


def timed(f, k=300):
    ts = []
    for _ in range(k):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return f"least {min(ts) * 1e6:7.0f} us, median {np.median(ts) * 1e6:7.0f} us"


def main():
    sim = build_simulation(compose("simulate", ["scene=dam_break", "scene.resolution=80",
                                                "solver=nn"]))
    for _ in range(10):  # (past the network's PCG warm-up)
        sim.advance_frame()
    saved, inner = [], overlap.sweep_beside_pcg

    def grab(*a):
        saved.append([x.copy() if isinstance(x, np.ndarray) else x for x in a])
        return inner(*a)

    overlap.sweep_beside_pcg = grab
    sim.advance_frame()
    overlap.sweep_beside_pcg = inner
    args = saved[-1]
    dist, state, dirty, rlo, rhi, band, nbr, diag, b, x = args[:10]
    tol, iters, _, label, singular, counts, use_mean, tau, sigma = args[10:19]
    n = nbr.shape[0]
    precon = solvers.mic0_factor(nbr, diag, tau, sigma)
    assert np.array_equal(precon, solvers.mic0_factor_reference(nbr, diag, tau, sigma))
    r = np.random.default_rng(0).standard_normal(n)
    z, q, z0, q0 = (np.empty(n) for _ in range(4))
    solvers.mic0_apply(nbr, precon, r, z, q)
    solvers.mic0_apply_reference(nbr, precon, r, z0, q0)
    assert np.array_equal(z, z0) and np.array_equal(q, q0)
    print(f"{n} FLUID cells; the same bits from both forms")
    print("factor, from memory:      ",
          timed(lambda: solvers.mic0_factor_reference(nbr, diag, tau, sigma)))
    print("factor, now:              ", timed(lambda: solvers.mic0_factor(nbr, diag, tau, sigma)))
    print("substitutions, from memory:",
          timed(lambda: solvers.mic0_apply_reference(nbr, precon, r, z0, q0)))
    print("substitutions, now:       ", timed(lambda: solvers.mic0_apply(nbr, precon, r, z, q)))

    def sweep():
        levelset.sweep_serial(dist.copy(), state.copy(), dirty.copy(), rlo, rhi, band)

    def pcg():
        pre = solvers.mic0_factor(nbr, diag, tau, sigma)
        solvers.pcg_kernel(nbr, diag, b, x.copy(), tol, iters, pre, label, singular, counts,
                           use_mean, True)

    def both():
        inner(*[y.copy() if isinstance(y, np.ndarray) else y for y in args])

    print("inside sweep alone:       ", timed(sweep, 60))
    print("position factor + PCG:    ", timed(pcg, 60))
    print("both, side by side:       ", timed(both, 60))


if __name__ == "__main__":
    main()

"""The network's step's longest serial piece, the level set's inside sweep
(``levelset.sweep_serial``, beside the position solve in ``overlap.sweep_beside_pcg``),
timed against variants that give its distances and dirty flags bit for bit, on the
arguments of its last call in a frame of the R = 80 dam break (solver=nn, the bench's
state after 30 + 20 frames). Also the other task's work (MIC(0) factor and one PCG pass)
and the two-thread pipelined sweep, for scale. Alternating rounds, each variant's
median of ``--repeats`` calls; prints each variant's median ms and its ratio to the
sweep as built, and whether its output is the same.

    .venv/bin/python scripts/issue12_sweep_variants.py [--rounds 12] [--repeats 5]

The variants (2026-12-24, issue 12's README section has the figures):
- ``3-d indexing``: the sweep as it was before it read flat views (34cdc5c) and took
  its i and j neighbours' part of each update before its k neighbour (the commit after);
  the two below also update by ``levelset._solve_eikonal`` (the sorted form);
- ``carried``: the value and dirty flag of the previous cell along k carried in
  registers (no store-to-load forwarding on the chain);
- ``two_rows``: two rows j and j + 1 interleaved, the second a cell behind (their
  updates are independent, so the serial order's values follow).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numba
import numpy as np
from hydra import compose, initialize_config_dir
from kernel_calls import last_call
from numba import njit

from neuroflip.bench.timing import _warmed
from neuroflip.pipeline.config import CONF_DIR
from neuroflip.sim import levelset, solvers
from neuroflip.sim.levelset import _solve_eikonal


@njit(inline="always")
def _update(df, tf, sf, p, sp, sdi, sdj, band):
    """``levelset._sweep_rows``'s update of one cell by the sorted ``_solve_eikonal`` (as
    before 21c62b6), through flat views at unsigned offsets."""
    one = np.uint64(1)
    if tf[p] == 0 or sf[sp] != 0:
        return
    tf[p] = 0
    a = min(df[p - sdi], df[p + sdi])
    b = min(df[p - sdj], df[p + sdj])
    c = min(df[p - one], df[p + one])
    if a >= band and b >= band and c >= band:
        return
    d = _solve_eikonal(a, b, c)
    if d < df[p]:
        df[p] = min(d, band)
        levelset.flag_neighbours_flat(tf, p, sdi, sdj)


@njit(inline="always")
def _mark_neighbours(dirty, i, j, k):
    """Flag the six neighbours of box cell (i, j, k) in the padded ``dirty`` array, by 3-d
    index (the sweep's marking before 34cdc5c)."""
    dirty[i, j + 1, k + 1] = 1
    dirty[i + 2, j + 1, k + 1] = 1
    dirty[i + 1, j, k + 1] = 1
    dirty[i + 1, j + 2, k + 1] = 1
    dirty[i + 1, j + 1, k] = 1
    dirty[i + 1, j + 1, k + 2] = 1


@njit(inline="always")
def _directions(d):
    return (1 if d & 4 == 0 else -1), (1 if d & 2 == 0 else -1), (1 if d & 1 == 0 else -1)


@njit
def indexed(dist, state, dirty, rlo, rhi, band):
    """levelset._sweep_rows before 34cdc5c (3-d indexing, signed: numba's wraparound
    checks on every index; the sorted update), one chunk and one block (sweep_serial)."""
    bx, by, bz = state.shape
    for d in range(8):
        si, sj, sk = _directions(d)
        i0, i1 = (0, bx) if si > 0 else (bx - 1, -1)
        j0, j1 = (0, by) if sj > 0 else (by - 1, -1)
        for i in range(i0, i1, si):
            for j in range(j0, j1, sj):
                k0, k1 = rlo[i, j], rhi[i, j]
                if k0 >= k1:
                    continue
                kf, kl = (k0, k1) if sk > 0 else (k1 - 1, k0 - 1)
                for k in range(kf, kl, sk):
                    if dirty[i + 1, j + 1, k + 1] == 0 or state[i, j, k] != 0:
                        continue
                    dirty[i + 1, j + 1, k + 1] = 0
                    a = min(dist[i, j + 1, k + 1], dist[i + 2, j + 1, k + 1])
                    b = min(dist[i + 1, j, k + 1], dist[i + 1, j + 2, k + 1])
                    c = min(dist[i + 1, j + 1, k], dist[i + 1, j + 1, k + 2])
                    if a >= band and b >= band and c >= band:
                        continue
                    e = _solve_eikonal(a, b, c)
                    if e < dist[i + 1, j + 1, k + 1]:
                        dist[i + 1, j + 1, k + 1] = min(e, band)
                        _mark_neighbours(dirty, i, j, k)


@njit
def carried(dist, state, dirty, rlo, rhi, band):
    bx, by, bz = state.shape
    dy, dz = dist.shape[1], dist.shape[2]
    df, tf, sf = dist.reshape(-1), dirty.reshape(-1), state.reshape(-1)
    sdi, sdj = dy * dz, dz
    for d in range(8):
        si, sj, sk = _directions(d)
        i0, i1 = (0, bx) if si > 0 else (bx - 1, -1)
        j0, j1 = (0, by) if sj > 0 else (by - 1, -1)
        for i in range(i0, i1, si):
            for j in range(j0, j1, sj):
                k0, k1 = rlo[i, j], rhi[i, j]
                if k0 >= k1:
                    continue
                kf, kl = (k0, k1) if sk > 0 else (k1 - 1, k0 - 1)
                base, sbase = ((i + 1) * dy + j + 1) * dz + 1, (i * by + j) * bz
                prev = df[base + kf - sk]  # the previous cell's value along k
                mark = False  # whether the previous cell's update marked this one
                for k in range(kf, kl, sk):
                    p = base + k
                    cur = df[p]
                    if sf[sbase + k] != 0 or not (mark or tf[p] != 0):
                        if mark:
                            tf[p] = 1
                        mark = False
                        prev = cur
                        continue
                    mark = False
                    tf[p] = 0
                    a = min(df[p - sdi], df[p + sdi])
                    b = min(df[p - sdj], df[p + sdj])
                    c = min(prev, df[p + sk])
                    if not (a >= band and b >= band and c >= band):
                        e = _solve_eikonal(a, b, c)
                        if e < cur:
                            cur = min(e, band)
                            df[p] = cur
                            tf[p - sdi] = 1
                            tf[p + sdi] = 1
                            tf[p - sdj] = 1
                            tf[p + sdj] = 1
                            tf[p - sk] = 1
                            mark = True
                    prev = cur
                if mark:
                    tf[base + kl] = 1


@njit
def two_rows(dist, state, dirty, rlo, rhi, band):
    bx, by, bz = state.shape
    dy, dz = dist.shape[1], dist.shape[2]
    df, tf, sf = dist.reshape(-1), dirty.reshape(-1), state.reshape(-1)
    lo, hi = np.zeros(2, np.int64), np.zeros(2, np.int64)
    base, sbase = np.zeros(2, np.int64), np.zeros(2, np.int64)
    for d in range(8):
        si, sj, sk = _directions(d)
        i0, i1 = (0, bx) if si > 0 else (bx - 1, -1)
        for i in range(i0, i1, si):
            for q in range(0, by, 2):
                lo[:] = 0
                hi[:] = 0
                for r in range(min(2, by - q)):  # (the ranges in the sweep's k order)
                    j = q + r if sj > 0 else by - 1 - q - r
                    a0, b0 = rlo[i, j], rhi[i, j]
                    lo[r], hi[r] = (a0, b0) if sk > 0 else (bz - b0, bz - a0)
                    base[r], sbase[r] = ((i + 1) * dy + j + 1) * dz + 1, (i * by + j) * bz
                for t in range(min(lo[0], lo[1] + 1), max(hi[0], hi[1] + 1)):
                    for r in range(2):
                        s = t - r
                        if lo[r] <= s < hi[r]:
                            k = s if sk > 0 else bz - 1 - s
                            _update(df, tf, sf, np.uint64(base[r] + k), np.uint64(sbase[r] + k),
                                    np.uint64(dy * dz), np.uint64(dz), band)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    numba.set_num_threads(2)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench", overrides=["solver=nn"])
    a, _ = last_call(_warmed(cfg, 80, 30, 20), "overlap", "sweep_beside_pcg")
    sweep = a[:6]
    nbr, diag, b, x, tol, max_iters = a[6:12]
    label, singular, counts, use_mean, tau, sigma = a[13:19]
    precon = solvers.mic0_factor(nbr, diag, tau, sigma)

    def other_task():
        solvers.mic0_factor(nbr, diag, tau, sigma)
        solvers.pcg_kernel(nbr, diag, b, x.copy(), tol, max_iters, precon, label, singular,
                           counts, use_mean, True)

    def sweep_with(fn):
        def call():
            d, s, t = (v.copy() for v in sweep[:3])
            t0 = time.perf_counter()
            fn(d, s, t, *sweep[3:])
            return time.perf_counter() - t0, (d, t)
        return call

    def pipelined(d, s, t, *rest):
        levelset._sweep_pipelined(d, s, t, *rest, levelset._balanced_cuts(s, 2),
                                  levelset.SWEEP_BLOCK)

    def timed(fn):
        def call():
            t0 = time.perf_counter()
            fn()
            return time.perf_counter() - t0, None
        return call

    runs = {"as built (sweep_serial)": sweep_with(levelset.sweep_serial),
            "3-d indexing, sorted update (before)": sweep_with(indexed),
            "carried": sweep_with(carried),
            "two_rows": sweep_with(two_rows), "pipelined, 2 threads": sweep_with(pipelined),
            "the other task (factor + PCG pass)": timed(other_task)}
    ref = runs["as built (sweep_serial)"]()[1]
    same = {}
    for name, run in runs.items():  # (the first call compiles)
        out = run()[1]
        same[name] = "" if out is None else (
            "same bits" if all(np.array_equal(p, q) for p, q in zip(out, ref)) else "DIFFERENT")
    ms = {name: [] for name in runs}
    for _ in range(args.rounds):
        for name, run in runs.items():
            ms[name].append(statistics.median(run()[0] for _ in range(args.repeats)) * 1e3)
    built = statistics.median(ms["as built (sweep_serial)"])
    cells = int((sweep[1] == 0).sum())
    print(f"inside sweep: box {sweep[1].shape}, {cells} cells to sweep; position system "
          f"{diag.shape[0]} cells")
    for name in runs:
        m = statistics.median(ms[name])
        print(f"  {name:36s} {m:6.3f} ms  {m / built:5.2f}x  {same[name]}")


if __name__ == "__main__":
    main()

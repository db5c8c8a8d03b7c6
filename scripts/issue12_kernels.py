"""Issue 12's kernel figures (2026-12-17 evening), on one state of the R = 80 dam break:
the projection's gradient over the box against over the FLUID cells, and G2P + advection
without the position correction's displacement, with it on each path
(sim.volume_path=start | rk2 | mid), the rk2 path's separate pass (``particles.advect``), and
G2P + advection reading float32 copies of the grids or the particles out of cell order
(every G2P row includes a copy of the particle arrays); and (2026-12-17 night) the
extrapolation after the projection (the fluid-face masks included) layer by layer, in one
call, and with the displacement filled in the same pass, and P2G through the cell order
against P2G of particles already in it. On an earlier checkout (PYTHONPATH=<its src>) the
rows it lacks are skipped.
Medians of repeated calls, every variant in each round; prints ms per call.

    .venv/bin/python scripts/issue12_kernels.py [--frames 15] [--rounds 3] [--repeats 10]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numba
import numpy as np
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from neuroflip.pipeline.config import CONF_DIR, build_simulation
from neuroflip.sim import boundary, particles, poisson, transfer


def ms(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=15, help="frames run before the state")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=10)
    a = ap.parse_args()
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose("bench", overrides=["solver=pcg"])
    OmegaConf.update(cfg, "resolution", 80)
    OmegaConf.update(cfg, "frames", a.frames + 1)
    sim = build_simulation(cfg)
    for _ in range(a.frames):
        sim.advance_frame()
    s = sim.last_system
    p = np.random.default_rng(0).standard_normal(s.n)
    u = [x.copy() for x in sim.u]
    u_old = [x * 0.999 for x in sim.u]
    disp = [x * 1e-4 for x in sim.u]  # a displacement field of the grids' own shapes
    pos0, vel0 = sim.pos.copy(), sim.vel.copy()
    shape = np.asarray(sim.grid.shape, np.int64)
    T = numba.get_num_threads()
    args = (s.index, p, s.lo, 0.7, s.flags, sim.open_mask, s.ghost_phi, s.theta_min)

    def grad_box():
        for ax in range(3):
            poisson._apply_gradient(u[ax], ax, *args)

    def grad_fluid():
        for ax in range(3):
            poisson._apply_gradient_fluid(u[ax], ax, s.cells, s.nbr, *args)

    def g2p(extra):
        def run():
            pos, vel = pos0.copy(), vel0.copy()
            n = pos.shape[0]
            particles.g2p_advect(pos, vel, *u, *u_old, sim.dx, 0.004, 0.95, sim.extent,
                                 sim.open_mask, np.zeros(n, np.bool_), np.empty(n, np.int64),
                                 shape, np.empty((T, 2, 3)), *extra)
        return run

    # the kernel's path argument: an int (particles.PATHS) since 2026-12-18 afternoon, a
    # bool from_start before (and no mid path: its row is skipped)
    paths = getattr(particles, "PATHS", {"start": True, "rk2": False})
    mid_sum = [x.copy() for x in disp]
    run_mid = g2p((*mid_sum, paths.get("mid", -1)))

    def mid_path():  # (the sum u + d / dt over the box, as the step forms it, then the pass)
        if "mid" not in paths:
            raise TypeError("no volume_path=mid on this checkout")
        for a in range(3):
            mid_sum[a][...] = disp[a]
            boundary.velocity_plus_displacement(mid_sum[a], u[a], 0.004, a, sim.lo, sim.hi)
        run_mid()

    def advect_pass():
        pos = pos0.copy()
        particles.advect(pos, *disp, sim.dx, 1.0, sim.extent, sim.open_mask,
                         np.zeros(pos.shape[0], np.bool_))

    u32, u_old32 = [x.astype(np.float32) for x in u], [x.astype(np.float32) for x in u_old]
    perm = np.random.default_rng(1).permutation(pos0.shape[0])

    def g2p_with(uu, oo, order=None):
        p0, v0 = (pos0, vel0) if order is None else (pos0[order], vel0[order])

        def run():
            pos, vel = p0.copy(), v0.copy()
            n = pos.shape[0]
            particles.g2p_advect(pos, vel, *uu, *oo, sim.dx, 0.004, 0.95, sim.extent,
                                 sim.open_mask, np.zeros(n, np.bool_), np.empty(n, np.int64),
                                 shape, np.empty((T, 2, 3)))
        return run

    valid = [np.zeros_like(x) for x in sim.valid]

    def extrapolate(fill, also=None):
        def run():
            for ax in range(3):
                boundary.fluid_face_mask(valid[ax], ax, sim.flags, sim.lo, sim.hi)
                if also is None:
                    fill(u[ax], valid[ax], ax, sim.lo, sim.hi, sim.layers)
                else:
                    fill(u[ax], valid[ax], ax, sim.lo, sim.hi, sim.layers, also[ax])
        return run

    start, order = transfer.cell_order(sim._key, sim.lo, sim.hi)
    pos_sorted, vel_sorted = pos0[order], vel0[order]
    grids = (*[np.zeros_like(x) for x in sim.u], *[np.zeros_like(x) for x in sim.valid],
             np.zeros_like(sim.density), np.zeros_like(sim.count))
    splat = transfer.SplatBuffers()

    def p2g_ordered():
        transfer.p2g_ordered(pos0, vel0, start, order, sim.dx, sim.grid.shape, sim.lo, sim.hi,
                             grids, buffers=splat)

    def p2g_sorted():
        transfer.p2g_sorted(pos_sorted, vel_sorted, start, sim.dx, sim.grid.shape, sim.lo,
                            sim.hi, grids, buffers=splat)

    cases = {"gradient, every face of the box (3 axes)": grad_box,
             "gradient, the FLUID cells (3 axes)": grad_fluid,
             "G2P + advection": g2p(()),
             "  + displacement, volume_path=start": g2p((*disp, paths["start"])),
             "  + displacement, volume_path=rk2": g2p((*disp, paths["rk2"])),
             "  + displacement, volume_path=mid, + sum": mid_path,
             "rk2's separate pass (particles.advect)": advect_pass,
             "G2P + advection, float32 face grids": g2p_with(u32, u_old32),
             "G2P + advection, particles shuffled": g2p_with(u, u_old, perm),
             "extrapolation, layer by layer (3 axes)": extrapolate(boundary.extrapolate),
             "extrapolation, one call (3 axes)": extrapolate(boundary.extrapolate_fast),
             "  + the displacement in its pass": extrapolate(boundary.extrapolate_fast,
                                                             [x.copy() for x in disp]),
             "P2G through the cell order": p2g_ordered,
             "P2G, particles in cell order": p2g_sorted}
    for k, fn in list(cases.items()):  # compile
        try:
            fn()
        except TypeError as e:  # (run on an earlier checkout: a kernel it lacks)
            print(f"{k}: not in this checkout ({e})")
            del cases[k]
    print(f"R = 80 dam break after {a.frames} frames: {s.n} FLUID cells, box "
          f"{np.prod(s.index.shape)} cells, {pos0.shape[0]} particles, {T} threads")
    rows = {k: [] for k in cases}
    for _ in range(a.rounds):
        for k, fn in cases.items():
            rows[k].append(ms(fn, a.repeats))
    for k, v in rows.items():
        print(f"{k:42s} " + "  ".join(f"{x:6.3f}" for x in v) + "  ms a call (each round)")


if __name__ == "__main__":
    main()

"""The network's step with and without the position solve's finish in the overlap's first
task (7c74be6: the true residual, the potential's rescatter and the displacement's
gradient beside the inside sweep, in place of after it on both threads), in one process:
two simulations of the R = 80 dam break (solver=nn, the bench's config), one of them
passing finish=False to ``overlap.sweep_beside_pcg`` (the path before), warmed up, then
their frames run alternately. Prints each one's ``volume`` stage (ms a substep) and ms a
frame, and whether their particles end the same, bit for bit.

    .venv/bin/python scripts/issue12_overlap_finish_ab.py [--warm 25] [--frames 15]
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from neuroflip.pipeline.config import CONF_DIR, build_simulation
from neuroflip.sim import overlap, simulation


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm", type=int, default=25)
    ap.add_argument("--frames", type=int, default=15)
    args = ap.parse_args()
    numba.set_num_threads(2)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench", overrides=["solver=nn"])
    OmegaConf.update(cfg, "resolution", 80)
    OmegaConf.update(cfg, "frames", args.warm + args.frames)
    sims = [build_simulation(cfg), build_simulation(cfg)]
    kernel = overlap.sweep_beside_pcg
    before = sims[1]

    def region(*a):  # (argument 21 is ``finish``)
        if current[0] is before:
            a = (*a[:21], False, *a[22:])
        return kernel(*a)

    current = [None]
    simulation.overlap.sweep_beside_pcg = region
    try:
        for sim in sims:
            current[0] = sim
            for _ in range(args.warm):
                sim.advance_frame()
        st0 = [dict(s.stage_ms) for s in sims]
        n0 = [s.steps for s in sims]
        wall = [0.0, 0.0]
        for _ in range(args.frames):
            for i, sim in enumerate(sims):
                current[0] = sim
                t0 = time.perf_counter()
                sim.advance_frame()
                wall[i] += time.perf_counter() - t0
    finally:
        simulation.overlap.sweep_beside_pcg = kernel
    for i, (sim, name) in enumerate(zip(sims, ("finish in task 0", "finish after (before)"))):
        ns = sim.steps - n0[i]
        vol = (sim.stage_ms["volume"] - st0[i]["volume"]) / ns
        print(f"{name:22s} {ns} substeps; volume {vol:.3f} ms a substep; "
              f"{wall[i] / args.frames * 1e3:.1f} ms a frame")
    print("particles the same bits:", bool(np.array_equal(sims[0].pos, sims[1].pos)
                                           and np.array_equal(sims[0].vel, sims[1].vel)))


if __name__ == "__main__":
    main()

"""What skipping the empty grid buys (``neuroflip-bench task=restrictions``): ms per frame
with the restrictions on and off, on sparse scenes and a full one. Off = sim.active_region
(grid kernels over the liquid's box) and sim.fluid_only (solvers over FLUID cells) both
false. The particle stages (p2g, g2p, advect) cost the same either way, so the step's
speedup is printed beside that of the solve and of the grid stages the restrictions act on."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from neuroflip.bench.report import target
from neuroflip.bench.timing import measure_run
from neuroflip.pipeline.config import with_scene

MODES = {"on": (True, True), "grid_off": (False, True), "off": (False, False)}
SPARSE = 0.3  # a scene whose FLUID cells fill less than this share of its grid is sparse


def bench_restrictions(cfg: DictConfig, run_dir: Path) -> dict:
    r = cfg.restrictions
    threads = max(cfg.thread_counts)
    out, targets = {}, []
    for scene in r.scenes:
        c = with_scene(cfg, scene, "restrictions.scenes")
        m = {}
        for mode, (active, fluid_only) in MODES.items():
            OmegaConf.update(c, "sim.active_region", active)
            OmegaConf.update(c, "sim.fluid_only", fluid_only)
            m[mode], _ = measure_run(c, int(r.resolution), threads, int(r.warmup_frames),
                                     int(r.frames))
            m[mode]["grid_stages_ms"] = m[mode]["non_pressure_ms"] - \
                m[mode]["particle_stages_ms"] + m[mode]["solve_ms"]
        cells = int(np.prod(m["on"]["grid"]))
        e = {mode: {k: v[k] for k in ("step_ms", "solve_ms", "grid_stages_ms",
                                      "particle_stages_ms")} for mode, v in m.items()}
        e.update(grid=m["on"]["grid"], fluid_cells=m["on"]["fluid_cells"], grid_cells=cells,
                 speedup=m["off"]["step_ms"] / m["on"]["step_ms"],
                 speedup_solve=m["off"]["solve_ms"] / m["on"]["solve_ms"],
                 speedup_grid_stages=m["off"]["grid_stages_ms"] / m["on"]["grid_stages_ms"],
                 speedup_active_region=m["grid_off"]["step_ms"] / m["on"]["step_ms"])
        out[scene] = e
        share = 100 * e["fluid_cells"] / cells
        print(f"{scene:18s} R={r.resolution} grid {e['grid']} ({share:.1f}% FLUID): step "
              f"{e['on']['step_ms']:.1f} ms restricted, {e['grid_off']['step_ms']:.1f} ms "
              f"without the active region, {e['off']['step_ms']:.1f} ms without either -> "
              f"{e['speedup']:.2f}x | solve "
              f"{e['speedup_solve']:.2f}x, grid stages + solve {e['speedup_grid_stages']:.2f}x;"
              f" particle stages {e['on']['particle_stages_ms']:.1f} ms either way")
        if e["fluid_cells"] < SPARSE * cells:
            targets.append(target(f"restrictions_step_speedup_{scene}", e["speedup"], ">=", 3.0))
        sys.stdout.flush()
    return {**out, "targets": targets}

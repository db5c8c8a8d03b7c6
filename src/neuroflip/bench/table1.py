"""The paper's Table 1 (``neuroflip-bench task=table1``): average ms per frame of the
pressure solve (and of the whole step) per solver, scene and resolution, over the frames
after the networks' PCG warm-up."""

from __future__ import annotations

import csv
import statistics
import sys
from pathlib import Path

import numba
from omegaconf import DictConfig, OmegaConf

from neuroflip.bench.timing import median
from neuroflip.pipeline.config import (
    build_simulation,
    solver_entry,
    solver_from_config,
    with_scene,
)


def bench_table1(cfg: DictConfig, run_dir: Path) -> dict:
    t = cfg.table1
    rows = []
    numba.set_num_threads(max(cfg.thread_counts))
    for scene in t.scenes:
        scfg = with_scene(cfg, scene, "table1.scenes")
        for R in t.resolutions:
            for name in t.solvers:
                label, solver_cfg = solver_entry(name, cfg)
                c = scfg.copy()
                OmegaConf.update(c, "resolution", int(R))
                OmegaConf.update(c, "frames", int(t.warmup_frames + t.frames))
                sim = build_simulation(c, solver=solver_from_config(solver_cfg))
                for _ in range(t.warmup_frames):
                    sim.advance_frame()
                meas = [sim.advance_frame() for _ in range(t.frames)]
                row = {"scene": scene, "resolution": int(R), "solver": label,
                       "fluid_cells": int(median([r["fluid_cells"] for r in meas])),
                       "solve_ms": statistics.fmean(r["solve_ms"] for r in meas),
                       "step_ms": statistics.fmean(r["step_ms"] for r in meas),
                       "iters_per_frame": statistics.fmean(r["solver_iters"] for r in meas),
                       "residual_max": max(r["solver_residual"] for r in meas)}
                rows.append(row)
                print(f"{scene:18s} R={R:<4d} {label:13s} solve {row['solve_ms']:9.2f} ms/frame"
                      f"  step {row['step_ms']:9.2f}  iters {row['iters_per_frame']:8.1f}"
                      f"  residual <= {row['residual_max']:.1e}  cells {row['fluid_cells']}")
                sys.stdout.flush()
    write_table1(rows, run_dir)
    return {"rows": rows}


def write_table1(rows, run_dir):
    """table1.csv and table1.md (one row per scene and resolution, a column per solver)."""
    with open(run_dir / "table1.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    labels = list(dict.fromkeys(r["solver"] for r in rows))
    head = "| scene | R | FLUID cells | " + " | ".join(
        f"{s} solve (step)" for s in labels) + " |"
    lines = [head, "|" + "---|" * (3 + len(labels))]
    keys = list(dict.fromkeys((r["scene"], r["resolution"]) for r in rows))
    for scene, R in keys:
        rs = {r["solver"]: r for r in rows if r["scene"] == scene and r["resolution"] == R}
        cells = [f"{rs[s]['solve_ms']:.1f} ({rs[s]['step_ms']:.0f})" if s in rs else "-"
                 for s in labels]
        n = next(iter(rs.values()))["fluid_cells"]
        lines.append(f"| {scene} | {R} | {n} | " + " | ".join(cells) + " |")
    (run_dir / "table1.md").write_text(
        "Average ms per frame of the pressure solve (and of the whole step, in brackets).\n\n"
        + "\n".join(lines) + "\n")
    print("\n" + (run_dir / "table1.md").read_text())

"""Run one configured simulation into a folder: metrics.csv, summary.json, renders,
surface meshes and frames.h5 (DESIGN.md's run outputs). Every output is written between
frames, outside the step's timings; frame K's outputs hold the state at its end."""

from __future__ import annotations

import logging
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

import neuroflip
from neuroflip.io.runs import FramesWriter, MetricsWriter, write_json_atomic
from neuroflip.pipeline.config import build_simulation
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.simulation import METRIC_COLUMNS

log = logging.getLogger("neuroflip.simulate")


def _render(sim, path, frame, out):
    from neuroflip.viz.render import render_simulation, save_png

    img = render_simulation(sim, out.render_width, out.render_height,
                            smoothing=out.render_smoothing)
    save_png(img, path, title=f"{sim.spec.name}  frame {frame}  t={sim.time:.2f}s  "
                              f"{sim.solver.name}")


def _meshes(sim, mesh_dir, frame, out, obstacles):
    """The liquid's mesh of this frame; the obstacles' once (``obstacles`` False)."""
    from neuroflip.viz.mesh import level_set_mesh, obstacle_mesh, write_mesh

    fmt = str(out.mesh_format)
    liquid = level_set_mesh(sim.phi, sim.dx, out.mesh_smoothing, out.mesh_upsample)
    if liquid is not None:
        write_mesh(liquid, mesh_dir / f"frame_{frame:06d}.{fmt}", fmt)
    solid = None if obstacles else obstacle_mesh(sim, out.mesh_upsample)
    if solid is not None:
        write_mesh(solid, mesh_dir / f"obstacles.{fmt}", fmt)
    return True


def _frame_fields(sim):
    s = sim.last_system
    div = s.to_grid(s.d_hat) if s is not None else np.zeros(sim.grid.shape)
    return {"flags": sim.flags, "phi": sim.phi.astype(np.float32),
            "p": sim.p_prev.astype(np.float32), "div": div.astype(np.float32),
            "particles": sim.pos.astype(np.float32)}


def check_outputs(out):
    """The output.* keys, before anything runs (ConfigError: exit status 2)."""
    from neuroflip.viz.mesh import MESH_FORMATS

    for key in ("frames_every", "render_every", "meshes_every", "render_width",
                "render_height", "mesh_upsample"):
        v = out.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0 or \
                (v == 0 and key in ("render_width", "render_height", "mesh_upsample")):
            raise ConfigError(f"output.{key}", v, "a whole number >= 0 (sizes and "
                                                   "mesh_upsample >= 1)")
    for key in ("mesh_smoothing", "render_smoothing"):
        v = out.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise ConfigError(f"output.{key}", v, "a Gaussian width in cells >= 0 (0 = off)")
    if out.mesh_format not in MESH_FORMATS:
        raise ConfigError("output.mesh_format", out.mesh_format, f"one of {MESH_FORMATS}")


def run(cfg: DictConfig, run_dir: Path) -> dict:
    """Run the configured simulation into run_dir; returns the summary."""
    check_outputs(cfg.output)
    sim = build_simulation(cfg)  # raises ConfigError before any output is written
    out = cfg.output
    n_frames = sim.spec.frames
    metrics = MetricsWriter(run_dir / "metrics.csv", METRIC_COLUMNS)
    frames_h5 = None
    if out.frames_every:
        frames_h5 = FramesWriter(run_dir / "frames.h5", {"scene": OmegaConf.to_yaml(cfg.scene),
                                                         "version": neuroflip.__version__})
    if out.render_every:
        (run_dir / "renders").mkdir(exist_ok=True)
    if out.meshes_every:
        (run_dir / "meshes").mkdir(exist_ok=True)
    output_ms = {"render": 0.0, "mesh": 0.0, "frames_h5": 0.0}
    output_n = {"render": 0, "mesh": 0, "frames_h5": 0}
    obstacles_written = False
    rows = []
    status = "ok"
    t0 = time.perf_counter()
    row0 = sim.metrics()
    metrics.write(row0)

    def timed(kind, fn):
        t = time.perf_counter()
        r = fn()
        output_ms[kind] += (time.perf_counter() - t) * 1e3
        output_n[kind] += 1
        return r

    def save_outputs(frame):  # frames K, 2K, ...: each the state at the end of that frame
        nonlocal obstacles_written
        if out.render_every and frame % out.render_every == 0:
            timed("render", lambda: _render(sim, run_dir / "renders" / f"frame_{frame:06d}.png",
                                            frame, out))
        if out.meshes_every and frame % out.meshes_every == 0:
            obstacles_written = timed("mesh", lambda: _meshes(
                sim, run_dir / "meshes", frame, out, obstacles_written))
        if frames_h5 is not None and frame % out.frames_every == 0:
            dt = sim.last_system.dt if sim.last_system else 0.0
            timed("frames_h5", lambda: frames_h5.write(
                frame, _frame_fields(sim),
                {"time": sim.time, "dt": dt, "dx": sim.dx, "rho": sim.params.rho}))

    bar = tqdm(total=n_frames, unit="frame", disable=not cfg.progress, file=sys.stderr,
               desc=f"{sim.spec.name} R={sim.spec.resolution} {sim.solver.name}")
    try:
        for _ in range(n_frames):
            row = sim.advance_frame()
            metrics.write(row)
            rows.append(row)
            save_outputs(sim.frame)
            bar.set_postfix(vol=f"{row['volume_ratio']:.3f}", it=row["solver_iters"],
                            ms=f"{row['step_ms']:.0f}")
            bar.update()
    except SimulationError as e:
        status = f"failed: {e}"
        log.error(str(e))
        print(f"neuroflip: simulation stopped: {e}", file=sys.stderr)
    finally:
        bar.close()
        metrics.close()
        if frames_h5 is not None:
            frames_h5.close()
    wall = time.perf_counter() - t0

    def med(key):
        vals = [r[key] for r in rows]
        return statistics.median(vals) if vals else None

    summary = {
        "status": status,
        "scene": sim.spec.name,
        "solver": sim.solver.name,
        "resolution": sim.spec.resolution,
        "grid": list(sim.grid.shape),
        "dx": sim.dx,
        "frames": sim.frame,
        "steps": sim.steps,
        "wall_s": wall,
        "particles_initial": int(sim.init.positions.shape[0]),
        "particles_final": int(sim.pos.shape[0]),
        "particles_removed_open_sides": sim.removed_particles,
        "volume_initial": sim.volume0,
        "volume_ratio_final": rows[-1]["volume_ratio"] if rows else 1.0,
        "volume_ratio_min": min((r["volume_ratio"] for r in rows), default=1.0),
        "volume_ratio_max": max((r["volume_ratio"] for r in rows), default=1.0),
        "medians": {k: med(k) for k in ("step_ms", "solve_ms", "solver_iters", "substeps",
                                        "solver_residual", "div_mean_abs", "fluid_cells")},
        "stage_ms_per_frame": {k: v / max(sim.frame, 1) for k, v in sim.stage_ms.items()},
        # what each output cost per frame it was written for (outside step_ms)
        "output_ms_per_write": {k: output_ms[k] / output_n[k] for k in output_ms
                                if output_n[k]},
        "unconverged_steps": sim.unconverged_steps,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "version": neuroflip.__version__,
    }
    write_json_atomic(run_dir / "summary.json", summary)
    log.info("%s: %d frames in %.1f s, volume ratio %.4f, median solve %.2f ms -> %s",
             status, sim.frame, wall, summary["volume_ratio_final"],
             summary["medians"]["solve_ms"] or 0.0, run_dir)
    return summary

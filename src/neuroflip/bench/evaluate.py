"""In-the-loop evaluation (``neuroflip-evaluate``): put each solver (PCG, classical ones,
trained networks) into the simulator, run one scene from the same initial state, and
compare them frame by frame.

Writes per solver ``<label>/metrics.csv``; ``comparison.csv`` and ``comparison.md``
(one row per solver); figures ``divergence.png``, ``volume.png``,
``kinetic_energy.png``, ``solve_ms.png``; ``renders.png`` (solvers x render_frames);
and the same curves as TensorBoard scalars and figures under ``tb/``.
"""

from __future__ import annotations

import csv
import logging
import statistics
import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from neuroflip.io.runs import MetricsWriter, write_json_atomic, write_tensorboard_figures
from neuroflip.pipeline.config import build_simulation, solver_entry, solver_from_config
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.simulation import METRIC_COLUMNS

log = logging.getLogger("neuroflip.evaluate")


def run_one(cfg, label, solver, run_dir, render_frames):
    sim = build_simulation(cfg, solver=solver)
    out = run_dir / label
    out.mkdir(parents=True, exist_ok=True)
    writer = MetricsWriter(out / "metrics.csv", METRIC_COLUMNS)
    rows = [sim.metrics()]
    writer.write(rows[0])
    renders = {}
    status = "ok"

    def maybe_render():
        if sim.frame in render_frames:
            from neuroflip.viz.render import render_simulation

            renders[sim.frame] = render_simulation(sim, cfg.render_width, cfg.render_height,
                                                   cfg.get("render_smoothing", 0.0))

    maybe_render()
    bar = tqdm(total=sim.spec.frames, desc=label, unit="frame", file=sys.stderr,
               disable=not cfg.progress)
    try:
        for _ in range(sim.spec.frames):
            row = sim.advance_frame()
            writer.write(row)
            rows.append(row)
            maybe_render()
            bar.update()
    except SimulationError as e:
        status = f"failed: {e}"
        log.error("%s: %s", label, e)
    finally:
        bar.close()
        writer.close()
    return rows, renders, status, getattr(solver, "checkpoint", None)


def summarise(label, rows, status, ckpt):
    later = rows[1:]

    def mean(k, rs=later):
        return statistics.fmean(float(r[k]) for r in rs) if rs else float("nan")

    return {"solver": label, "status": status, "frames": len(later),
            "div_mean_abs": mean("div_mean_abs"), "div_max_abs_max": max(
                (float(r["div_max_abs"]) for r in later), default=float("nan")),
            "volume_ratio_final": float(later[-1]["volume_ratio"]) if later else 1.0,
            "volume_ratio_min": min((float(r["volume_ratio"]) for r in later), default=1.0),
            "solve_ms_per_frame": mean("solve_ms"), "step_ms_per_frame": mean("step_ms"),
            "pcg_fallbacks": sum(int(r["pcg_fallbacks"]) for r in later),
            "nn_corrections": sum(int(r["nn_corrections"]) for r in later),
            "checkpoint": ckpt or ""}


def write_tables(summary, run_dir):
    keys = list(summary[0])
    with open(run_dir / "comparison.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(summary)
    cols = ["solver", "frames", "div_mean_abs", "volume_ratio_final", "volume_ratio_min",
            "solve_ms_per_frame", "step_ms_per_frame", "pcg_fallbacks", "nn_corrections", "status"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for s in summary:
        cells = [f"{s[c]:.4g}" if isinstance(s[c], float) else str(s[c]) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    (run_dir / "comparison.md").write_text("\n".join(lines) + "\n")


FIGURES = [("div_mean_abs", "mean |div u| over FLUID cells (1/s)", "divergence", True),
           ("volume_ratio", "volume / initial volume", "volume", False),
           ("kinetic_energy", "kinetic energy (J)", "kinetic_energy", False),
           ("solve_ms", "pressure solve per frame (ms)", "solve_ms", True)]


def write_figures(series, renders, cfg, run_dir, scene_name):
    import matplotlib.pyplot as plt

    from neuroflip.viz.curves import plot_curves, render_grid

    figs = {}
    for key, ylabel, name, logy in FIGURES:
        fig = plot_curves({k: v[1:] for k, v in series.items()}, key, ylabel,
                          run_dir / f"{name}.png", title=f"{scene_name}", logy=logy)
        figs[name] = fig
    frames = sorted(cfg.render_frames)
    labels = [k for k in series if renders.get(k)]
    if frames and labels:
        imgs = [[renders[k].get(f) for f in frames if f in renders[k]] for k in labels]
        render_grid(imgs, run_dir / "renders.png", labels, [f"frame {f}" for f in frames],
                    title=scene_name)
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        for label, rows in series.items():
            w = SummaryWriter(str(run_dir / "tb" / label))
            for r in rows[1:]:
                for key, *_ in FIGURES:
                    w.add_scalar(f"{scene_name}/{key}", float(r[key]), int(r["frame"]))
            w.close()
        write_tensorboard_figures(run_dir / "tb" / "figures", scene_name, figs)
    for fig in figs.values():
        plt.close(fig)


def evaluate(cfg: DictConfig, run_dir: Path) -> list:
    """Every solver of ``cfg.solvers`` on the config's scene from the same initial state;
    writes the tables, figures and summary into run_dir; returns the summary rows."""
    entries = [solver_entry(e, cfg) for e in cfg.solvers]
    labels = [label for label, _ in entries]
    if len(set(labels)) != len(labels):
        raise ConfigError("solvers", list(cfg.solvers), "distinct labels (use LABEL:SPEC)")
    # every solver (and checkpoint) is built before any simulation runs: a bad one fails early
    solvers = [(label, solver_from_config(scfg)) for label, scfg in entries]
    series, renders, summary = {}, {}, []
    render_frames = set(int(f) for f in cfg.render_frames)
    for label, solver in solvers:
        rows, rend, status, ckpt = run_one(cfg, label, solver, run_dir, render_frames)
        series[label], renders[label] = rows, rend
        summary.append(summarise(label, rows, status, ckpt))
    write_tables(summary, run_dir)
    write_figures(series, renders, cfg, run_dir, cfg.scene.name)
    write_json_atomic(run_dir / "summary.json",
                      {"scene": cfg.scene.name, "solvers": summary,
                       "config": OmegaConf.to_container(cfg, resolve=True)})
    print((run_dir / "comparison.md").read_text())
    return summary

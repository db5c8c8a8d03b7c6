"""Volume conservation measured (``neuroflip-bench task=volume``): each scene run with
PCG under each volume-correction setting from the same initial state; the level-set
volume ratio frame by frame (min, max, final), the kinetic energy and the surge front
(the 99.9th percentile of the particles' x, m), so that a correction that keeps the
volume but changes the flow shows in the curves."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from neuroflip.bench.report import target
from neuroflip.pipeline.config import build_simulation, with_scene, with_sim


def surge_front(sim):
    """The 99.9th percentile of the particles' x (m): where the front is, splashes aside."""
    return float(np.percentile(sim.pos[:, 0], 99.9)) if len(sim.pos) else 0.0


def run_setting(cfg, scene, resolution, frames, sim_overrides):
    c = with_sim(with_scene(cfg, scene, "volume.scenes"), sim_overrides)
    OmegaConf.update(c, "resolution", int(resolution))
    OmegaConf.update(c, "frames", int(frames))
    sim = build_simulation(c)
    vol, ke, front, ms = [1.0], [sim.kinetic_energy()], [surge_front(sim)], []
    for _ in range(frames):
        row = sim.advance_frame()
        vol.append(float(row["volume_ratio"]))
        ke.append(float(row["kinetic_energy"]))
        front.append(surge_front(sim))
        ms.append(float(row["step_ms"]))
    return {"volume_ratio": vol, "kinetic_energy": ke, "front": front,
            "volume_min": min(vol), "volume_max": max(vol), "volume_final": vol[-1],
            "drift": max(abs(v - 1) for v in vol), "step_ms": float(np.median(ms))}


def bench_volume(cfg: DictConfig, run_dir: Path) -> dict:
    v = cfg.volume
    out = {"scenes": {}}
    for entry in v.scenes:
        scene, R, frames = str(entry.scene), int(entry.resolution), int(entry.frames)
        key = f"{scene}_R{R}"
        out["scenes"][key] = {}
        for name, overrides in v.settings.items():
            m = run_setting(cfg, scene, R, frames, OmegaConf.to_container(overrides))
            out["scenes"][key][str(name)] = m
            print(f"{key:22s} {name:18s} volume ratio {m['volume_min']:.4f}..{m['volume_max']:.4f}"
                  f", final {m['volume_final']:.4f}, drift {100 * m['drift']:.2f}%, step "
                  f"{m['step_ms']:.1f} ms/frame")
            sys.stdout.flush()
    targets = []
    db = out["scenes"].get("dam_break_R64", {}).get("corrected")
    if db:
        targets.append(target("dam_break_R64_volume_min_corrected", db["volume_min"], ">=",
                              0.98))
        targets.append(target("dam_break_R64_volume_max_corrected", db["volume_max"], "<=",
                              1.02))
        targets.append(target("dam_break_R64_volume_final_error_corrected",
                              abs(db["volume_final"] - 1), "<=", 0.01))
    out["targets"] = targets
    plot_volume(out, run_dir / "volume.png", float(cfg.scene.fps))
    return out


def plot_volume(out, path, fps):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(out["scenes"])
    fig, axes = plt.subplots(len(keys), 3, figsize=(13, 3.1 * len(keys)), dpi=110,
                             squeeze=False)
    for row, key in zip(axes, keys):
        for name, m in out["scenes"][key].items():
            t = np.arange(len(m["volume_ratio"])) / fps
            row[0].plot(t, m["volume_ratio"], label=name)
            row[1].plot(t, m["kinetic_energy"], label=name)
            row[2].plot(t, m["front"], label=name)
        for ax, ylabel in zip(row, ("volume / initial", "kinetic energy (J)",
                                    "surge front x (m)")):
            ax.set_title(f"{key}: {ylabel}", fontsize=9)
            ax.set_xlabel("time (s)")
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

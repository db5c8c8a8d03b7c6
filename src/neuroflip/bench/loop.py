"""Networks in the loop on issue 13's scenes (``neuroflip-bench task=loop``).

Every network (``loop.networks``: label -> checkpoint, null = the shipped one), with
each ``loop.mass_fix`` setting (false; true = shift; surface), runs every scene of
``loop.scenes`` from the same initial state as PCG does; per run the volume curve (min,
max, final, drift = max |V/V0 - 1|), the median and worst relative residual, the mean |div| and the
solve time. The test split's relative residual is read from the network's training
run (``metrics.json`` beside its ``checkpoints/``), so one table holds both halves of
an ablation row. Targets (issue 13's acceptance) are printed per network.

Every run's result is kept in ``RUN_DIR/runs/`` with what made it (checkpoint, its
modification time, the scene entry); with ``loop.reuse`` a later call into the same
run directory measures only what is new, so an ablation's table grows one network at a
time and resumes where it was stopped.
"""

from __future__ import annotations

import json
import logging
import statistics
import sys
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from neuroflip.bench.report import target
from neuroflip.io.runs import write_json_atomic
from neuroflip.pipeline.config import (
    build_simulation,
    solver_conf,
    solver_from_config,
    with_scene,
    with_sim,
)
from neuroflip.sim.errors import SimulationError
from neuroflip.sim.poisson import mass_fix_mode

log = logging.getLogger("neuroflip.bench")


def scene_config(cfg, entry):
    """The run's config: the scene of a ``loop.scenes`` entry with its sim overrides."""
    c = with_sim(with_scene(cfg, str(entry.scene), "loop.scenes"),
                 OmegaConf.to_container(entry.sim) if entry.get("sim") else {})
    OmegaConf.update(c, "resolution", int(entry.resolution))
    OmegaConf.update(c, "frames", int(entry.frames))
    return c


def run_scene(cfg, entry, solver, progress=False):
    sim = build_simulation(scene_config(cfg, entry), solver=solver)
    rows, status = [], "ok"
    bar = tqdm(total=int(entry.frames), disable=not progress, file=sys.stderr, leave=False,
               desc=str(entry.name))
    try:
        for _ in range(int(entry.frames)):
            rows.append(sim.advance_frame())
            bar.update()
    except SimulationError as e:
        status = f"failed at frame {sim.frame + 1} ({e.stage})"
    finally:
        bar.close()
    vr = [1.0] + [float(r["volume_ratio"]) for r in rows]
    res = [float(r["solver_residual"]) for r in rows]
    out = {"status": status, "frames": len(rows), "volume_ratio": vr,
           "volume_min": min(vr), "volume_max": max(vr), "volume_final": vr[-1],
           "drift": max(abs(v - 1) for v in vr),
           "residual_median": statistics.median(res) if res else float("nan"),
           "residual_max": max(res) if res else float("nan"),
           "div_mean": statistics.fmean(float(r["div_mean_abs"]) for r in rows)
           if rows else float("nan"),
           "solve_ms": statistics.fmean(float(r["solve_ms"]) for r in rows)
           if rows else float("nan")}
    if status != "ok":  # a run that stopped did not hold its volume to the end
        out["drift"] = max(out["drift"], float("inf"))
        out["volume_final"] = float("nan")
    return out


def training_metrics(ckpt):
    """The training run's metrics.json (test and val residual), where it lies beside the
    checkpoint's folder."""
    if not ckpt:
        return {}
    p = Path(ckpt).resolve().parent.parent / "metrics.json"
    try:
        return json.loads(p.read_text()).get("metrics", {})
    except (OSError, ValueError):
        return {}


def test_residual(ckpt, path, max_frames=120):
    """Mean per-frame relative residual of a network on the test split of ``path`` (up to
    ``max_frames`` frames spread through it): the same test frames for every network."""
    import torch

    from neuroflip.io.dataset import list_sims
    from neuroflip.learn.data import FrameDataset, collate_frames
    from neuroflip.learn.model import frame_losses, load_pressure_module
    from neuroflip.learn.nn_solver import resolve_checkpoint

    m = load_pressure_module(str(resolve_checkpoint(ckpt)))
    ds = FrameDataset([s for s in list_sims(path) if s.split == "test"], m.hparams.features,
                      m.hparams.get("units", "p_hat"))
    idx = np.unique(np.linspace(0, len(ds) - 1, min(len(ds), max_frames)).astype(int))
    rel = []
    with torch.inference_mode():
        for i in idx:
            b = collate_frames([ds[int(i)]])
            rel.append(float(frame_losses(m(b["x"]), b)[2].mean()))
    return statistics.fmean(rel) if rel else float("nan")


def _key(ckpt, what):
    """What a cached result must match: the checkpoint (path and modification time) and
    the scene entry or test set it was measured on (PCG: no checkpoint)."""
    ck = [None, None]
    if ckpt is not False:
        from neuroflip.learn.nn_solver import resolve_checkpoint

        p = resolve_checkpoint(ckpt).resolve()
        ck = [str(p), p.stat().st_mtime if p.exists() else None]
    return {"checkpoint": ck, "what": what}


def cached(run_dir, name, key, compute, reuse=True):
    """``compute()``, or the result kept under ``run_dir/runs/name.json`` for ``key``."""
    f = Path(run_dir) / "runs" / (name.replace("/", "_") + ".json")
    if reuse and f.exists():
        try:
            kept = json.loads(f.read_text())
            if kept.get("key") == json.loads(json.dumps(key)):
                return kept["result"], True
        except (OSError, ValueError, KeyError):
            pass
    result = compute()
    f.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(f, {"key": key, "result": result})
    return result, False


def network_solver(cfg, ckpt, mass_fix, extra=None):
    opts = {**solver_conf("nn"), **{k: v for k, v in OmegaConf.to_container(
        cfg.nn, resolve=True).items() if k != "guard_bound"}, **(extra or {})}
    opts.update(checkpoint=ckpt, mass_fix=mass_fix)
    return solver_from_config(opts)


def bench_loop(cfg: DictConfig, run_dir: Path) -> dict:
    lp = cfg.loop
    scenes = [e for e in lp.scenes if not lp.get("only") or e.name in list(lp.only)]
    if not scenes:
        from neuroflip.sim.errors import ConfigError

        raise ConfigError("loop.only", list(lp.only), f"names from "
                          f"{[str(e.name) for e in lp.scenes]}")
    spec = dict(OmegaConf.to_container(lp.networks, resolve=True) or {}) or {"shipped": None}
    # label: checkpoint, or label: {checkpoint: ..., solver options} (e.g. iterations: 2)
    nets = {k: v.get("checkpoint") if isinstance(v, dict) else v for k, v in spec.items()}
    options = {k: {o: x for o, x in v.items() if o != "checkpoint"} if isinstance(v, dict)
               else {} for k, v in spec.items()}
    reuse = bool(lp.get("reuse", True))
    runs = []
    pcg = {}

    def measure(name, ckpt, fix, e, make_solver, solver=None):  # ckpt False: a classical one
        # true and shift are one mode (runs made before the surface mode keep their keys)
        kept_as = {None: False, "shift": True}.get(fix, fix)
        # the sim settings the run gets, defaults included: a kept run is stale once a
        # default changes (sim.volume_mode's did, 2026-12-16)
        what = {"entry": OmegaConf.to_container(e, resolve=True), "mass_fix": kept_as,
                "sim": OmegaConf.to_container(scene_config(cfg, e).sim, resolve=True)}
        if solver is not None:
            what["solver"] = solver
        key = _key(ckpt, what)
        m, kept = cached(run_dir, f"{name}__{e.name}", key,
                         lambda: run_scene(cfg, e, make_solver(), cfg.progress), reuse)
        runs.append({"network": name, "checkpoint": ckpt or None, "mass_fix": fix or False,
                     "scene": str(e.name), **m})
        _print(runs[-1], kept)
        return m

    if lp.get("pcg", True):
        for e in scenes:
            pcg[str(e.name)] = measure("pcg", False, False, e,
                                       lambda: solver_from_config(solver_conf("pcg")))
    # classical solvers beside the networks, e.g. a fixed number of warm-started Jacobi
    # sweeps per step: what a local operator of the network's reach does in the same loop
    solvers = OmegaConf.to_container(lp.solvers, resolve=True) if lp.get("solvers") else {}
    for label, opts in solvers.items():
        full = {**solver_conf(opts["name"]), **opts}
        for e in scenes:
            measure(label, False, False, e, lambda o=full: solver_from_config(o), full)
    for label, ckpt in nets.items():
        for fix in map(mass_fix_mode, lp.mass_fix):  # None, surface or shift
            name = label + {None: "", "shift": "+mass_fix", "surface": "+mass_fix_surface"}[fix]
            for e in scenes:
                measure(name, ckpt, fix, e,
                        lambda c=ckpt, f=fix, o=options[label]: network_solver(cfg, c, f, o),
                        options[label] or None)
    common = {}
    if lp.get("test_data"):  # every network on the same test frames
        n = int(lp.get("test_frames", 120))
        for label, ckpt in nets.items():
            common[label], _ = cached(
                run_dir, f"{label}__test", _key(ckpt, [str(lp.test_data), n]),
                lambda c=ckpt: test_residual(c, lp.test_data, n), reuse)
            print(f"{label:28s} test rel. residual on {lp.test_data}: {common[label]:.4f}")
    targets = []
    for name in dict.fromkeys(r["network"] for r in runs if r["network"] != "pcg"):
        got = {r["scene"]: r for r in runs if r["network"] == name}
        targets += scene_targets(name, got, pcg)
    table = write_table(runs, nets, run_dir / "loop.md", common, lp.get("test_data"))
    plot_curves(runs, run_dir / "loop_volume.png")
    print(table)
    return {"runs": runs, "targets": targets, "test_residual": common,
            "training": {k: training_metrics(v) for k, v in nets.items()}}


def _print(r, kept=False):
    print(f"{r['network']:28s} {r['scene']:20s} {r['status']:10s} volume "
          f"{r['volume_min']:.3f}..{r['volume_max']:.3f} final {r['volume_final']:.3f} "
          f"drift {100 * r['drift']:.1f}%  residual median {r['residual_median']:.3g}  "
          f"solve {r['solve_ms']:.1f} ms/frame" + ("  (kept from an earlier call)" if kept else ""))
    sys.stdout.flush()


def scene_targets(name, got, pcg):
    """Issue 13's acceptance items for one network, for the scenes it ran."""
    t = []
    n = name.replace("+", "_")

    def v(scene, key):  # a run that stopped meets no volume bound
        r = got[scene]
        return r[key] if r["status"] == "ok" else float("nan")

    def drift_vs_pcg(scene, slack):
        if scene in got and scene in pcg:
            t.append(target(f"{n}_{scene}_drift_minus_pcg", got[scene]["drift"] -
                            pcg[scene]["drift"], "<=", slack))

    drift_vs_pcg("dam_obstacles_off", 0.05)
    if "ball_off" in got:
        t.append(target(f"{n}_ball_off_volume_final", v("ball_off", "volume_final"), ">=", 0.95))
    if "tank_off" in got:
        t.append(target(f"{n}_tank_off_volume_min", v("tank_off", "volume_min"), ">=", 0.9))
        t.append(target(f"{n}_tank_off_volume_max", v("tank_off", "volume_max"), "<=", 1.1))
    if "dam_break_default" in got and "dam_break_default" in pcg:
        a, b = got["dam_break_default"]["volume_final"], pcg["dam_break_default"]["volume_final"]
        t.append(target(f"{n}_dam_break_default_final_vs_pcg", abs(a - b) / b, "<=", 0.05))
    drift_vs_pcg("dam_obstacles_on", 0.02)
    if "ball_on" in got:
        t.append(target(f"{n}_ball_on_volume_min", v("ball_on", "volume_min"), ">=", 0.95))
        t.append(target(f"{n}_ball_on_volume_max", v("ball_on", "volume_max"), "<=", 1.05))
    return t


def write_table(runs, nets, path, common=None, test_data=None):
    scenes = list(dict.fromkeys(r["scene"] for r in runs))
    names = list(dict.fromkeys(r["network"] for r in runs))
    train = {k: {"test/rel_residual": common[k]} if common else training_metrics(v)
             for k, v in nets.items()}
    what = f"test rel. residual ({test_data})" if common else "test rel. residual (own run)"
    head = f"| network | {what} | " + " | ".join(
        f"{s}: drift / final / median res." for s in scenes) + " |"
    lines = [head, "|" + "---|" * (2 + len(scenes))]
    for name in names:
        base = name.split("+")[0]
        tr = train.get(base, {}).get("test/rel_residual")
        cells = []
        for s in scenes:
            r = next((x for x in runs if x["network"] == name and x["scene"] == s), None)
            if r is None:
                cells.append("")
            elif r["status"] != "ok":
                cells.append(f"{r['status']}")
            else:
                cells.append(f"{100 * r['drift']:.1f}% / {r['volume_final']:.3f} / "
                             f"{r['residual_median']:.2g}")
        lines.append(f"| {name} | {'' if tr is None else f'{tr:.3f}'} | " + " | ".join(cells)
                     + " |")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


def plot_curves(runs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in runs))
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.2), dpi=110,
                             squeeze=False)
    for ax, s in zip(axes[0], scenes):
        for r in (x for x in runs if x["scene"] == s):
            ax.plot(np.arange(len(r["volume_ratio"])), r["volume_ratio"], lw=1.2,
                    label=r["network"], color="k" if r["network"] == "pcg" else None)
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("frame")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("volume / initial volume")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

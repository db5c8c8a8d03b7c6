"""neuroflip-bench task=pareto: run time against error for every solver.

Two measurements, both on one scene from the same initial state:

* identical systems -- a PCG run keeps ``systems`` Poisson systems (with every field a
  network needs and the previous step's pressure for warm starts); every solver setting
  solves each of them, and we take its solve time against (a) the relative residual,
  (b) mean |div u| after projection (1/s) and (d) the pressure error
  ||p - p_ref|| / ||p_ref|| against PCG at ``reference_tol``;
* in the loop -- every setting simulates ``loop_frames`` frames and gives (c) the volume
  drift max_f |V_f / V_0 - 1|, and its distance from the volume curve of PCG at
  ``reference_tol`` (max_f |V_f - V_f^ref| / V_0; a splashing liquid's level-set volume
  drifts a few percent even under an exact projection, and an error that compresses the
  liquid can cancel that drift, so the first measure alone can flatter a bad solver),
  against its mean solve time per frame.

Solve times of the identical systems (the fastest of ``repeats`` solves, averaged over the
systems) are per solve times the reference run's substeps per frame, so both are "solve ms
per frame". Writes pareto.json, pareto.csv, pareto.md,
one Pareto plot per measure (pareto_<measure>.png) and TensorBoard hparams + figures.
"""

from __future__ import annotations

import json
import logging
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from neuroflip.bench.pareto_report import write_outputs
from neuroflip.bench.report import target
from neuroflip.pipeline.config import build_simulation, solver_conf, with_scene
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.simulation import RECORD_FIELDS
from neuroflip.sim.solvers import PCGSolver, make_solver

log = logging.getLogger("neuroflip.bench")


@dataclass
class Setting:
    family: str  # e.g. pcg, warm_pcg, jacobi, nn[beta1], hybrid, guarded, scipy_cg
    setting: str  # tol=1e-3, iters=50, ...
    make: object  # () -> the solver (built once, see `build`)
    warm: bool = False  # on identical systems, start from the previous step's pressure
    _solver: object = field(default=None, repr=False)

    def build(self):
        """The setting's solver, built on first use and reused: the solvers keep no state
        between solves but their counters, so the identical systems and the loop share it."""
        if self._solver is None:
            self._solver = self.make()
        return self._solver

    @property
    def label(self):
        return f"{self.family} {self.setting}".strip()


def _networks(p):
    """pareto.networks entries -> [(label, checkpoint or None)]."""
    out = []
    for entry in p.networks:
        entry = str(entry)
        if entry == "nn":
            out.append(("nn", None))
            continue
        label, path = entry.split(":", 1) if ":" in entry else (Path(entry).stem, entry)
        if not Path(path).is_file():
            raise ConfigError("pareto.networks", entry, "nn or LABEL:PATH of an existing .ckpt")
        out.append((label, path))
    if not out:
        raise ConfigError("pareto.networks", list(p.networks), "at least one network")
    return out


def settings(cfg) -> list[Setting]:
    """Every solver setting the bench measures, from the pareto section of the config."""
    from neuroflip.bench.peers import PyAMGSolver, ScipyCGSolver
    from neuroflip.learn.nn_solver import HybridSolver, NNSolver

    p = cfg.pareto
    nn = OmegaConf.to_container(cfg.nn, resolve=True)
    nn_kw = {k: nn[k] for k in ("warmup_frames", "device", "threads", "chunk", "precision")}
    out = []
    for tol in p.pcg_tols:
        t = float(tol)
        out.append(Setting("pcg", f"tol={t:.0e}", lambda t=t: PCGSolver(tol=t)))
        out.append(Setting("warm_pcg", f"tol={t:.0e}",
                           lambda t=t: make_solver("warm_pcg", tol=t), warm=True))
    for name, counts in (("jacobi", p.jacobi_iters), ("gauss_seidel", p.gs_iters)):
        for k in counts:
            out.append(Setting(name, f"iters={int(k)}",
                               lambda name=name, k=int(k): make_solver(name, tol=None,
                                                                       max_iters=k)))
    nets = _networks(p)
    for label, ckpt in nets:
        fam = "nn" if ckpt is None else f"nn[{label}]"
        out.append(Setting(fam, "", lambda c=ckpt: NNSolver(
            checkpoint=c, max_residual=float(nn["max_residual"]), fallback="error", **nn_kw)))
    dial_label, dial_ckpt = nets[0]
    suffix = "" if dial_ckpt is None else f"[{dial_label}]"
    for b in p.guard_bounds:
        out.append(Setting(f"guarded{suffix}", f"bound={float(b):g}", lambda b=float(b): NNSolver(
            checkpoint=dial_ckpt, max_residual=b, fallback="correct", **nn_kw)))
    for k in p.hybrid_iters:
        out.append(Setting(f"hybrid{suffix}", f"iters={int(k)}", lambda k=int(k): HybridSolver(
            checkpoint=dial_ckpt, tol=None, iters=k, **nn_kw)))
    for tol in p.hybrid_tols:
        out.append(Setting(f"hybrid{suffix}", f"tol={float(tol):.0e}",
                           lambda t=float(tol): HybridSolver(checkpoint=dial_ckpt, tol=t,
                                                             **nn_kw)))
    for tol in p.peer_tols:
        t = float(tol)
        out.append(Setting("scipy_cg", f"tol={t:.0e}", lambda t=t: ScipyCGSolver(tol=t)))
        out.append(Setting("pyamg", f"tol={t:.0e}", lambda t=t: PyAMGSolver(tol=t)))
    return out


def capture_systems(cfg, p):
    """The reference PCG run: ``systems`` systems spread over the frames after warm-up,
    each with its warm start (the previous step's pressure, per FLUID cell)."""
    c = cfg.copy()
    OmegaConf.update(c, "frames", int(p.warmup_frames + p.systems * p.every))
    sim = build_simulation(c, solver=PCGSolver(tol=float(p.capture_tol)),
                           capture=RECORD_FIELDS)
    sim.snapshot_live = True  # the network reads them, as in the loop
    for _ in range(p.warmup_frames):
        sim.advance_frame()
    systems, substeps = [], []
    for i in range(p.systems * p.every):
        substeps.append(sim.advance_frame()["substeps"])
        if i % p.every == 0:
            s = sim.last_system.detached()  # later frames reuse its grids
            box = s.extras["p_prev"]
            c0 = s.cells - s.lo.astype(s.cells.dtype)
            warm = np.ascontiguousarray(box[c0[:, 0], c0[:, 1], c0[:, 2]], dtype=np.float64)
            s.frame = 10 ** 6  # past any network's PCG warm-up
            systems.append((s, warm))
    return systems, statistics.fmean(substeps)


def measure_systems(st: Setting, systems, refs, repeats):
    solver = st.build()
    ms, res, div, perr, iters = [], [], [], [], []
    for (s, warm), pref in zip(systems, refs):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            try:
                r = solver.solve(s, warm.copy() if st.warm else None)
            except SimulationError as e:  # a network beyond its max_residual: no point
                log.warning("%s on identical systems: %s", st.label, e)
                return {k: float("nan") for k in ("ms_per_solve", "residual", "div_mean_abs",
                                                  "pressure_error", "iterations")}
            ts.append((time.perf_counter() - t0) * 1e3)
        ms.append(min(ts))  # the fastest of the repeats: the least disturbed by this machine
        p = np.asarray(r.p, dtype=np.float64)
        resid = s.d_hat - s.laplacian(p)
        res.append(s.relative_residual(p))
        div.append(float(np.abs(resid).mean() / s.dt))
        perr.append(float(np.linalg.norm(p - pref) / max(np.linalg.norm(pref), 1e-300)))
        iters.append(r.iterations)
    return {"ms_per_solve": statistics.fmean(ms), "residual": statistics.fmean(res),
            "div_mean_abs": statistics.fmean(div), "pressure_error": statistics.fmean(perr),
            "iterations": statistics.fmean(iters)}


def measure_loop(st: Setting, cfg, frames, reference=None, skip=0):
    """In the loop: volume drift and distance from ``reference``; solve and step ms are
    means over the frames after the first ``skip`` (the networks' PCG warm-up) for every
    setting alike."""
    c = cfg.copy()
    OmegaConf.update(c, "frames", int(frames))
    sim = build_simulation(c, solver=st.build())
    rows, status = [], "ok"
    try:
        for _ in range(frames):
            rows.append(sim.advance_frame())
    except SimulationError as e:
        status = f"failed at frame {sim.frame + 1}: {e.stage}"
    vr = [float(r["volume_ratio"]) for r in rows]
    drift = max((abs(v - 1.0) for v in vr), default=float("nan"))
    verr = max((abs(a - b) for a, b in zip(vr, reference or [])), default=float("nan"))
    return {"volume_ratios": vr,
            "volume_error": verr if status == "ok" and reference else float("nan"),
            "ms_loop": _mean_after(rows, "solve_ms", skip),
            "ms_loop_step": _mean_after(rows, "step_ms", skip),
            "volume_drift": drift if status == "ok" else float("nan"),
            "volume_ratio_final": vr[-1] if vr else float("nan"),
            "loop_frames": len(rows), "loop_status": status,
            "corrections": sum(int(r["nn_corrections"]) for r in rows),
            "fallbacks": sum(int(r["pcg_fallbacks"]) for r in rows)}


def _mean_after(rows, key, skip):
    later = rows[skip:] if len(rows) > skip else rows
    return statistics.fmean(float(r[key]) for r in later) if later else float("nan")


def default_guard_bound(cfg):
    """nn.guard_bound, or the max_residual of conf/solver/nn_guarded.yaml."""
    if cfg.nn.get("guard_bound") is not None:
        return float(cfg.nn.guard_bound)
    return float(solver_conf("nn_guarded")["max_residual"])


def bench_pareto(cfg: DictConfig, run_dir: Path) -> dict:
    p = cfg.pareto
    if p.get("replot"):  # restyle a finished run's plots and tables without measuring again
        data = json.loads(Path(p.replot).read_text())
        write_outputs(data["rows"], p, data["title"], run_dir)
        return {k: v for k, v in data.items() if k != "config"}
    guard_bound = default_guard_bound(cfg)
    if guard_bound not in [float(b) for b in p.guard_bounds]:  # the shipped default is shown
        OmegaConf.update(cfg, "pareto.guard_bounds", list(p.guard_bounds) + [guard_bound])
    c = with_scene(cfg, p.scene, "pareto.scene")
    OmegaConf.update(c, "resolution", int(p.resolution))
    numba.set_num_threads(max(cfg.thread_counts))
    todo = settings(cfg)
    for st in todo:  # every solver and checkpoint is built here, once: bad ones fail early
        st.build()
    systems, substeps = capture_systems(c, p)
    ref = PCGSolver(tol=float(p.reference_tol), max_iters=20000)
    refs = [ref.solve(s).p for s, _ in systems]
    n = int(statistics.median(s.n for s, _ in systems))
    title = (f"{p.scene} R={p.resolution}: {len(systems)} identical systems (median {n} FLUID "
             f"cells, {substeps:.1f} substeps/frame)" +
             (f"\nvolume drift: {p.loop_frames} frames in the loop" if p.loop else ""))
    print(title)
    reference = None
    if p.loop:  # the volume curve every setting is compared with
        ref_run = measure_loop(Setting("pcg", "reference", lambda: PCGSolver(
            tol=float(p.reference_tol), max_iters=20000)), c, int(p.loop_frames))
        reference = ref_run["volume_ratios"]
        print(f"reference PCG {float(p.reference_tol):.0e} in the loop: volume drift "
              f"{ref_run['volume_drift']:.4f}, final volume ratio "
              f"{ref_run['volume_ratio_final']:.4f}")
    rows = []
    bar = tqdm(todo, desc="pareto", unit="setting", file=sys.stderr, disable=not cfg.progress)
    for st in bar:
        bar.set_postfix_str(st.label)
        r = {"family": st.family, "setting": st.setting, "label": st.label}
        r.update(measure_systems(st, systems, refs, int(p.repeats)))
        r["ms_systems"] = r["ms_per_solve"] * substeps
        if p.loop:
            r.update(measure_loop(st, c, int(p.loop_frames), reference,
                                  skip=int(cfg.nn.warmup_frames)))
        rows.append(r)
        tqdm.write(f"{st.label:24s} {r['ms_systems']:8.2f} ms/frame  res {r['residual']:.2e}  "
                   f"div {r['div_mean_abs']:.2e}  p err {r['pressure_error']:.2e}" +
                   (f"  | loop {r['ms_loop']:8.2f} ms/frame drift {r['volume_drift']:.4f}"
                    f" vs ref {r['volume_error']:.4f} {r['loop_status']}" if p.loop else ""),
                   file=sys.stdout)
    bar.close()
    write_outputs(rows, p, title, run_dir)
    print("\n" + (run_dir / "pareto.md").read_text())
    targets = check_targets(rows, guard_bound) if p.loop else {}
    return {"title": title, "substeps_per_frame": substeps, "median_fluid_cells": n,
            "reference_volume_ratios": reference, "targets": targets, "rows": rows}


def _find(rows, family, setting):
    return next((r for r in rows if r["family"] == family and r["setting"] == setting), None)


def check_targets(rows, guard_bound):
    """The issue's targets, from the rows of one run (ratios of one run)."""
    out = {}
    hy = next((r for r in rows if r["family"].startswith("hybrid") and
               r["setting"] == "tol=1e-05"), None)
    warm, cold = _find(rows, "warm_pcg", "tol=1e-05"), _find(rows, "pcg", "tol=1e-05")
    gd = next((r for r in rows if r["family"].startswith("guarded") and
               r["setting"] == f"bound={guard_bound:g}"), None)
    if hy and warm:
        curve = max(abs(a - b) for a, b in zip(hy["volume_ratios"], warm["volume_ratios"]))
        out["hybrid_vs_warm_pcg"] = {
            "speedup_systems": warm["ms_systems"] / hy["ms_systems"],
            "speedup_loop": warm["ms_loop"] / hy["ms_loop"], "volume_curve_diff": curve}
        t = out["hybrid_vs_warm_pcg"]
        target("hybrid_vs_warm_pcg_systems", t["speedup_systems"], ">=", 1.5)
        target("hybrid_vs_warm_pcg_loop", t["speedup_loop"], ">=", 1.5)
        target("hybrid_volume_curve_vs_warm_pcg", curve, "<=", 0.005)
    if gd and cold:
        out["guarded_vs_pcg"] = {
            "drift_guarded": gd["volume_drift"], "drift_pcg": cold["volume_drift"],
            "speedup_loop": cold["ms_loop"] / gd["ms_loop"],
            "speedup_systems": cold["ms_systems"] / gd["ms_systems"]}
        t = out["guarded_vs_pcg"]
        target(f"guarded_{guard_bound:g}_drift_over_pcg", t["drift_guarded"] - t["drift_pcg"],
               "<=", 0.02)
        target(f"guarded_{guard_bound:g}_vs_cold_pcg_loop", t["speedup_loop"], ">=", 3.0)
        target(f"guarded_{guard_bound:g}_vs_cold_pcg_systems", t["speedup_systems"], ">=", 3.0)
    return out

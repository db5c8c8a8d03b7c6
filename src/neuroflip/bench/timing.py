"""Timing a simulation and its stages: median ms per frame of every stage over the frames
after a warm-up, and the fastest of a few repeats of one call."""

from __future__ import annotations

import statistics
import time

import numba
import numpy as np
from omegaconf import OmegaConf

from neuroflip.pipeline.config import build_simulation
from neuroflip.sim.simulation import PARTICLE_STAGES


def median(xs):
    return float(statistics.median(xs)) if xs else float("nan")


def mean(xs):
    return float(statistics.fmean(xs)) if xs else float("nan")


def timed(fn, repeats):
    """(median ms over ``repeats`` calls of fn, fn's last result)."""
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return median(ts), out


class _FrameLog:
    """One simulation's per-frame stage ms, rows and kept systems, frame by frame."""

    def __init__(self, sim, frames, keep_systems=0):
        self.sim, self.keep = sim, keep_systems
        self.every = max(1, frames // max(keep_systems, 1))
        self.per_frame, self.rows, self.systems, self.box = [], [], [], []

    def frame(self):
        sim = self.sim
        f = len(self.rows)
        before = dict(sim.stage_ms)
        self.rows.append(sim.advance_frame())
        self.box.append(int(np.prod(np.maximum(sim.hi - sim.lo, 0))))
        self.per_frame.append({k: v - before.get(k, 0.0) for k, v in sim.stage_ms.items()})
        if self.keep and f % self.every == 0 and len(self.systems) < self.keep:
            self.systems.append(sim.last_system.detached())

    def summary(self):
        per_frame, rows, sim = self.per_frame, self.rows, self.sim
        stages = sorted(per_frame[0])
        med = {k: median([p[k] for p in per_frame]) for k in stages}
        non_pressure = [sum(v for k, v in p.items() if k != "solve") for p in per_frame]
        particle = [sum(p.get(k, 0.0) for k in PARTICLE_STAGES) for p in per_frame]
        steps = [r["step_ms"] for r in rows]
        return {
            "stage_ms": med,
            "non_pressure_ms": median(non_pressure),
            "solve_ms": med["solve"],
            "particle_stages_ms": median(particle),
            "step_ms": median(steps),
            # the means: total time over the frames, per frame. A run whose substep count
            # changes within the frames has two clusters of frame times, and a median then
            # sits in one of them (or jumps between them with noise): ratios of runs are
            # ratios of these
            "step_ms_mean": mean(steps),
            "non_pressure_ms_mean": mean(non_pressure),
            "solve_ms_mean": mean([p["solve"] for p in per_frame]),
            "stage_ms_mean": {k: mean([p[k] for p in per_frame]) for k in stages},
            "substeps": [int(r["substeps"]) for r in rows],
            "particles": int(median([r["particles"] for r in rows])),
            "fluid_cells": int(median([r["fluid_cells"] for r in rows])),
            "pcg_iters_per_frame": median([r["solver_iters"] for r in rows]),
            "substeps_per_frame": median([r["substeps"] for r in rows]),
            "box_cells": int(median(self.box)),
            "grid": list(sim.grid.shape),
            "kernels": sim.params.kernels,
        }


def _warmed(cfg, resolution, warmup, frames):
    c = cfg.copy()
    OmegaConf.update(c, "resolution", resolution)
    OmegaConf.update(c, "frames", warmup + frames)
    sim = build_simulation(c)
    for _ in range(warmup):
        sim.advance_frame()
    return sim


def measure_run(cfg, resolution, threads, warmup, frames, keep_systems=0, rounds=1):
    """Run the config's scene at ``resolution`` with ``threads`` numba threads: per-frame
    stage ms over the ``frames`` after ``warmup`` (medians), and up to ``keep_systems``
    Poisson systems of the measured frames (detached copies, of the first round).

    ``rounds`` > 1: the frames run that many times, each from a fresh start (the runs are
    deterministic: the same frames), and each frame counts its fastest round (its least
    step time), with that round's stages, as ``nn_speed``'s whole-step bench counts them:
    a frame that a burst of this VM's noise slowed counts as fast as it runs. Within a
    frame the stages come from one execution, so a ratio of stages is one frame's. The
    first round's totals are kept as ``one_round`` (step, non-pressure and solve ms a
    frame: the means)."""
    numba.set_num_threads(threads)
    logs = []
    for r in range(max(1, int(rounds))):
        log = _FrameLog(_warmed(cfg, resolution, warmup, frames), frames,
                        keep_systems if r == 0 else 0)
        for _ in range(frames):
            log.frame()
        logs.append(log)
        if r:
            log.sim = None  # (the rows are all a later round gives)
    first = logs[0]
    if len(logs) == 1:
        return first.summary(), first.systems
    best = _FrameLog(first.sim, frames)
    for f in range(frames):
        r = min(range(len(logs)), key=lambda r: logs[r].rows[f]["step_ms"])
        best.rows.append(logs[r].rows[f])
        best.per_frame.append(logs[r].per_frame[f])
        best.box.append(logs[r].box[f])
    out = best.summary()
    one = first.summary()
    out["rounds"] = len(logs)
    out["one_round"] = {k: one[k] for k in ("step_ms_mean", "non_pressure_ms_mean",
                                            "solve_ms_mean", "particle_stages_ms")}
    return out, first.systems


def measure_runs_interleaved(cfgs, resolution, threads, warmup, frames):
    """``measure_run`` of several configs (the same scene with other solvers, say) whose
    measured frames alternate: frame f of every run, then frame f + 1 of every run, so
    that this machine's drift (30% within the hour on the VM) reaches every run alike and
    their ratios measure the runs, not the hour. Every run is built and warmed up first.
    A run that fails (SimulationError) gives None and the others go on."""
    logs = interleaved_frame_logs(cfgs, resolution, threads, warmup, frames)
    return [None if log is None else log.summary() for log in logs]


def interleaved_frame_logs(cfgs, resolution, threads, warmup, frames):
    """``measure_runs_interleaved``'s frame logs (``_FrameLog``: per-frame rows and stage
    ms), None for a run that failed."""
    from neuroflip.sim.errors import SimulationError

    numba.set_num_threads(threads)
    logs = []
    for c in cfgs:
        try:
            logs.append(_FrameLog(_warmed(c, resolution, warmup, frames), frames))
        except SimulationError as e:
            print(f"R={resolution}: {e}")
            logs.append(None)
    for _ in range(frames):
        for i, log in enumerate(logs):
            if log is None:
                continue
            try:
                log.frame()
            except SimulationError as e:
                print(f"R={resolution}: {e}")
                logs[i] = None
    return logs


def stage_unit_costs(entry):
    """ns per particle-substep for the particle stages, per FLUID cell-substep for the
    solve, per active-box cell-substep for the others: {stage: (ns, unit)} from a
    measure_run entry."""
    subs = max(entry["substeps_per_frame"], 1)
    out = {}
    for k, ms in entry["stage_ms"].items():
        if k == "solve":
            out[k] = (ms * 1e6 / (max(entry["fluid_cells"], 1) * subs), "FLUID cell")
        elif k in PARTICLE_STAGES:
            out[k] = (ms * 1e6 / (max(entry["particles"], 1) * subs), "particle")
        else:
            out[k] = (ms * 1e6 / (max(entry["box_cells"], 1) * subs), "cell")
    return out

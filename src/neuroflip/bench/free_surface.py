"""The free-surface condition measured (``neuroflip-bench task=free_surface``): standing
waves against linear theory and a resting tank, for each condition (``sim.free_surface``
cell and ghost).

* sloshing: the first mode of ``conf/scene/sloshing.yaml`` at several resolutions (and a
  wave of about half a cell); the period from the zero crossings of the end-to-end column
  height difference (from the level set) over the first ``periods`` periods, against
  omega^2 = g k tanh(k depth), and the damping as the amplitude ratio per period (the
  extremes between crossings, one period apart, geometric mean);
* rest: ``conf/scene/hydrostatic.yaml``: the fastest particle after ``frames`` frames, and
  the pressure against rho g h over the FLUID cells below the top layer, h measured from
  the surface the condition uses (the first AIR cell's centre; where phi crosses zero
  above the top FLUID cell for the ghost-fluid condition).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from neuroflip.bench.report import target
from neuroflip.pipeline.config import build_simulation, with_scene, with_sim
from neuroflip.sim.grid import FLUID


def end_difference(sim, ncols=4):
    """Column height at the left end minus at the right end (m), from the level set."""
    frac = np.clip(0.5 - sim.phi, 0, 1)
    col = frac.sum(axis=(1, 2)) / frac.shape[2] * sim.dx
    return float(col[:ncols].mean() - col[-ncols:].mean())


def linear_period(length, depth, g):
    k = math.pi / length
    return 2 * math.pi / math.sqrt(g * k * math.tanh(k * depth))


def zero_crossings(t, h):
    """The times where h(t) changes sign, interpolated linearly between samples."""
    t, h = np.asarray(t), np.asarray(h)
    idx = np.nonzero(np.sign(h[:-1]) != np.sign(h[1:]))[0]
    return t[idx] - h[idx] * (t[idx + 1] - t[idx]) / (h[idx + 1] - h[idx])


def wave_measures(t, h, periods):
    """Period (s) from the first 2 * periods zero crossings of h(t), and the amplitude ratio
    per period; NaN where the wave has fewer crossings (it died or crept)."""
    t, h = np.asarray(t), np.asarray(h)
    tc = zero_crossings(t, h)
    out = {"crossings": len(tc), "period": float("nan"), "damping": float("nan")}
    n = 2 * periods
    if len(tc) >= n + 1:
        out["period"] = float(2 * np.mean(np.diff(tc[:n + 1])))
    peaks = [float(np.abs(h[(t >= a) & (t < b)]).max()) for a, b in zip(tc[:-1], tc[1:])
             if np.any((t >= a) & (t < b))]
    peaks = [abs(float(h[0]))] + peaks  # the initial amplitude is the first extreme
    ratios = [b / a for a, b in zip(peaks[:-2], peaks[2:]) if a > 0][:periods]
    if ratios:
        out["damping"] = float(np.exp(np.mean(np.log(np.maximum(ratios, 1e-12)))))
    out["amplitudes"] = peaks[:2 * periods + 1]
    return out


def run_sloshing(cfg, resolution, amplitude, frames, periods):
    c = with_scene(cfg, "sloshing", "free_surface")
    OmegaConf.update(c, "resolution", int(resolution))
    OmegaConf.update(c, "frames", int(frames))
    if amplitude is not None:
        OmegaConf.update(c, "scene.liquid", [{**OmegaConf.to_container(c.scene.liquid[0]),
                                              "amplitude": float(amplitude)}], merge=False)
    sim = build_simulation(c)
    t, h = [0.0], [end_difference(sim)]
    for _ in range(frames):
        sim.advance_frame()
        t.append(sim.time)
        h.append(end_difference(sim))
    liquid = c.scene.liquid[0]
    theory = linear_period(sim.extent[0], float(liquid.depth), sim.params.gravity)
    m = wave_measures(t, h, periods)
    m.update(resolution=int(resolution), amplitude_m=float(liquid.amplitude),
             amplitude_cells=float(liquid.amplitude) / sim.dx, theory=theory,
             period_error=(m["period"] - theory) / theory, series=h, times=t)
    return m


def rest_measures(sim) -> dict:
    """The fastest particle, and the pressure against rho g h over the FLUID cells below the
    top layer, h measured from the surface the condition uses."""
    s = sim.last_system
    p = sim.p_prev * sim.params.rho * sim.dx ** 2 / s.dt ** 2  # p_hat -> Pa
    phi, fluid = sim.phi, sim.flags == FLUID
    yc = (np.arange(phi.shape[1]) + 0.5) * sim.dx
    top = fluid.sum(axis=1)  # FLUID cells per column: the first AIR cell's index
    if sim.params.free_surface == "ghost":  # p = 0 where phi crosses zero above the top cell
        a = np.take_along_axis(phi, top[:, None, :] - 1, 1)[:, 0]
        b = np.take_along_axis(phi, top[:, None, :], 1)[:, 0]
        surface = yc[top - 1] + a / (a - b) * sim.dx
    else:  # p = 0 at the first AIR cell's centre
        surface = yc[np.minimum(top, phi.shape[1] - 1)]
    h = surface[:, None, :] - yc[None, :, None]
    below = fluid & (np.arange(phi.shape[1])[None, :, None] < top[:, None, :] - 1)
    rgh = sim.params.rho * sim.params.gravity * h[below]
    err = np.abs(p[below] - rgh) / rgh
    return {"frames": sim.frame, "speed_max": float(np.sqrt((sim.vel ** 2).sum(1)).max()),
            "cells": int(below.sum()),
            "pressure_error_median": float(np.median(err)),
            "pressure_error_max": float(err.max()),
            "volume_ratio": float(sim.metrics()["volume_ratio"])}


def run_rest(cfg, frames):
    c = with_scene(cfg, "hydrostatic", "free_surface")
    OmegaConf.update(c, "frames", int(frames))
    sim = build_simulation(c)
    for _ in range(frames):
        sim.advance_frame()
    return rest_measures(sim)


def conditions(spec) -> dict:
    """name -> sim.* keys; a bare list of names means sim.free_surface=name."""
    if not hasattr(spec, "items"):
        return {str(c): {"free_surface": str(c)} for c in spec}
    return {str(k): dict(OmegaConf.to_container(v, resolve=True)) if v is not None else {}
            for k, v in spec.items()}


def bench_free_surface(cfg: DictConfig, run_dir: Path) -> dict:
    fs = cfg.free_surface
    out = {"conditions": {}}
    for cond, sim_keys in conditions(fs.conditions).items():
        c = with_sim(cfg, sim_keys)
        e = {"sim": sim_keys}
        e.update(sloshing={}, rest=run_rest(c, int(fs.rest_frames)))
        for R in fs.resolutions:
            e["sloshing"][str(R)] = run_sloshing(c, R, None, int(fs.frames), int(fs.periods))
        e["small_wave"] = run_sloshing(c, fs.small_wave.resolution, fs.small_wave.amplitude,
                                       int(fs.small_wave.frames), int(fs.periods))
        out["conditions"][str(cond)] = e
        small = f"R={fs.small_wave.resolution}, a={e['small_wave']['amplitude_cells']:.2f} cells"
        for key, m in [*((f"R={R}", e["sloshing"][str(R)]) for R in fs.resolutions),
                       (small, e["small_wave"])]:
            print(f"{cond:12s} sloshing {key:22s} period {m['period']:.4f} s (theory "
                  f"{m['theory']:.4f}, error {100 * m['period_error']:+.1f}%), amplitude ratio"
                  f" per period {m['damping']:.3f}, {m['crossings']} crossings")
        r = e["rest"]
        print(f"{cond:12s} rest: fastest particle {r['speed_max']:.2e} m/s after {r['frames']} "
              f"frames; p vs rho g h: median {100 * r['pressure_error_median']:.2f}%, max "
              f"{100 * r['pressure_error_max']:.2f}%; volume ratio {r['volume_ratio']:.4f}")
        sys.stdout.flush()
    targets = []
    for cond, e in out["conditions"].items():
        sw, d48 = e["small_wave"], e["sloshing"].get("48")
        targets.append(target(f"small_wave_period_error_{cond}", abs(sw["period_error"]),
                              "<=", 0.05))
        if d48 is not None:
            targets.append(target(f"sloshing_R48_period_error_{cond}",
                                  abs(d48["period_error"]), "<=", 0.03))
        targets.append(target(f"rest_speed_max_{cond}", e["rest"]["speed_max"], "<", 1e-3))
        targets.append(target(f"hydrostatic_error_median_{cond}",
                              e["rest"]["pressure_error_median"], "<=", 0.01))
    out["targets"] = targets
    plot_waves(out, run_dir / "free_surface.png")
    return out


def plot_waves(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = list(out["conditions"])
    keys = list(out["conditions"][conds[0]]["sloshing"]) + ["small"]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2), dpi=110,
                             squeeze=False)
    for ax, key in zip(axes[0], keys):
        for cond in conds:
            e = out["conditions"][cond]
            m = e["small_wave"] if key == "small" else e["sloshing"][key]
            h = np.asarray(m["series"]) / m["amplitude_m"] / 2
            err = m["period_error"]
            ax.plot(m["times"], h,
                    label=f"{cond} ({100 * err:+.1f}%)" if np.isfinite(err) else
                    f"{cond} (no period)")
        title = (f"R={m['resolution']}, wave {m['amplitude_cells']:.2f} cells")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time (s)")
        ax.axhline(0, color="grey", lw=0.5)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("end-to-end height / initial")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

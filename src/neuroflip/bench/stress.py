"""The stress suite (``neuroflip-bench task=stress``): long runs and odd scenes that must
not blow up.

Every case runs a scene with one solver and judges the run by explicit checks:
no NaN/inf (the simulator itself stops on one, naming frame and stage), the
level-set volume within a band of the initial volume, and the kinetic energy
per unit mass of liquid below ``g * H + v_wall^2`` (what falling the domain's
whole height, plus moving at the walls' peak speed, could give it; a blow-up
passes this within a few frames), and the fastest particle below four times
the speed of that fall plus the walls' (a local blow-up the mean would hide).
A case may instead expect the run to stop cleanly (a CFL bound that cannot be
met). ``tests/test_stress.py`` runs the same
cases, smaller, in every CI run and at full size under the ``slow`` marker.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from neuroflip.bench.stress_report import plot_tank, write_table
from neuroflip.io.runs import copy_outputs
from neuroflip.pipeline.config import (
    build_simulation,
    solver_conf,
    solver_from_config,
    with_scene,
    with_sim,
)
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.families import FAMILIES, make_scene
from neuroflip.sim.particles import max_speed


@dataclass
class Case:
    name: str
    what: str
    scene: object  # a conf/scene name or a scene dict
    solver: str = "pcg"  # a conf/solver name
    resolution: int = 24
    frames: int = 60
    sim: dict = field(default_factory=dict)  # sim.* overrides
    volume: tuple | None = (0.9, 1.1)  # volume_ratio band, or None (not judged)
    expect: str = "runs"  # runs | stops (a clean SimulationError at stage `stage`)
    stage: str = ""
    min_corrections: int = 0  # the guard must have acted at least this often
    required: bool = True  # False: shown for comparison, not judged
    scene_keys: dict = field(default_factory=dict)  # scene.* overrides


def _box(lo, hi):
    return {"shape": "box", "min": list(lo), "max": list(hi)}


def _scene(name, size, liquid, obstacles=(), open_sides=(), fps=60):
    return {"name": name, "size": list(size), "resolution": 24, "fps": fps, "frames": 60,
            "liquid": list(liquid), "obstacles": list(obstacles),
            "open_sides": list(open_sides), "motion": None}


def droplet_scene(resolution):
    """Sub-cell droplets in the air and a sheet one cell thick, over a shallow pool."""
    dx = 1.0 / resolution
    rng = np.random.default_rng(7)
    drops = [{"shape": "sphere", "center": [round(float(x), 4) for x in c],
              "radius": round(0.6 * dx, 5)}
             for c in rng.uniform([0.1, 0.45, 0.1], [0.9, 0.9, 0.9], size=(12, 3))]
    sheet = _box([0.2, 0.35, 0.2], [0.8, 0.35 + dx, 0.8])
    return _scene("droplets_and_sheet", [1, 1, 1], [_box([0, 0, 0], [1, 0.15, 1]), sheet]
                  + drops)


CASES = [
    # R = 40, 3000 frames: before the volume correction became the default, PCG's tank
    # drifted to a volume ratio of 1.105 here (the particles spread)
    Case("tank_pcg", "reciprocating tank, 3000 frames, PCG", "reciprocating_tank", "pcg",
         40, 3000),
    Case("tank_guarded_nn", "reciprocating tank, 3000 frames, guarded NN",
         "reciprocating_tank", "nn_guarded", 40, 3000),
    Case("tank_raw_nn", "reciprocating tank, raw NN (no guard), for comparison",
         "reciprocating_tank", "nn", 24, 600, required=False),
    # at 10 frames/s the CFL bound, not the frame rate, sets every substep
    Case("cfl_1", "dam break at 10 fps, substeps at the CFL bound (cfl = 1)", "dam_break",
         "pcg", 32, 25, {"cfl": 1.0}, scene_keys={"fps": 10}),
    # beyond the bound the question is stability; the volume lost grows with the step, so
    # its band is wider there
    Case("cfl_2", "the same, substeps twice the CFL bound (cfl = 2)", "dam_break", "pcg", 32,
         25, {"cfl": 2.0}, (0.8, 1.2), scene_keys={"fps": 10}),
    Case("cfl_4", "the same, substeps four times the CFL bound (cfl = 4)", "dam_break", "pcg",
         32, 25, {"cfl": 4.0}, (0.8, 1.2), scene_keys={"fps": 10}),
    Case("cfl_not_met", "the same with one substep per frame allowed: must stop cleanly",
         "dam_break", "pcg", 32, 25, {"max_substeps": 1}, None, "stops", "cfl",
         scene_keys={"fps": 10}),
    Case("closed_full_tank", "closed tank full of liquid (singular system)",
         _scene("closed_full_tank", [1, 1, 1], [_box([0, 0, 0], [1, 1, 1])]), "pcg", 16, 60,
         volume=(0.99, 1.01)),
    Case("droplets_and_sheet", "12 sub-cell droplets and a one-cell sheet", "droplets",
         "pcg", 32, 60, volume=None),
    Case("no_liquid", "a scene with no liquid, one obstacle",
         _scene("no_liquid", [1, 1, 1], [], [_box([0.4, 0, 0.4], [0.6, 0.3, 0.6])]),
         "pcg", 16, 20, volume=None),
    Case("every_wall", "liquid touching all six walls (a pool and a block on the ceiling)",
         _scene("every_wall", [1, 1, 1], [_box([0, 0, 0], [1, 0.35, 1]),
                                          _box([0.3, 0.6, 0.3], [0.7, 1, 0.7])]),
         "pcg", 24, 90, volume=(0.85, 1.15)),
    Case("random_families", "100 randomized training-family scenes (50 per family)",
         "families", "pcg", 32, 120, volume=(0.8, 1.2)),
    # p_hat there lay far beyond the range of the networks that read the pressure's level
    # (the guard corrected them); the shipped `local` reads the residual's shape, the same
    # at any depth, and needs no correction: the case asks for the volume only
    Case("nn_out_of_range", "resting tank, p_hat far beyond the training range, guarded NN",
         "hydrostatic", "nn_guarded", 24, 60, volume=(0.97, 1.03)),
    Case("nn_out_of_range_raw", "the same tank with the raw NN, for comparison",
         "hydrostatic", "nn", 24, 60, volume=(0.97, 1.03), required=False),
]


def _scene_cfg(cfg, scene, resolution):
    if isinstance(scene, str):
        c = with_scene(cfg, scene, "stress.cases")
    else:
        c = cfg.copy()
        OmegaConf.update(c, "scene", scene, merge=False)
    OmegaConf.update(c, "resolution", int(resolution))
    return c


def _solver(name):
    return solver_from_config(solver_conf(name))


def _wall_speed(sim):
    m = sim.spec.motion
    return 2 * math.pi * float(m["amplitude"]) / float(m["period"]) if m else 0.0


def _energy_bound(sim):
    """g * H + v_wall^2 per unit mass (J/kg)."""
    return sim.params.gravity * float(sim.extent[1]) + _wall_speed(sim) ** 2


def _speed_bound(sim):
    """4 (sqrt(2 g H) + v_wall): four times the speed of a fall through the whole domain
    plus the walls' peak speed (a dam-break front runs at 2 sqrt(g h), splashes faster)."""
    return 4.0 * (math.sqrt(2 * sim.params.gravity * float(sim.extent[1])) + _wall_speed(sim))


def run_scene(cfg, scene, case: Case, frames):
    """One simulation of a case; its rows and how it ended."""
    c = _scene_cfg(cfg, scene, case.resolution)
    OmegaConf.update(c, "frames", int(frames))
    c = with_sim(c, case.sim)
    for k, v in case.scene_keys.items():
        OmegaConf.update(c, f"scene.{k}", v)
    sim = build_simulation(c, solver=_solver(case.solver))
    rows, error = [sim.metrics()], None
    try:
        for _ in range(frames):
            row = sim.advance_frame()
            # the fastest particle, and the Courant number the last substep took with it
            row["speed_max"] = max_speed(sim.vel)
            row["courant"] = row["speed_max"] * row["dt"] / sim.dx
            rows.append(row)
    except SimulationError as e:
        error = e
    return sim, rows, error


def judge(case: Case, runs):
    """runs: [(sim, rows, error)] -> the case's row of the stress table."""
    problems, vmin, vmax, e_ratio, frames, corr = [], math.inf, -math.inf, 0.0, 0, 0
    courant, notes, speed_ratio = 0.0, [], 0.0
    for sim, rows, error in runs:
        frames += len(rows) - 1
        courant = max([courant] + [r["courant"] for r in rows[1:]])
        corr += sum(int(r["nn_corrections"]) for r in rows)
        if case.expect == "stops":
            if error is None:
                problems.append(f"{sim.spec.name}: ran on, expected a clean stop")
            elif error.stage != case.stage:
                problems.append(f"{sim.spec.name}: stopped at '{error.stage}'")
            else:
                notes.append(f"stopped: {error}")
            continue
        if error is not None:
            problems.append(f"{sim.spec.name}: {error}")
        if not (np.isfinite(sim.pos).all() and np.isfinite(sim.vel).all()):
            problems.append(f"{sim.spec.name}: non-finite particles")
        m_particle = sim.params.rho * sim.dx ** 3 / 8.0  # per unit mass, frame by frame
        ke = max(float(r["kinetic_energy"]) / (m_particle * max(int(r["particles"]), 1))
                 for r in rows)
        e_ratio = max(e_ratio, ke / _energy_bound(sim))
        speed_ratio = max([speed_ratio] + [r["speed_max"] / _speed_bound(sim) for r in rows[1:]])
        vr = [float(r["volume_ratio"]) for r in rows if math.isfinite(float(r["volume_ratio"]))]
        if vr:
            vmin, vmax = min(vmin, min(vr)), max(vmax, max(vr))
    if case.expect == "runs":
        if e_ratio > 1.0:
            problems.append(f"kinetic energy {e_ratio:.2f}x the bound")
        if speed_ratio > 1.0:
            problems.append(f"a particle at {speed_ratio:.2f}x the speed bound")
        if case.volume and vmin <= vmax and not (case.volume[0] <= vmin and
                                                 vmax <= case.volume[1]):
            problems.append(f"volume ratio [{vmin:.3f}, {vmax:.3f}] outside "
                            f"[{case.volume[0]}, {case.volume[1]}]")
        if corr < case.min_corrections:
            problems.append(f"the guard corrected {corr} steps, expected >= "
                            f"{case.min_corrections}")
    verdict = "pass" if not problems else ("FAIL" if case.required else "fails (not judged)")
    return {"case": case.name, "what": case.what, "solver": case.solver,
            "resolution": case.resolution, "runs": len(runs), "frames": frames,
            "volume_min": vmin if vmin <= vmax else float("nan"),
            "volume_max": vmax if vmin <= vmax else float("nan"),
            "energy_over_bound": e_ratio, "speed_over_bound": speed_ratio,
            "courant_max": courant, "corrections": corr,
            "verdict": verdict,
            "required": case.required, "problems": problems[:5], "notes": notes[:1]}


def run_case(cfg, case: Case, families_count=100, frames=None):
    frames = int(frames or case.frames)
    t0 = time.perf_counter()
    if case.scene == "families":
        runs = []
        for i in range(families_count):
            fam = FAMILIES[i % len(FAMILIES)]
            scene = make_scene(fam, i // len(FAMILIES), case.resolution, frames)
            runs.append(run_scene(cfg, scene, case, frames))
    elif case.scene == "droplets":
        runs = [run_scene(cfg, droplet_scene(case.resolution), case, frames)]
    else:
        runs = [run_scene(cfg, case.scene, case, frames)]
    row = judge(case, runs)
    row["seconds"] = time.perf_counter() - t0
    row["series"] = {r[0].spec.name: r[1] for r in runs} if len(runs) == 1 else {}
    return row


def bench_stress(cfg, run_dir: Path) -> dict:
    s = cfg.stress
    names = [c.name for c in CASES]
    chosen = list(s.cases) if s.cases else names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ConfigError("stress.cases", unknown, f"names from {names}")
    rows = []
    for case in (c for c in CASES if c.name in chosen):
        frames = max(1, int(s.frames_scale * case.frames)) if s.frames_scale != 1 else None
        row = run_case(cfg, case, int(s.families), frames)
        rows.append(row)
        print(f"{case.name:20s} {row['verdict']:18s} {row['frames']:6d} frames  "
              f"volume {row['volume_min']:.3f}..{row['volume_max']:.3f}  KE/bound "
              f"{row['energy_over_bound']:.3f}  speed/bound {row['speed_over_bound']:.3f}  "
              f"Courant {row['courant_max']:.2f}  "
              f"corrections {row['corrections']}  "
              f"({row['seconds']:.1f} s)" + ("" if not row["problems"] else
                                             "  " + "; ".join(row["problems"])))
        sys.stdout.flush()
    table = write_table(rows, run_dir / "stress.md")
    plot_tank(rows, run_dir / "stress_tank.png")
    print("\n" + table)
    if s.figures_dir:
        copy_outputs(run_dir, ["stress.md", "stress_tank.png"], s.figures_dir)
        print(f"copied the stress table and the tank figure to {s.figures_dir}/")
    failed = [r["case"] for r in rows if r["verdict"] == "FAIL"]
    if failed:
        print(f"stress cases that failed: {failed}")
    for r in rows:
        r.pop("series")
    return {"rows": rows, "failed": failed}

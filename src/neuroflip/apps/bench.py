"""neuroflip-bench: per-stage timings of the FLIP step and the PCG against its peers.

Prints a table and writes ``bench_sim.json`` in the run directory. Ratios are
measured within one run, on the same frames, so the machine's noise cancels.
"""

from __future__ import annotations

import json
import logging
import statistics
import sys
import time
from pathlib import Path

import hydra
import numba
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from neuroflip.apps.common import CONF_DIR, build_simulation, exit_bad_config
from neuroflip.sim.errors import ConfigError
from neuroflip.sim.simulation import PARTICLE_STAGES
from neuroflip.sim.solvers import PCGSolver

log = logging.getLogger("neuroflip.bench")


def _median(xs):
    return float(statistics.median(xs)) if xs else float("nan")


def measure_run(cfg, resolution, threads, warmup, frames, keep_systems=0):
    """Run the scene; per-frame stage ms over the measured frames (and a few systems)."""
    numba.set_num_threads(threads)
    c = cfg.copy()
    OmegaConf.update(c, "resolution", resolution)
    OmegaConf.update(c, "frames", warmup + frames)
    sim = build_simulation(c)
    for _ in range(warmup):
        sim.advance_frame()
    per_frame, rows, systems = [], [], []
    every = max(1, frames // max(keep_systems, 1))
    for f in range(frames):
        before = dict(sim.stage_ms)
        rows.append(sim.advance_frame())
        per_frame.append({k: v - before.get(k, 0.0) for k, v in sim.stage_ms.items()})
        if keep_systems and f % every == 0 and len(systems) < keep_systems:
            systems.append(sim.last_system.detached())
    stages = sorted(per_frame[0])
    med = {k: _median([p[k] for p in per_frame]) for k in stages}
    non_pressure = [sum(v for k, v in p.items() if k != "solve") for p in per_frame]
    particle = [sum(p[k] for k in PARTICLE_STAGES) for p in per_frame]
    return {
        "stage_ms": med,
        "non_pressure_ms": _median(non_pressure),
        "solve_ms": med["solve"],
        "particle_stages_ms": _median(particle),
        "step_ms": _median([r["step_ms"] for r in rows]),
        "particles": int(_median([r["particles"] for r in rows])),
        "fluid_cells": int(_median([r["fluid_cells"] for r in rows])),
        "pcg_iters_per_frame": _median([r["solver_iters"] for r in rows]),
        "substeps_per_frame": _median([r["substeps"] for r in rows]),
        "grid": list(sim.grid.shape),
    }, systems


def _timed(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return _median(ts), out


def compare_peers(systems, tol, repeats):
    """Our MIC(0)-PCG against scipy CG and pyamg SA-CG on identical systems, all to tol."""
    import pyamg
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    out = []
    ours = PCGSolver(tol=tol)
    for s in systems:
        if s.has_singular:  # peers would need the nullspace treatment too; keep it fair
            continue
        data, idx, ptr = s.matrix_csr()
        A = sp.csr_matrix((data, idx, ptr), shape=(s.n, s.n))
        b = -s.d_hat
        ms_ours, r = _timed(lambda s=s: ours.solve(s), repeats)
        def scipy_cg(A=A, b=b):
            count = [0]

            def cb(_):
                count[0] += 1

            x, _info = spla.cg(A, b, rtol=tol, atol=0.0, maxiter=20000, callback=cb)
            return x, count[0]

        ms_sc, (x_sc, it_sc) = _timed(scipy_cg, repeats)

        def amg(A=A, b=b):
            ml = pyamg.smoothed_aggregation_solver(A, symmetry="symmetric")
            res = []
            x = ml.solve(b, tol=tol, accel="cg", maxiter=500, residuals=res)
            return x, len(res) - 1

        ms_amg, (x_amg, it_amg) = _timed(amg, repeats)
        out.append({
            "unknowns": s.n,
            "ours_ms": ms_ours, "ours_iters": r.iterations, "ours_residual": r.residual,
            "scipy_cg_ms": ms_sc, "scipy_cg_iters": it_sc,
            "scipy_cg_residual": s.relative_residual(x_sc),
            "pyamg_ms": ms_amg, "pyamg_iters": it_amg,
            "pyamg_residual": s.relative_residual(x_amg),
        })
    return out


def bench_sim(cfg: DictConfig, run_dir: Path) -> dict:
    results = {"scene": cfg.scene.name, "cpu_threads": numba.config.NUMBA_NUM_THREADS,
               "resolutions": {}}
    threads_max = max(cfg.thread_counts)
    for R in cfg.resolutions:
        t0 = time.perf_counter()
        main, systems = measure_run(cfg, R, threads_max, cfg.warmup_frames, cfg.frames,
                                    keep_systems=cfg.peer_systems)
        by_threads = {threads_max: main}
        for t in cfg.thread_counts:
            if t != threads_max:
                by_threads[t], _ = measure_run(cfg, R, t, cfg.warmup_frames, cfg.frames)
        numba.set_num_threads(threads_max)
        peers = compare_peers(systems, float(cfg.solver.tol), int(cfg.peer_repeats))
        t1 = min(cfg.thread_counts)
        entry = dict(main)
        entry["non_pressure_over_solve"] = main["non_pressure_ms"] / main["solve_ms"]
        entry["threads"] = {str(t): {"particle_stages_ms": v["particle_stages_ms"],
                                     "step_ms": v["step_ms"], "stage_ms": v["stage_ms"]}
                            for t, v in by_threads.items()}
        entry["particle_speedup"] = (by_threads[t1]["particle_stages_ms"]
                                     / main["particle_stages_ms"]) if t1 != threads_max else 1.0
        entry["peers"] = peers
        if peers:
            entry["speedup_vs_scipy_cg"] = _median([p["scipy_cg_ms"] / p["ours_ms"] for p in peers])
            entry["speedup_vs_pyamg"] = _median([p["pyamg_ms"] / p["ours_ms"] for p in peers])
        entry["bench_s"] = time.perf_counter() - t0
        results["resolutions"][str(R)] = entry
        print_entry(R, entry, threads_max, t1)
    return results


def print_entry(R, e, tmax, t1):
    st = e["stage_ms"]
    print(f"\n== R = {R}  grid {e['grid']}  particles {e['particles']}  "
          f"FLUID cells {e['fluid_cells']}  PCG iters/frame {e['pcg_iters_per_frame']:.0f}  "
          f"substeps/frame {e['substeps_per_frame']:.0f}")
    print("   median ms per frame by stage (" + f"{tmax} threads): " +
          "  ".join(f"{k} {v:.2f}" for k, v in st.items()))
    print(f"   non-pressure stages {e['non_pressure_ms']:.2f} ms vs PCG solve "
          f"{e['solve_ms']:.2f} ms  ->  ratio {e['non_pressure_over_solve']:.2f} (target <= 1)")
    for p in e["peers"]:
        print(f"   system n={p['unknowns']}: ours {p['ours_ms']:.2f} ms ({p['ours_iters']} it, "
              f"res {p['ours_residual']:.1e}) | scipy CG {p['scipy_cg_ms']:.2f} ms "
              f"({p['scipy_cg_iters']} it) | pyamg SA-CG setup+solve {p['pyamg_ms']:.2f} ms "
              f"({p['pyamg_iters']} it)")
    if e["peers"]:
        print(f"   MIC(0)-PCG speedup: {e['speedup_vs_scipy_cg']:.2f}x vs scipy CG "
              "(target >= 1.5), "
              f"{e['speedup_vs_pyamg']:.2f}x vs pyamg (target >= 2)")
    if t1 != tmax:
        print(f"   particle stages {e['threads'][str(t1)]['particle_stages_ms']:.2f} ms "
              f"({t1} thread) vs {e['particle_stages_ms']:.2f} ms ({tmax}) -> "
              f"{e['particle_speedup']:.2f}x (target >= 1.6)")
    sys.stdout.flush()


TASKS = {"sim": (bench_sim, "bench_sim.json")}  # more tasks are registered below


# ------------------------------------------------------------------ Table 1


def with_scene(cfg, scene, key):
    """A copy of the bench config with conf/scene/<scene>.yaml as its scene."""
    path = Path(CONF_DIR) / "scene" / f"{scene}.yaml"
    if not path.is_file():
        raise ConfigError(key, scene, "names of files in conf/scene/")
    c = cfg.copy()
    OmegaConf.update(c, "scene", OmegaConf.load(path), merge=False)
    return c


def _solver_cfg(name, cfg):
    from neuroflip.apps.evaluate import parse_solver

    nn_opts = OmegaConf.to_container(cfg.nn, resolve=True)
    return parse_solver(name, nn_opts)


def bench_table1(cfg: DictConfig, run_dir: Path) -> dict:
    """Average ms per frame of the pressure solve (and of the whole step) per solver,
    scene and resolution, over frames after the NN's PCG warm-up (the paper's Table 1)."""
    from neuroflip.apps.common import solver_from_config

    t = cfg.table1
    rows = []
    numba.set_num_threads(max(cfg.thread_counts))
    for scene in t.scenes:
        scfg = with_scene(cfg, scene, "table1.scenes")
        for R in t.resolutions:
            for name in t.solvers:
                label, solver_cfg = _solver_cfg(name, cfg)
                c = scfg.copy()
                OmegaConf.update(c, "resolution", int(R))
                OmegaConf.update(c, "frames", int(t.warmup_frames + t.frames))
                sim = build_simulation(c, solver=solver_from_config(solver_cfg))
                for _ in range(t.warmup_frames):
                    sim.advance_frame()
                meas = [sim.advance_frame() for _ in range(t.frames)]
                row = {"scene": scene, "resolution": int(R), "solver": label,
                       "fluid_cells": int(_median([r["fluid_cells"] for r in meas])),
                       "solve_ms": statistics.fmean(r["solve_ms"] for r in meas),
                       "step_ms": statistics.fmean(r["step_ms"] for r in meas),
                       "iters_per_frame": statistics.fmean(r["solver_iters"] for r in meas),
                       "residual_max": max(r["solver_residual"] for r in meas)}
                rows.append(row)
                print(f"{scene:18s} R={R:<4d} {label:13s} solve {row['solve_ms']:9.2f} ms/frame"
                      f"  step {row['step_ms']:9.2f}  iters {row['iters_per_frame']:8.1f}"
                      f"  residual <= {row['residual_max']:.1e}  cells {row['fluid_cells']}")
                sys.stdout.flush()
    write_table1(rows, run_dir, list(t.solvers))
    return {"rows": rows}


def write_table1(rows, run_dir, solvers):
    import csv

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


# ------------------------------------------------------------------ NN speed


def fp32_peak_gflops(n=2048, repeats=5):
    """Measured fp32 matmul rate of this machine (torch, its default threads)."""
    import torch

    a = torch.randn(n, n)
    b = torch.randn(n, n)
    torch.mm(a, b)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b)
        ts.append(time.perf_counter() - t0)
    return 2 * n ** 3 / min(ts) / 1e9


def bench_nn_speed(cfg: DictConfig, run_dir: Path) -> dict:
    """NN solve against cold PCG (1e-5) on identical systems of one scene at several
    resolutions; features + forward ns per FLUID cell against the machine's fp32 peak."""
    from neuroflip.apps.common import solver_from_config
    from neuroflip.learn.nn_solver import NNSolver

    s = cfg.nn_speed
    numba.set_num_threads(max(cfg.thread_counts))
    peak = fp32_peak_gflops()
    label, ncfg = _solver_cfg(s.network, cfg)
    nn = solver_from_config(ncfg)
    assert isinstance(nn, NNSolver)
    dim = nn.module.net.net[0].in_features
    widths = [m.out_features for m in nn.module.net.net if hasattr(m, "out_features")]
    flops_per_cell = 2 * sum(i * o for i, o in zip([dim] + widths[:-1], widths))
    pcg = PCGSolver(tol=float(cfg.solver.tol))
    out = {"peak_gflops": peak, "flops_per_cell": flops_per_cell, "resolutions": {}}
    print(f"fp32 matmul peak here: {peak:.1f} GFLOP/s; the MLP costs {flops_per_cell} FLOP/cell")
    for R in s.resolutions:
        c = cfg.copy()
        OmegaConf.update(c, "resolution", int(R))
        OmegaConf.update(c, "frames", int(s.warmup_frames + s.systems))
        sim = build_simulation(c, capture=frozenset({"p_prev", "phi", "u_star", "u_prev"}))
        for _ in range(s.warmup_frames):
            sim.advance_frame()
        systems = []
        for _ in range(s.systems):
            sim.advance_frame()
            systems.append(sim.last_system.detached())
        res = []
        for sys_ in systems:
            sys_.frame = 10 ** 6  # past the warm-up: the network answers
            ms_pcg, r = _timed(lambda s_=sys_: pcg.solve(s_), int(cfg.peer_repeats))
            ms_nn, rn = _timed(lambda s_=sys_: nn.solve(s_), int(cfg.peer_repeats))
            tim = dict(nn.last_timing)
            res.append({"cells": sys_.n, "pcg_ms": ms_pcg, "pcg_iters": r.iterations,
                        "nn_ms": ms_nn, "nn_residual": rn.residual,
                        "features_ns_per_cell": tim["features_ms"] * 1e6 / sys_.n,
                        "forward_ns_per_cell": tim["forward_ms"] * 1e6 / sys_.n})
        e = {"grid": list(sim.grid.shape), "systems": res,
             "pcg_ms": _median([x["pcg_ms"] for x in res]),
             "nn_ms": _median([x["nn_ms"] for x in res]),
             "cells": int(_median([x["cells"] for x in res])),
             "features_ns_per_cell": _median([x["features_ns_per_cell"] for x in res]),
             "forward_ns_per_cell": _median([x["forward_ns_per_cell"] for x in res])}
        e["speedup"] = e["pcg_ms"] / e["nn_ms"]
        e["forward_fraction_of_peak"] = flops_per_cell / (e["forward_ns_per_cell"] * 1e-9) \
            / (peak * 1e9)
        out["resolutions"][str(R)] = e
        print(f"R={R:<4d} grid {e['grid']} FLUID cells {e['cells']:8d}: cold PCG {e['pcg_ms']:8.2f}"
              f" ms  NN {e['nn_ms']:8.2f} ms  -> {e['speedup']:.2f}x (target >= 5 at 80)  |"
              f" features {e['features_ns_per_cell']:.1f} ns/cell, forward "
              f"{e['forward_ns_per_cell']:.1f} ns/cell = "
              f"{100 * e['forward_fraction_of_peak']:.1f}% of fp32 peak")
        sys.stdout.flush()
    return out


TASKS["table1"] = (bench_table1, "table1.json")
TASKS["nn_speed"] = (bench_nn_speed, "nn_speed.json")


def bench_restrictions(cfg: DictConfig, run_dir: Path) -> dict:
    """ms per frame with the restrictions on and off, on a sparse scene and a full one: what
    skipping the empty grid buys. Off = sim.active_region (grid kernels over the liquid's
    box) and sim.fluid_only (solvers over FLUID cells) both false. The particle stages
    (p2g, g2p, advect) cost the same either way, so the step's speedup is printed beside
    that of the solve and of the grid stages the restrictions act on."""
    r = cfg.restrictions
    threads = max(cfg.thread_counts)
    modes = {"on": (True, True), "grid_off": (False, True), "off": (False, False)}
    out = {}
    for scene in r.scenes:
        c = with_scene(cfg, scene, "restrictions.scenes")
        m = {}
        for mode, (active, fluid_only) in modes.items():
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
              f"{e['speedup']:.2f}x (target >= 3 on a sparse scene) | solve "
              f"{e['speedup_solve']:.2f}x, grid stages + solve {e['speedup_grid_stages']:.2f}x;"
              f" particle stages {e['on']['particle_stages_ms']:.1f} ms either way")
        sys.stdout.flush()
    return out


TASKS["restrictions"] = (bench_restrictions, "restrictions.json")


# their modules import this one's helpers inside their functions, so these imports are safe
from neuroflip.apps.pareto import bench_pareto  # noqa: E402
from neuroflip.apps.stress import bench_stress  # noqa: E402

TASKS["pareto"] = (bench_pareto, "pareto.json")
TASKS["stress"] = (bench_stress, "stress.json")


@hydra.main(config_path=CONF_DIR, config_name="bench", version_base="1.3")
def _main(cfg: DictConfig):
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if cfg.task not in TASKS:
        exit_bad_config(ConfigError("task", cfg.task, f"one of {sorted(TASKS)}"))
    fn, name = TASKS[cfg.task]
    try:
        for t in cfg.thread_counts:
            if not 1 <= int(t) <= numba.config.NUMBA_NUM_THREADS:
                raise ConfigError("thread_counts", list(cfg.thread_counts),
                                  f"integers in [1, {numba.config.NUMBA_NUM_THREADS}]")
        results = fn(cfg, run_dir)
    except ConfigError as e:
        exit_bad_config(e)
    results["config"] = OmegaConf.to_container(cfg, resolve=True)
    path = run_dir / name
    path.write_text(json.dumps(results, indent=2))
    print(f"\nwrote {path}")
    if results.get("failed"):  # the stress suite: a failed required case fails the command
        sys.exit(1)


def main():
    _main()


if __name__ == "__main__":
    main()

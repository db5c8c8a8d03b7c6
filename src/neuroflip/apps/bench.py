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
            systems.append(sim.last_system)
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


TASKS = {"sim": (bench_sim, "bench_sim.json")}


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


def main():
    _main()


if __name__ == "__main__":
    main()

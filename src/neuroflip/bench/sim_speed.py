"""The simulator's speed (``neuroflip-bench task=sim``): median ms per frame of every stage
of the FLIP step at several resolutions, our PCG against its peers on systems of the same
frames, and the particle stages' scaling from one thread to all. Ratios are measured within
one run, on the same frames, so the machine's noise cancels."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numba
from omegaconf import DictConfig

from neuroflip.bench.peers import compare_peers, speedups
from neuroflip.bench.report import target
from neuroflip.bench.timing import measure_run, stage_unit_costs
from neuroflip.pipeline.config import with_sim


def bench_sim(cfg: DictConfig, run_dir: Path) -> dict:
    results = {"scene": cfg.scene.name, "cpu_threads": numba.config.NUMBA_NUM_THREADS,
               "resolutions": {}, "targets": []}
    threads_max = max(cfg.thread_counts)
    for R in cfg.resolutions:
        t0 = time.perf_counter()
        rounds = int(cfg.get("rounds", 1))
        main, systems = measure_run(cfg, R, threads_max, cfg.warmup_frames, cfg.frames,
                                    keep_systems=cfg.peer_systems, rounds=rounds)
        by_threads = {threads_max: main}
        for t in cfg.thread_counts:
            if t != threads_max:
                by_threads[t], _ = measure_run(cfg, R, t, cfg.warmup_frames, cfg.frames,
                                               rounds=rounds)
        if cfg.get("compare_kernels") and main["kernels"] != "reference":
            c = with_sim(cfg, {"kernels": "reference"})
            ref, _ = measure_run(c, R, threads_max, cfg.warmup_frames, cfg.frames)
            main["reference_non_pressure_ms"] = ref["non_pressure_ms"]
            main["reference_stage_ms"] = ref["stage_ms"]
        numba.set_num_threads(threads_max)
        peers = compare_peers(systems, float(cfg.solver.tol), int(cfg.peer_repeats))
        t1 = min(cfg.thread_counts)
        entry = dict(main)
        # the ratio of the totals over the frames (since 2026-12-18 afternoon; before, of
        # the medians, which a window whose substep count changes splits into clusters:
        # at R = 80 frames 31-50 take 3-5 substeps), the medians' kept beside it
        entry["non_pressure_over_solve"] = (main["non_pressure_ms_mean"]
                                            / main["solve_ms_mean"])
        entry["non_pressure_over_solve_median"] = main["non_pressure_ms"] / main["solve_ms"]
        if "one_round" in main:  # (rounds > 1: the first round's ratio, printed beside it)
            one = main["one_round"]
            entry["non_pressure_over_solve_one_round"] = (one["non_pressure_ms_mean"]
                                                          / one["solve_ms_mean"])
        entry["substeps"] = main["substeps"]
        entry["threads"] = {str(t): {"particle_stages_ms": v["particle_stages_ms"],
                                     "step_ms": v["step_ms"], "stage_ms": v["stage_ms"]}
                            for t, v in by_threads.items()}
        entry["particle_speedup"] = (by_threads[t1]["particle_stages_ms"]
                                     / main["particle_stages_ms"]) if t1 != threads_max else 1.0
        entry["unit_costs_ns"] = {k: v[0] for k, v in stage_unit_costs(main).items()}
        entry["peers"] = peers
        if peers:
            entry.update(speedups(peers))
        entry["bench_s"] = time.perf_counter() - t0
        results["resolutions"][str(R)] = entry
        print_entry(R, entry, threads_max, t1)
        results["targets"] += entry_targets(R, entry, t1 != threads_max)
    return results


def entry_targets(R, e, scaled):
    """The simulator's speed targets at one resolution, as target lines."""
    out = [target(f"non_pressure_over_solve_R{R}", e["non_pressure_over_solve"], "<=", 3.0)]
    if e["peers"]:
        out.append(target(f"pcg_vs_scipy_cg_R{R}", e["speedup_vs_scipy_cg"], ">=", 1.5))
        out.append(target(f"pcg_vs_pyamg_R{R}", e["speedup_vs_pyamg"], ">=", 2.0))
    if scaled:
        out.append(target(f"particle_stages_thread_scaling_R{R}", e["particle_speedup"], ">=",
                          1.6))
    sys.stdout.flush()
    return out


def print_entry(R, e, tmax, t1):
    st = e["stage_ms"]
    print(f"\n== R = {R}  grid {e['grid']}  particles {e['particles']}  "
          f"FLUID cells {e['fluid_cells']}  PCG iters/frame {e['pcg_iters_per_frame']:.0f}  "
          f"substeps/frame {e['substeps_per_frame']:.0f}")
    print("   median ms per frame by stage (" + f"{tmax} threads): " +
          "  ".join(f"{k} {v:.2f}" for k, v in st.items()))
    print(f"   non-pressure stages {e['non_pressure_ms_mean']:.2f} ms vs PCG solve "
          f"{e['solve_ms_mean']:.2f} ms a frame (means: the totals over the frames)  ->  "
          f"ratio {e['non_pressure_over_solve']:.2f} (of the medians "
          f"{e['non_pressure_over_solve_median']:.2f}; {min(e['substeps'])}-"
          f"{max(e['substeps'])} substeps a frame)")
    if "rounds" in e:
        print(f"   each frame its fastest of {e['rounds']} rounds (its least step time, with "
              f"that round's stages); the first round alone: ratio "
              f"{e['non_pressure_over_solve_one_round']:.2f}")
    if "reference_non_pressure_ms" in e:
        print(f"   the reference kernels (sim.kernels=reference), same run: non-pressure "
              f"{e['reference_non_pressure_ms']:.2f} ms  ->  fast path "
              f"{e['reference_non_pressure_ms'] / e['non_pressure_ms']:.2f}x faster; by stage: "
              + "  ".join(f"{k} {v:.2f}" for k, v in e["reference_stage_ms"].items()))
    for p in e["peers"]:
        print(f"   system n={p['unknowns']}: ours {p['ours_ms']:.2f} ms ({p['ours_iters']} it, "
              f"res {p['ours_residual']:.1e}) | scipy CG {p['scipy_cg_ms']:.2f} ms "
              f"({p['scipy_cg_iters']} it) | pyamg SA-CG setup+solve {p['pyamg_ms']:.2f} ms "
              f"({p['pyamg_iters']} it)")
    if e["peers"]:
        print(f"   MIC(0)-PCG speedup: {e['speedup_vs_scipy_cg']:.2f}x vs scipy CG, "
              f"{e['speedup_vs_pyamg']:.2f}x vs pyamg")
    print("   ns per particle-substep (particle stages) / per active-box cell-substep "
          f"({e['box_cells']} cells): " + "  ".join(
              f"{k} {ns:.1f}/{u}" for k, (ns, u) in stage_unit_costs(e).items()))
    if t1 != tmax:
        one = e["threads"][str(t1)]["stage_ms"]
        print(f"   {t1} -> {tmax} thread scaling by stage: " + "  ".join(
            f"{k} {one[k] / v:.2f}x" for k, v in st.items() if k in one and v > 0))
        print(f"   particle stages {e['threads'][str(t1)]['particle_stages_ms']:.2f} ms "
              f"({t1} thread) vs {e['particle_stages_ms']:.2f} ms ({tmax}) -> "
              f"{e['particle_speedup']:.2f}x")
    sys.stdout.flush()

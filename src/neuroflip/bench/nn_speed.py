"""The network's speed (``neuroflip-bench task=nn_speed``): the NN solve against cold PCG
(1e-5) on identical systems of one scene at several resolutions; features + forward ns per
FLUID cell against the machine's measured fp32 and bf16 matmul rates; and the whole step
with the network against the step with PCG."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numba
import numpy as np
from omegaconf import DictConfig, OmegaConf

from neuroflip.bench.report import target
from neuroflip.bench.timing import median, timed
from neuroflip.pipeline.config import build_simulation, solver_entry, solver_from_config
from neuroflip.sim.solvers import PCGSolver

# resolution -> the speedup over cold PCG the network's path should reach there
SPEED_BOUNDS = {80: 3.0, 160: 5.0}


def fp32_peak_gflops(n=2048, repeats=5, dtype=None):
    """Measured matmul rate of this machine (torch, its default threads), fp32 or the
    given dtype (bf16: AMX / AVX512-BF16 where the CPU has them)."""
    import torch

    dtype = dtype or torch.float32
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    torch.mm(a, b)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b)
        ts.append(time.perf_counter() - t0)
    return 2 * n ** 3 / min(ts) / 1e9


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def mlp_flops_per_cell(module) -> int:
    """Multiply-adds of one forward pass of the pressure MLP, times 2."""
    dim = module.net.net[0].in_features
    widths = [m.out_features for m in module.net.net if hasattr(m, "out_features")]
    return 2 * sum(i * o for i, o in zip([dim] + widths[:-1], widths))


def bench_nn_speed(cfg: DictConfig, run_dir: Path) -> dict:
    import torch

    from neuroflip.learn.nn_solver import NNSolver, native_bf16

    s = cfg.nn_speed
    numba.set_num_threads(max(cfg.thread_counts))
    peak = fp32_peak_gflops()
    # emulated bf16 (no AMX / AVX512-BF16) runs at ~0.3 GFLOP/s: a 2048^2 product would
    # take a minute a repeat, so there the rate is read off 512^2 products
    peak16 = fp32_peak_gflops(n=2048 if native_bf16() else 512, dtype=torch.bfloat16)
    _label, ncfg = solver_entry(s.network, cfg)
    nn = solver_from_config(ncfg)
    assert isinstance(nn, NNSolver)
    flops_per_cell = mlp_flops_per_cell(nn.module)
    pcg = PCGSolver(tol=float(cfg.solver.tol))
    out = {"peak_gflops": peak, "bf16_peak_gflops": peak16, "flops_per_cell": flops_per_cell,
           "precision": nn.precision, "cpu": cpu_model(), "native_bf16": native_bf16(),
           "fused_inputs": bool(nn.fast), "fused_forward": bool(nn.fused_forward),
           "engine": nn.engine, "resolutions": {},
           "targets": []}
    print(f"CPU: {out['cpu']} (native bf16: {'yes' if out['native_bf16'] else 'no'})")
    print(f"matmul rate here: fp32 {peak:.1f} GFLOP/s, bf16 {peak16:.1f} GFLOP/s; the MLP "
          f"costs {flops_per_cell} FLOP/cell; the network runs in {nn.precision} on "
          f"{nn.engine}{', inputs fused' if nn.fast else ''}")
    bf16_note = "" if out["native_bf16"] else " (emulated here)"
    for R in s.resolutions:
        c = cfg.copy()
        OmegaConf.update(c, "resolution", int(R))
        OmegaConf.update(c, "frames", int(s.warmup_frames + s.systems))
        sim = build_simulation(c, capture=frozenset({"p_prev", "phi", "u_star", "u_prev"}))
        for _ in range(s.warmup_frames):
            sim.advance_frame()
        sim.snapshot_live = True  # the network reads the grids, as in the loop
        systems = []
        for _ in range(s.systems):
            sim.advance_frame()
            systems.append(sim.last_system.detached())
        res = []
        for sys_ in systems:
            sys_.frame = 10 ** 6  # past the warm-up: the network answers
            ms_pcg, r = timed(lambda s_=sys_: pcg.solve(s_), int(cfg.peer_repeats))
            ms_nn, rn = timed(lambda s_=sys_: nn.solve(s_), int(cfg.peer_repeats))
            ms_two = ms_nn
            if nn.last_timing.get("fused"):  # the inputs built inside the forward kernel:
                nn.fused_forward = False     # the breakdown from the two kernels (same numbers)
                try:
                    ms_two, _ = timed(lambda s_=sys_: nn.solve(s_), int(cfg.peer_repeats))
                finally:
                    nn.fused_forward = True
            tim = dict(nn.last_timing)
            res.append({"cells": sys_.n, "pcg_ms": ms_pcg, "pcg_iters": r.iterations,
                        "nn_ms": ms_nn, "nn_two_kernels_ms": ms_two,
                        "nn_residual": rn.residual,
                        "features_ns_per_cell": tim["features_ms"] * 1e6 / sys_.n,
                        "forward_ns_per_cell": tim["forward_ms"] * 1e6 / sys_.n})
        e = {"grid": list(sim.grid.shape), "systems": res,
             "pcg_ms": median([x["pcg_ms"] for x in res]),
             "nn_ms": median([x["nn_ms"] for x in res]),
             "nn_two_kernels_ms": median([x["nn_two_kernels_ms"] for x in res]),
             "cells": int(median([x["cells"] for x in res])),
             "features_ns_per_cell": median([x["features_ns_per_cell"] for x in res]),
             "forward_ns_per_cell": median([x["forward_ns_per_cell"] for x in res])}
        e["speedup"] = e["pcg_ms"] / e["nn_ms"]
        rate = flops_per_cell / (e["forward_ns_per_cell"] * 1e-9) / 1e9
        e["forward_gflops"] = rate
        e["forward_fraction_of_peak"] = rate / peak
        e["forward_fraction_of_bf16_peak"] = rate / peak16
        # the ceiling: the layers alone at the measured matmul rate of the network's dtype,
        # nothing else (no inputs, no residual check)
        best = peak16 if nn.precision == "bf16" else peak
        e["ceiling_speedup"] = e["pcg_ms"] / (flops_per_cell * e["cells"] / (best * 1e9) * 1e3)
        out["resolutions"][str(R)] = e
        print(f"R={R:<4d} grid {e['grid']} FLUID cells {e['cells']:8d}: cold PCG {e['pcg_ms']:8.2f}"
              f" ms  NN {e['nn_ms']:8.2f} ms  -> {e['speedup']:.2f}x  |"
              + (f" inputs in the forward kernel (as two kernels {e['nn_two_kernels_ms']:.2f}"
                 " ms:" if nn.fused_forward else "")
              + f" features {e['features_ns_per_cell']:.1f} ns/cell, forward "
              f"{e['forward_ns_per_cell']:.1f} ns/cell = {rate:.0f} GFLOP/s = "
              f"{100 * e['forward_fraction_of_peak']:.1f}% of the fp32 rate, "
              f"{100 * e['forward_fraction_of_bf16_peak']:.1f}% of the bf16 rate{bf16_note}"
              + (")" if nn.fused_forward else "") + "; "
              f"at the full {nn.precision} rate the layers alone would be "
              f"{e['ceiling_speedup']:.2f}x cold PCG")
        if int(R) in SPEED_BOUNDS:
            out["targets"].append(target(f"nn_vs_cold_pcg_{R}", e["speedup"], ">=",
                                         SPEED_BOUNDS[int(R)]))
        sys.stdout.flush()
    for R in s.get("step_resolutions", []):
        out.setdefault("steps", {})[str(R)] = e = whole_step(cfg, ncfg, int(R))
        print(f"R={R:<4d} whole step, mean ms per frame (total time over the frames, each "
              f"frame's least of {e['rounds']} rounds): PCG {e['pcg_step_ms']:.1f} (solve "
              f"{e['pcg_solve_ms']:.1f}), NN {e['nn_step_ms']:.1f} (solve "
              f"{e['nn_solve_ms']:.1f}); each round's ratio "
              + ", ".join(f"{x:.3f}" for x in e["round_ratios"])
              + f"; ratio of the medians {e['ratio_of_medians']:.3f}")
        for label in ("pcg", "nn"):
            st = e[f"{label}_stage_ms"]
            print(f"         {label}: substeps per frame {e[f'{label}_substeps']}; mean ms: "
                  + "  ".join(f"{k} {v:.1f}" for k, v in sorted(st.items())))
        out["targets"].append(target(f"nn_step_over_pcg_step_R{R}", e["ratio"], "<=", 0.8))
    return out


def whole_step(cfg, ncfg, R):
    """The whole step with the config's PCG and with the network on the same scene and
    frames (after the network's PCG warm-up), the two runs' frames measured alternately
    (``interleaved_frame_logs``), ``nn_speed.step_rounds`` times from a fresh start (the
    same frames each round: the runs are deterministic). Each frame's time is its least
    over the rounds (a frame that one burst of this VM's noise slowed counts as fast as
    it can run), and the ratio is that of the two runs' totals over the frames: mean ms
    per frame. Before 2026-12-18 afternoon it was the ratio of one round's medians, which
    flattered the network (its frames of one substep fewer than PCG's make a cluster its
    median sits in: 0.68-0.78 where the totals gave 0.80-0.88) and jumped by 0.1 when
    one noisy frame moved the median between the clusters; the medians are still printed."""
    from neuroflip.bench.timing import interleaved_frame_logs

    warm = int(ncfg.get("warmup_frames", 8)) + 2
    frames = int(cfg.nn_speed.step_frames)
    rounds = max(1, int(cfg.nn_speed.get("step_rounds", 1)))
    cfgs = []
    for solver in (cfg.solver, ncfg):
        c = cfg.copy()
        OmegaConf.update(c, "solver", solver, merge=False)
        cfgs.append(c)
    step = {"pcg": [], "nn": []}  # [round][frame] ms
    stages = {"pcg": [], "nn": []}
    substeps = {}
    for _ in range(rounds):
        logs = interleaved_frame_logs(cfgs, R, max(cfg.thread_counts), warm, frames)
        for label, log in zip(("pcg", "nn"), logs):
            if log is None:  # a raw network that blows up (said above): measure nothing
                continue
            step[label].append([r["step_ms"] for r in log.rows])
            stages[label].append(log.per_frame)
            substeps[label] = [int(r["substeps"]) for r in log.rows]
    res = {"rounds": rounds}
    nan = float("nan")
    for label in ("pcg", "nn"):
        if not step[label]:
            res.update({f"{label}_step_ms": nan, f"{label}_solve_ms": nan,
                        f"{label}_step_ms_median": nan, f"{label}_stage_ms": {},
                        f"{label}_substeps": [], f"{label}_round_ms": []})
            continue
        t = np.array(step[label])  # (rounds, frames)
        best = t.argmin(axis=0)  # each frame's fastest round, whose stages are printed
        per_frame = [stages[label][r][f] for f, r in enumerate(best)]
        res[f"{label}_step_ms"] = float(t.min(axis=0).mean())
        res[f"{label}_round_ms"] = [float(x) for x in t.mean(axis=1)]
        res[f"{label}_step_ms_median"] = float(np.median(t.min(axis=0)))
        # where the rest goes: the network's flow takes its own substeps, and the volume
        # correction moves its particles by a second (loose) solve (sim.volume_mode=auto)
        res[f"{label}_stage_ms"] = {k: float(np.mean([p[k] for p in per_frame]))
                                    for k in sorted(per_frame[0])}
        res[f"{label}_solve_ms"] = res[f"{label}_stage_ms"].get("solve", nan)
        res[f"{label}_substeps"] = substeps[label]
        res[f"{label}_substeps_per_frame"] = float(np.mean(substeps[label]))
    res["ratio"] = res["nn_step_ms"] / res["pcg_step_ms"]
    res["ratio_of_medians"] = res["nn_step_ms_median"] / res["pcg_step_ms_median"]
    res["round_ratios"] = [a / b for a, b in zip(res["nn_round_ms"], res["pcg_round_ms"])]
    return res

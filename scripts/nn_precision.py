"""The network's fp32 and bf16 paths side by side (README, "bf16"): forward ns per FLUID
cell on identical dam_break systems at R = 48 and 80 (the fastest of 5 passes), the
pressure difference and residuals, then both in the loop on dam_obstacles (R = 48, 200
frames): the volume and mean |div| curves against each other.

    .venv/bin/python scripts/nn_precision.py
"""

import numpy as np

from neuroflip.bench.report import target
from neuroflip.learn.nn_solver import NNSolver
from neuroflip.pipeline.config import build_simulation, compose

PRECISIONS = ("fp32", "bf16")


def identical_systems(R):
    sim = build_simulation(compose("bench", [f"resolution={R}", "frames=20"]),
                           capture=frozenset({"p_prev", "phi", "u_star", "u_prev"}))
    for _ in range(13):
        sim.advance_frame()
    sim.snapshot_live = True  # the network reads the simulator's grids, as in the loop
    sim.advance_frame()
    s = sim.last_system.detached()
    s.frame = 10 ** 6  # past the warm-up
    out = {}
    for prec in PRECISIONS:
        nn = NNSolver(precision=prec)
        nn.predict(s)
        fw = []
        for _ in range(5):
            p = nn.predict(s)
            fw.append(nn.last_timing["forward_ms"])
        out[prec] = (min(fw) * 1e6 / s.n, p, nn.precision)
    (t32, p32, _), (t16, p16, used) = out["fp32"], out["bf16"]
    print(f"R={R} ({s.n} FLUID cells): forward fp32 {t32:.0f} ns/cell, {used} {t16:.0f} ns/cell "
          f"({t32 / t16:.2f}x); max|p_bf16 - p_fp32| / max|p| = "
          f"{np.abs(p16 - p32).max() / np.abs(p32).max():.2e}; residual "
          f"{s.relative_residual(p32):.3f} / {s.relative_residual(p16):.3f}")


def in_the_loop(frames=200):
    rows = {}
    for prec in PRECISIONS:
        sim = build_simulation(compose("simulate", ["scene=dam_obstacles", "resolution=48",
                                                    f"frames={frames}"]),
                               solver=NNSolver(precision=prec))
        rows[prec] = [sim.advance_frame() for _ in range(frames)]
        later = rows[prec][8:]
        print(f"{prec}: final volume ratio {rows[prec][-1]['volume_ratio']:.4f}, solve "
              f"{np.mean([r['solve_ms'] for r in later]):.2f} ms/frame")
    v = {p: np.array([r["volume_ratio"] for r in rs]) for p, rs in rows.items()}
    d = {p: np.array([r["div_mean_abs"] for r in rs[8:]]) for p, rs in rows.items()}
    target("bf16_volume_curve_vs_fp32", np.abs(v["bf16"] - v["fp32"]).max(), "<=", 0.01)
    target("bf16_mean_div_vs_fp32", abs(d["bf16"].mean() / d["fp32"].mean() - 1), "<=", 0.05)


if __name__ == "__main__":
    for R in (48, 80):
        identical_systems(R)
    in_the_loop()

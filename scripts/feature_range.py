"""Where a network's inputs leave its training range in the loop.

Runs SCENE at resolution R with the checkpoint's network (the correction off, seeding
jittered, as issue 13's raw scenes; no residual bound), prints each frame's relative
residual and volume, then, for the last frame's system, the ten features whose largest
|z| (distance from the training mean in training standard deviations) is largest, with
the 99th percentile of |z| beside it.

    .venv/bin/python scripts/feature_range.py CKPT ball_hits_surface 40 9
"""

from __future__ import annotations

import sys

import numpy as np
from hydra import compose, initialize_config_dir

from neuroflip.learn.features import feature_names
from neuroflip.learn.model import LOCAL_GEOMETRY, local_inputs
from neuroflip.learn.units import to_units, unit_scale
from neuroflip.pipeline.config import CONF_DIR, build_simulation, solver_conf, solver_from_config


def main(ckpt, scene, resolution, frames):
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        cfg = compose("simulate", overrides=[f"scene={scene}", f"resolution={resolution}",
                                             "sim.volume_correction=false", "sim.jitter=1.0"])
    solver = solver_from_config({**solver_conf("nn"), "checkpoint": ckpt, "max_residual": 1e9})
    sim = build_simulation(cfg, solver=solver)
    seen = {}

    def keep(system):  # the features of every step, as the network gets them
        x = solver.features(system).copy()
        s = unit_scale(solver.units, system.dt, system.dx, system.gravity, system.d_hat)
        seen["x"] = to_units(x, solver.variant, s)

    predict = solver.predict
    solver.predict = lambda system: (keep(system), predict(system))[1]
    for f in range(int(frames)):
        row = sim.advance_frame()
        print(f"frame {f}: relative residual {row['solver_residual']:.3g}, "
              f"volume {row['volume_ratio']:.4f}")
    if "x" not in seen:
        print("the network did not run (all frames within its PCG warm-up)")
        return
    net = solver.module.net
    x = seen["x"]
    names = feature_names(solver.variant)
    if getattr(net, "local", False):
        import torch

        x = local_inputs(torch.from_numpy(x))[0].numpy()
        names = [f"r_prev_{i}/rms" for i in range(7)] + [names[i] for i in LOCAL_GEOMETRY]
    z = np.abs((x - net.feat_mean.numpy()) / net.feat_std.numpy())
    for i in np.argsort(-z.max(0))[:10]:
        print(f"{names[i]:12s} max |z| {z[:, i].max():8.1f}   p99 |z| "
              f"{np.percentile(z[:, i], 99):6.1f}")


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(*sys.argv[1:])

"""Step-by-step log of one loop scene (issue 13's mass-fix investigation): per pressure
solve the frame, dt, the main region's summed d_hat (the net volume change the step asks
for), and for a network the relative residual before and after the mass fix, the largest
region's shift and that region's largest AIR coupling a_c (1/theta terms included).

    .venv/bin/python scripts/mass_fix_log.py ball_on pcg
    .venv/bin/python scripts/mass_fix_log.py ball_on CKPT shift      # the fix as built
    .venv/bin/python scripts/mass_fix_log.py ball_on CKPT false      # the network, no fix
(CKPT e.g. outputs/ablation/r0_p_hat/checkpoints/best-epoch008.ckpt; the shift times
max a_c bounds the fix's Courant change on that region's faces.)
"""

import sys

import numpy as np

from neuroflip.bench.loop import network_solver, run_scene
from neuroflip.pipeline.config import compose, solver_conf, solver_from_config
from neuroflip.sim.poisson import mass_fix_mode


def main(scene, net, fix="false"):
    cfg = compose("bench")
    entry = next(e for e in cfg.loop.scenes if e.name == scene)
    mode = mass_fix_mode(fix)

    def main_region(system):
        return system.label == np.argmax(system.counts)

    if net == "pcg":
        solver = solver_from_config(solver_conf("pcg"))
        base = type(solver).solve

        def solve(self, system, x0=None):
            print(f"frame {system.frame} dt {system.dt:.4f} "
                  f"d_sum {system.d_hat[main_region(system)].sum():+.2f}", flush=True)
            return base(self, system, x0)

        type(solver).solve = solve
    else:
        solver = network_solver(cfg, net, False)  # the fix applied here, to log it
        base = type(solver).predict

        def predict(self, system):
            p = base(self, system)
            r0 = system.relative_residual(p)
            m = main_region(system)
            line = f"frame {system.frame} dt {system.dt:.4f} d_sum {system.d_hat[m].sum():+.2f}"
            if mode:
                shift = system.conserve_volume(p, mode)
                q = int(np.argmax(np.abs(shift)))
                a = system.diag - (system.nbr >= 0).sum(axis=1)
                line += (f" res {r0:.3f}->{system.relative_residual(p):.3f} shift[{q}] "
                         f"{shift[q]:+.4f} max a_c {a[system.label == q].max():.1f}")
            else:
                line += f" res {r0:.3f}"
            print(line, flush=True)
            return p

        type(solver).predict = predict
    print(run_scene(cfg, entry, solver)["status"])


if __name__ == "__main__":
    main(*sys.argv[1:])

"""How much shorter the network's step could get by placing its serial pieces on the two
cores differently (issue 12; the R = 80 dam break, solver=nn, the bench's config). Each
variant is a second simulation run in one process beside the step as built, after the same
warm-up, their frames run alternately; it prints both ms a substep, their stage means,
and whether their particles end the same, bit for bit.

- ``without-sweep``: no inside sweep at all (the network's solver asks for the seeds
  alone, ``reads_phi = False``). That is what a network reading phi only beside the
  surface would save. The frames differ, since the shipped network then reads other
  inputs, so only the cost counts.
- ``worker-a``: the inside sweep beside the assembly, which gains little from a second
  thread. The sweep runs in a persistent Python thread, in a nogil build of
  ``levelset.sweep_serial``, while the main thread runs what follows the level set up to
  the assembled system on one numba thread. The position solve's factor and PCG pass
  then run alone.
- ``worker-b``: the position solve's factor, PCG pass and finish (``sim.overlap``'s first
  task, in a nogil build) in that thread, beside the network's forward on one numba
  thread. The sweep then runs alone.
- ``worker-ab``: both.

The worker variants begin after the network's PCG warm-up, so their frames should equal
the step as built, bit for bit: PCG's dot products sum in another order on one thread,
and the network's forward does not.

    .venv/bin/python scripts/issue12_overlap_bounds.py without-sweep|worker-a|worker-b|worker-ab
        [--warm 12] [--frames 16]
"""

from __future__ import annotations

import argparse
import hashlib
import threading
import time

import numba
from hydra import compose, initialize_config_dir
from numba import njit
from omegaconf import OmegaConf

from neuroflip.learn import nn_solver
from neuroflip.pipeline.config import CONF_DIR, build_simulation
from neuroflip.sim import levelset, overlap

_sweep = njit(nogil=True)(levelset.sweep_serial.py_func)
_task0 = njit(nogil=True)(overlap.position_task.py_func)  # (task 0, for a Python thread)


class Worker:
    """One persistent thread that runs a nogil kernel when handed one. ``submit`` waits
    until the thread has the call (handing it the GIL by sleeping), so that the main
    thread's next kernel, which holds the GIL, does not keep it waiting."""

    def __init__(self):
        self._go, self._done = threading.Event(), threading.Event()
        self._job, self._started = None, False
        threading.Thread(target=self._loop, daemon=True).start()

    def _loop(self):
        while True:
            self._go.wait()
            self._go.clear()
            fn, args = self._job
            self._started = True
            fn(*args)
            self._done.set()

    def submit(self, fn, args):
        self._done.clear()
        self._started = False
        self._job = (fn, args)
        self._go.set()
        while not self._started:
            time.sleep(0)

    def join(self):
        self._done.wait()


def rearranged(sim, worker, sweep_beside_assembly, solve_beside_forward):
    """``sim`` with its step's serial pieces on ``worker``'s thread as the flags say."""
    build_level_set, solve = sim._build_level_set, sim._solve
    state = {}
    threads = numba.get_num_threads()

    def networks_turn():
        return sim.frame >= sim.solver.warmup_frames

    def level_set():
        build_level_set()
        pending = sim._pending_sweep
        if pending is not None and sweep_beside_assembly and networks_turn():
            worker.submit(_sweep, pending.arrays)
            state["sweeping"] = True
            numba.set_num_threads(1)

    def beside(pending, q_sys, x0):
        if state.pop("sweeping", False):
            worker.join()
            numba.set_num_threads(threads)
        else:
            _sweep(*pending.arrays)
        pending.finish(swept=True)
        args, x, precon, it, done = sim._position_task_args(q_sys, x0)
        if solve_beside_forward and networks_turn():
            worker.submit(_task0, args)
            state["volume"] = (q_sys, x, precon, it, done)
            return None  # (set by the solve below, once the worker is done)
        _task0(*args)
        return q_sys, x, precon, int(it[0]), bool(done[0])

    def solve_stage(system, embedded=None):
        if "volume" not in state:
            return solve(system, embedded)
        numba.set_num_threads(1)
        try:
            result = solve(system, embedded)
        finally:
            numba.set_num_threads(threads)
        worker.join()
        q_sys, x, precon, it, done = state.pop("volume")
        sim._volume_started = (q_sys, x, precon, int(it[0]), bool(done[0]))
        return result

    sim._build_level_set = level_set
    sim._sweep_beside_volume_solve = beside
    sim._solve = solve_stage
    return sim


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant", choices=["without-sweep", "worker-a", "worker-b", "worker-ab"])
    ap.add_argument("--warm", type=int, default=12)
    ap.add_argument("--frames", type=int, default=16)
    args = ap.parse_args()
    numba.set_num_threads(2)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench", overrides=["solver=nn"])
    OmegaConf.update(cfg, "resolution", 80)
    OmegaConf.update(cfg, "frames", args.warm + args.frames)
    built = build_simulation(cfg)
    if args.variant == "without-sweep":
        nn_solver.NNSolver.reads_phi = False
        other = build_simulation(cfg)
        nn_solver.NNSolver.reads_phi = "inside"
    else:
        other = rearranged(build_simulation(cfg), Worker(), args.variant != "worker-b",
                           args.variant != "worker-a")
    runs = {"as built": built, args.variant: other}
    for _ in range(args.warm):
        for sim in runs.values():
            sim.advance_frame()
    total = {k: [0.0, 0, {}] for k in runs}
    for f in range(args.frames):
        for name in (list(runs) if f % 2 == 0 else list(runs)[::-1]):
            sim, acc = runs[name], total[name]
            s0, st0 = sim.steps, dict(sim.stage_ms)
            t0 = time.perf_counter()
            sim.advance_frame()
            acc[0] += time.perf_counter() - t0
            acc[1] += sim.steps - s0
            for k, v in sim.stage_ms.items():
                acc[2][k] = acc[2].get(k, 0.0) + v - st0.get(k, 0.0)
    for name, (t, n, stages) in total.items():
        print(f"{name:14s} {1e3 * t / n:7.3f} ms a substep ({n} substeps); stages: "
              + "  ".join(f"{k} {v / n:.2f}" for k, v in sorted(stages.items())))
    a, b = (1e3 * t / n for t, n, _ in total.values())
    digest = [hashlib.sha1(s.pos.tobytes()).hexdigest()[:16] for s in runs.values()]
    print(f"{args.variant} against as built: {b - a:+.3f} ms a substep ({b / a:.4f}x); "
          f"particles the same bit for bit: {digest[0] == digest[1]}")


if __name__ == "__main__":
    main()

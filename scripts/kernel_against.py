"""One kernel of the step timed on an older revision and on this tree, alternately, on the
same arguments: those of its last call in one frame of the R = 80 dam break (the bench's
state after 30 + 20 frames, made by this tree). Each round runs one process per tree
(REV from a temporary worktree, through PYTHONPATH, with this tree's .venv); each
process calls the kernel once to compile or load it, then ``--repeats`` times, and
prints the median ms. The first round is a warm-up (numba compiles REV's kernels) and is
not counted. Prints each round's ms and ratio (this tree / REV) and their medians, and
the largest difference of each array argument between the two trees' outputs after one
call. The kernel's signature must be the same in both trees.

    .venv/bin/python scripts/kernel_against.py REV particles g2p_advect [--threads 2]
        [--rounds 5] [--repeats 30] [--solver nn]

(from the repository root, after scripts/setup.sh)
"""

from __future__ import annotations

import argparse
import os
import pickle
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def capture(module, kernel, solver, path):
    """The kernel's last call in one frame after the bench's warm-up, pickled to path."""
    from hydra import compose, initialize_config_dir
    from kernel_calls import last_call

    from neuroflip.bench.timing import _warmed
    from neuroflip.pipeline.config import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench", overrides=[f"solver={solver}"])
    call = last_call(_warmed(cfg, 80, 30, 20), module, kernel)
    with open(path, "wb") as f:
        pickle.dump(call, f)


def time_kernel(module, kernel, path, repeats, out):
    """Median ms of ``repeats`` calls on the pickled arguments (each array reset before
    each call); the outputs of one call pickled to out."""
    import importlib

    from kernel_calls import restorer

    mod = importlib.import_module(f"neuroflip.sim.{module}")
    fn = getattr(mod, kernel)
    with open(path, "rb") as f:
        a, kw = pickle.load(f)
    reset = restorer(a)
    reset()
    fn(*a, **kw)
    with open(out, "wb") as f:
        pickle.dump([x.copy() for x in a if isinstance(x, np.ndarray)], f)
    ts = []
    for _ in range(repeats):
        reset()
        t0 = time.perf_counter()
        fn(*a, **kw)
        ts.append((time.perf_counter() - t0) * 1e3)
    print(statistics.median(ts))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the older revision (any git name)")
    ap.add_argument("module", help="a module of neuroflip.sim (particles, transfer, ...)")
    ap.add_argument("kernel", help="a numba kernel of that module, called by the step")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--solver", default="pcg", help="the bench's solver (pcg, nn)")
    ap.add_argument("--_capture", help=argparse.SUPPRESS)
    ap.add_argument("--_time", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._capture:
        return capture(args.module, args.kernel, args.solver, args._capture)
    if args._time:
        return time_kernel(args.module, args.kernel, args._time[0], args.repeats, args._time[1])

    tmp = Path(tempfile.mkdtemp())
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(tree),
                    args.rev], check=True)
    env = {**os.environ, "NUMBA_NUM_THREADS": str(args.threads)}
    try:
        def run(src, *extra):
            cmd = [sys.executable, __file__, args.rev, args.module, args.kernel,
                   "--repeats", str(args.repeats), "--solver", args.solver, *extra]
            r = subprocess.run(cmd, env={**env, "PYTHONPATH": str(src)}, capture_output=True,
                               text=True)
            if r.returncode:
                raise SystemExit(r.stderr[-3000:])
            return r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""

        state = tmp / "args.pkl"
        print(f"capturing {args.module}.{args.kernel}'s arguments (this tree, solver "
              f"{args.solver}, R = 80 after 30 + 20 frames) ...", flush=True)
        run(ROOT / "src", "--_capture", str(state))
        trees = (("this tree", ROOT / "src"), (args.rev, tree / "src"))
        outs = {name: tmp / f"out_{i}.pkl" for i, (name, _) in enumerate(trees)}
        print("warm-up round (numba compiles both trees' kernels) ...", flush=True)
        for name, src in trees:
            run(src, "--_time", str(state), str(outs[name]))
        new_ms, old_ms, ratios = [], [], []
        for r in range(args.rounds):
            ms = {name: float(run(src, "--_time", str(state), str(outs[name])))
                  for name, src in trees}
            new_ms.append(ms["this tree"])
            old_ms.append(ms[args.rev])
            ratios.append(ms["this tree"] / ms[args.rev])
            print(f"round {r + 1}: {args.rev} {ms[args.rev]:.3f} ms, this tree "
                  f"{ms['this tree']:.3f} ms, ratio {ratios[-1]:.3f}", flush=True)
        with open(outs["this tree"], "rb") as f:
            a = pickle.load(f)
        with open(outs[args.rev], "rb") as f:
            b = pickle.load(f)
        diffs = [float(np.abs(p.astype(float) - q.astype(float)).max()) if p.size else 0.0
                 for p, q in zip(a, b)]
        print(f"{args.module}.{args.kernel}, {args.threads} threads: {args.rev} "
              f"{statistics.median(old_ms):.3f} ms, this tree {statistics.median(new_ms):.3f} "
              f"ms (medians); this tree / {args.rev}: {statistics.median(ratios):.3f}; largest "
              "difference per array argument: " + " ".join(f"{d:.3g}" for d in diffs))
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)])
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()

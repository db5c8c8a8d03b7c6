"""A kernel of the simulation as built against the same source built with other fastmath
flags (default: none, IEEE products and sums rounded one by one), on the arguments of its
last call in one frame of the R = 80 dam break (the bench's state after 30 + 20 frames).
Alternating rounds, each the median of ``--repeats`` calls; prints the ratio per round
(other / as built) and their median, and the largest difference of each array argument
after one call (the kernels write their outputs into them).

    .venv/bin/python scripts/issue12_fastmath_ab.py particles g2p_advect [--threads 2]
        [--flags contract] [--rounds 15] [--repeats 10]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time

import numba
import numpy as np
from hydra import compose, initialize_config_dir

from neuroflip.bench.timing import _warmed
from neuroflip.pipeline.config import CONF_DIR


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", help="a module of neuroflip.sim (particles, transfer, ...)")
    ap.add_argument("kernel", help="a numba kernel of that module, called by the step")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--flags", default="", help="comma-separated fastmath flags of the other build")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    mod = importlib.import_module(f"neuroflip.sim.{args.module}")
    kernel = getattr(mod, args.kernel)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench")
    numba.set_num_threads(args.threads)
    sim = _warmed(cfg, 80, 30, 20)
    calls = []

    def spy(*a, **k):
        calls.append(([x.copy() if isinstance(x, np.ndarray) else x for x in a], dict(k)))
        return kernel(*a, **k)

    setattr(mod, args.kernel, spy)
    try:
        sim.advance_frame()
    finally:
        setattr(mod, args.kernel, kernel)
    if not calls:
        raise SystemExit(f"{args.kernel} was not called in a frame")
    a, kw = calls[-1]
    saved = [x.copy() if isinstance(x, np.ndarray) else None for x in a]

    def reset():
        for x, s in zip(a, saved):
            if s is not None:
                x[...] = s

    opts = {k: v for k, v in kernel.targetoptions.items() if k in ("parallel", "fastmath")}
    flags = {f for f in args.flags.split(",") if f}
    other = numba.njit(**{**opts, "fastmath": flags or False})(kernel.py_func)
    outs = []
    for fn in (kernel, other):
        reset()
        fn(*a, **kw)
        outs.append([x.copy() for x in a if isinstance(x, np.ndarray)])
    diffs = [float(np.abs(p.astype(float) - q.astype(float)).max()) if p.size else 0.0
             for p, q in zip(*outs)]
    print(f"{args.kernel}: as built fastmath={opts.get('fastmath', False)}, other "
          f"fastmath={flags or False}; largest difference per array argument: "
          + " ".join(f"{d:.3g}" for d in diffs))

    def median_ms(fn):
        ts = []
        for _ in range(args.repeats):
            reset()
            t0 = time.perf_counter()
            fn(*a, **kw)
            ts.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(ts)

    ratios, built = [], []
    for _ in range(args.rounds):
        b = median_ms(kernel)
        ratios.append(median_ms(other) / b)
        built.append(b)
    print(f"{args.threads} threads: as built {statistics.median(built):.3f} ms a call; "
          f"other / as built per round: " + " ".join(f"{r:.3f}" for r in ratios)
          + f"; median {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main()

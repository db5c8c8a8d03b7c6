"""A kernel of the simulation as built against another call of it, on the arguments of
its last call in one frame of the R = 80 dam break (the bench's state after 30 + 20
frames): the same source built with other fastmath flags (``--flags``; none given: IEEE
products and sums rounded one by one), or (``--same``) the kernel as built, called with
keywords set (``--set NAME=VALUE``), positional arguments None (``--none INDEX``) or
zero masks (``--zeros INDEX=REF``);
``--base NAME=VALUE`` sets a keyword of both calls (the captured call's may be another).
Alternating rounds, each the median of ``--repeats`` calls; prints the ratio per round
(other / as built) and their median, and the largest difference of each array argument
after one call (the kernels write their outputs into them).

    .venv/bin/python scripts/issue12_kernel_ab.py particles g2p_advect [--threads 2]
        [--flags contract] [--rounds 15] [--repeats 10]
    .venv/bin/python scripts/issue12_kernel_ab.py particles g2p_advect --same --base keys=True \
        --set keys=False
    .venv/bin/python scripts/issue12_kernel_ab.py transfer _reduce_interleaved --same --zeros 2=1
"""

from __future__ import annotations

import argparse
import ast
import importlib
import statistics
import time

import numba
import numpy as np
from hydra import compose, initialize_config_dir
from kernel_calls import last_call, restorer

from neuroflip.bench.timing import _warmed
from neuroflip.pipeline.config import CONF_DIR


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", help="a module of neuroflip.sim (particles, transfer, ...)")
    ap.add_argument("kernel", help="a numba kernel of that module, called by the step")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--flags", default="", help="comma-separated fastmath flags of the other build")
    ap.add_argument("--same", action="store_true", help="the other call runs the kernel as built")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a keyword of the other call (a Python literal)")
    ap.add_argument("--none", action="append", default=[], type=int, metavar="INDEX",
                    help="a positional argument the other call passes as None")
    ap.add_argument("--zeros", action="append", default=[], metavar="INDEX=REF",
                    help="a positional argument the other call passes as a uint8 zero array "
                         "shaped like argument REF (a mask where the captured call has None)")
    ap.add_argument("--base", action="append", default=[], metavar="NAME=VALUE",
                    help="a keyword of both calls (the captured call's may differ)")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    mod = importlib.import_module(f"neuroflip.sim.{args.module}")
    kernel = getattr(mod, args.kernel)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench")
    numba.set_num_threads(args.threads)
    a, kw = last_call(_warmed(cfg, 80, 30, 20), args.module, args.kernel)
    kw = {**kw, **{k: ast.literal_eval(v) for k, v in (e.split("=", 1) for e in args.base)}}
    reset = restorer(a)
    a2 = [None if i in args.none else x for i, x in enumerate(a)]
    for e in args.zeros:
        i, ref = (int(x) for x in e.split("="))
        a2[i] = np.zeros(a[ref].shape, np.uint8)
    kw2 = {**kw, **{k: ast.literal_eval(v) for k, v in (e.split("=", 1) for e in args.set)}}

    opts = {k: v for k, v in kernel.targetoptions.items() if k in ("parallel", "fastmath")}
    flags = {f for f in args.flags.split(",") if f}
    other = kernel if args.same else numba.njit(**{**opts, "fastmath": flags or False})(
        kernel.py_func)
    calls = ((kernel, a, kw), (other, a2, kw2))
    outs = []
    for fn, aa, kk in calls:
        reset()
        fn(*aa, **kk)
        outs.append([x.copy() for x in a if isinstance(x, np.ndarray)])
    diffs = [float(np.abs(p.astype(float) - q.astype(float)).max()) if p.size else 0.0
             for p, q in zip(*outs)]
    what = (f"as built (keywords {args.set}, None at {args.none}, zero masks at "
            f"{args.zeros})" if args.same else f"fastmath={flags or False}")
    print(f"{args.kernel}: as built fastmath={opts.get('fastmath', False)}, other {what}; "
          "largest difference per array argument: " + " ".join(f"{d:.3g}" for d in diffs))

    def median_ms(fn, aa, kk):
        ts = []
        for _ in range(args.repeats):
            reset()
            t0 = time.perf_counter()
            fn(*aa, **kk)
            ts.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(ts)

    ratios, built = [], []
    for _ in range(args.rounds):
        b = median_ms(*calls[0])
        ratios.append(median_ms(*calls[1]) / b)
        built.append(b)
    print(f"{args.threads} threads: as built {statistics.median(built):.3f} ms a call; "
          f"other / as built per round: " + " ".join(f"{r:.3f}" for r in ratios)
          + f"; median {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main()

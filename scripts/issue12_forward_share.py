"""What the network's forward blocks cost inside the step's region, by how numba builds
the function that runs them (issue 12; the R = 80 dam break, solver=nn, the bench's
config, 2026-12-24 12:26 session).

The region (``learn/step_region.py``) runs the forward pass's blocks in a plain njit
function called from its tasks, since a parallel loop there would start a nested team.
Built as numba builds a plain function, that loop counted references at every call that
``cpu_mlp.local_block``'s input and layer helpers make with array arguments (atomic adds)
and checked each division's divisor (the python error model). A parallel loop's body is
built without either. This script captures one step's region arguments after a warm-up,
then times on one thread, on fresh copies:

- ``plain``: the blocks in a plain njit function (the region's build before
  ``step_region._take_blocks``);
- ``take_blocks``: ``step_region._take_blocks`` (no reference counting, numpy's error
  model), as the region runs it;
- ``prange``: the same loop as the body of a one-iteration parallel loop;

and checks that all three give the region's pressure bit for bit. Then the whole region
on two threads (median of the calls).

    .venv/bin/python scripts/issue12_forward_share.py [--warm 12] [--calls 40]
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
from hydra import compose, initialize_config_dir
from numba import njit, prange
from omegaconf import OmegaConf

from neuroflip.learn import nn_solver, step_region
from neuroflip.learn.cpu_mlp import BLOCK, local_block, local_block_buffers
from neuroflip.pipeline.config import CONF_DIR, build_simulation


@njit
def _plain(sync, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor, W0, b0,
           Wh, bh, Wo, bo, scale, out, ni, nh):
    A, H1, H2, h, ls, p0 = local_block_buffers(ni, nh)
    for blk in range((cells.shape[0] + BLOCK - 1) // BLOCK):
        local_block(blk, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor,
                    W0, b0, Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni, nh)


@njit
def _take(sync, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor, W0, b0,
          Wh, bh, Wo, bo, scale, out, ni, nh):
    A, H1, H2, h, ls, p0 = local_block_buffers(ni, nh)
    step_region._take_blocks(sync, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp,
                             inv_scale, floor, W0, b0, Wh, bh, Wo, bo, scale, out, A, H1,
                             H2, h, ls, p0, ni, nh)


@njit(parallel=True)
def _prange(sync, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor, W0, b0,
            Wh, bh, Wo, bo, scale, out, ni, nh):
    for _ in prange(1):
        A, H1, H2, h, ls, p0 = local_block_buffers(ni, nh)
        for blk in range((cells.shape[0] + BLOCK - 1) // BLOCK):
            local_block(blk, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale,
                        floor, W0, b0, Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni,
                        nh)


def captured_region(warm):
    """One R = 80 step's region arguments (copies, taken before it ran) and its plan."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("bench", overrides=["solver=nn"])
    OmegaConf.update(cfg, "resolution", 80)
    OmegaConf.update(cfg, "frames", warm + 2)
    sim = build_simulation(cfg)
    for _ in range(warm):
        sim.advance_frame()
    got = {}
    run = nn_solver.RegionForward.run

    def capture(plan, args):
        got.setdefault("args", [a.copy() if isinstance(a, np.ndarray) else a for a in args])
        got.setdefault("plan", plan)
        run(plan, args)

    nn_solver.RegionForward.run = capture
    try:
        sim.advance_frame()
    finally:
        nn_solver.RegionForward.run = run
    if "args" not in got:
        raise SystemExit("no step ran the region: is the network past its warm-up, "
                         "on the numba engine, with sim.overlap on?")
    return got["plan"], got["args"]


def median_ms(fn, calls, setup=None):
    """fn's median time in ms over ``calls`` calls, each after ``setup()`` (untimed),
    whose result fn takes where given."""
    ts = []
    for _ in range(calls):
        x = setup() if setup is not None else None
        t = time.perf_counter()
        fn() if setup is None else fn(x)
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm", type=int, default=12)
    ap.add_argument("--calls", type=int, default=40)
    a = ap.parse_args()
    numba.set_num_threads(2)
    plan, args = captured_region(a.warm)
    code = step_region.assemble_sweep_forward.py_func.__code__
    names = code.co_varnames[:code.co_argcount]

    def fresh():
        return [x.copy() if isinstance(x, np.ndarray) else x for x in args]

    ran = fresh()
    plan.run(ran)  # (compiles or loads the region; its outputs are the reference)
    g = dict(zip(names, ran))  # (the region's arguments by name, as it left them)
    n = g["cells"].shape[0]
    print(f"R = 80, {n} FLUID cells, {(n + BLOCK - 1) // BLOCK} forward blocks of {BLOCK}")
    scale = float(g["scale_out"][0])
    inv_scale = np.float32(1.0 / scale)
    r = g["r"]  # (the residuals the region's pass wrote, which its blocks read)
    flags, phi = g["flags"], g["phi"]
    floor, W0, b0, Wh, bh, Wo, bo = plan.forward_args()
    ni, nh = plan.cpu.ni, plan.cpu.nh
    numba.set_num_threads(1)
    for name, fn in (("plain", _plain), ("take_blocks", _take), ("prange", _prange)):
        out = np.empty(n)

        def call(fn=fn, out=out):
            fn(np.zeros(step_region.SYNC_SLOTS, np.int64), g["cells"], g["nbr"], g["lo"],
               g["hi"], flags.reshape(-1), phi.reshape(-1), flags.shape[1], flags.shape[2],
               r, g["diag"], g["pp"], inv_scale, floor, W0, b0, Wh, bh, Wo, bo, scale, out,
               ni, nh)

        call()
        same = np.array_equal(out, g["out"])
        print(f"  the forward's blocks, {name:11s} one thread: {median_ms(call, a.calls):.3f} ms"
              f" (the region's pressure bit for bit: {same})")
    numba.set_num_threads(2)
    ms = median_ms(plan.run, a.calls, setup=fresh)
    print(f"  the whole region, two threads: {ms:.3f} ms (median of {a.calls} calls, each on"
          f" fresh copies of its arguments)")


if __name__ == "__main__":
    main()

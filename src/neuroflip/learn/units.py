"""The network's units: what its pressure-like inputs and its output are divided by.

p_hat = p dt^2 / (rho dx^2) removes dt, dx and rho from the equation, not from the
distribution: hydrostatic pressure at depth h is rho g h, so p_hat = g_hat * (h / dx)
with g_hat = g dt^2 / dx, and a frame's p_hat grows with dt^2. A frame of the violent
part of a simulation (small dt) then weighs 16-256x less in an MSE than a calm one,
and a tank at rest (dt = the frame time) lies far outside what falling liquid shows.

``units: gravity`` divides every input that scales like p_hat (p_prev and d_hat at
the cell and its neighbours; beta2*'s |u*|^2 - |u|^2, which changes by the forces'
g_hat per step) and the target by g_hat: the network then predicts pressure as a
depth in cells, the same number at any dt. ``units: p_hat`` is the paper's choice
(nothing divided).

``units: frame`` divides the same inputs and the target by the frame's own rms of
d_hat over its FLUID cells. The system L p = d is linear, so p(lambda d, lambda p_prev)
= lambda p(d, p_prev): with this scale the network is exactly equivariant to the
system's magnitude, whatever sets it (gravity, an impact, the volume correction's
source, which does not scale with dt^2). Gravity units are not: where velocities grow,
dt shrinks, g_hat with it, and the inputs in gravity units grow as 1/dt -- a network
that errs feeds its own error (measured: the gravity-units network of the ablation
blew up in every free_fall scene with the volume correction on).

Training and the loop call the same ``to_units`` on the same float32 features, so the
loop sees training's inputs bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

UNITS = ("p_hat", "gravity", "frame")
DEFAULT_GRAVITY = 9.81  # every dataset before frames carried their own ``gravity``


def pressure_columns(variant) -> np.ndarray:
    """Feature columns that scale like p_hat (see learn/features.py for the order)."""
    cols = [0] + [1 + 3 * d for d in range(6)] + [2 + 3 * d for d in range(6)]
    if variant in ("beta1", "beta2", "beta2r"):
        cols.append(19)  # div_0
    if variant in ("beta2", "beta2r"):
        cols.append(27)  # d_speed2
    if variant == "beta2r":
        cols += list(range(28, 35))  # the residual of p_prev at the cell and its neighbours
    return np.array(sorted(cols), np.int64)


FRAME_FLOOR = 1e-12  # a frame with d_hat ~ 0 everywhere keeps p_hat units (p ~ 0 anyway)


def unit_scale(units, dt, dx, gravity=DEFAULT_GRAVITY, d_hat=None) -> float:
    """p_hat per network unit: 1 for ``p_hat``, g dt^2 / dx for ``gravity``, the rms of
    the FLUID cells' d_hat for ``frame``."""
    if units == "p_hat":
        return 1.0
    if units == "frame":
        if d_hat is None:
            raise ValueError("units=frame needs the frame's d_hat")
        d = np.asarray(d_hat, dtype=np.float64)
        rms = float(np.sqrt(np.mean(d * d))) if d.size else 0.0
        return rms if rms > FRAME_FLOOR else 1.0
    if units != "gravity":
        raise ValueError(f"units={units!r}: one of {list(UNITS)}")
    s = float(gravity) * float(dt) ** 2 / float(dx)
    if not s > 0:
        raise ValueError(f"units=gravity needs gravity > 0 and dt > 0 (gravity={gravity}, "
                         f"dt={dt}): use a network trained with units=p_hat")
    return s


@njit(inline="always", cache=True)
def _pairwise_leaf(a, lo, n):
    """numpy's pairwise sum of a block of n <= 128: eight accumulators (n >= 8), then the
    rest in order."""
    if n < 8:
        s = 0.0
        for i in range(lo, lo + n):
            s += a[i]
        return s
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += a[lo + i]
        i += 1
    return s


@njit(cache=True)
def _pairwise_sum(a, lo, n):
    """numpy's sum of a[lo:lo + n] (float64, contiguous), in its order: its pairwise
    summation (blocks of up to 128 in eight accumulators, larger ranges halved at a
    multiple of eight and the halves' sums added), so the same bits as ``np.sum``. Its
    recursion walked with a stack of its own (numba links no recursive function into a
    cached caller)."""
    if n <= 128:
        return _pairwise_leaf(a, lo, n)
    at = np.empty(64, np.int64)  # (depth <= log2(n / 128) + 1)
    size = np.empty(64, np.int64)
    stage = np.empty(64, np.int64)
    vals = np.empty(64, np.float64)
    sp, vp = 1, 0
    at[0], size[0], stage[0] = lo, n, 0
    while sp > 0:
        t = sp - 1
        m = size[t]
        if m <= 128:
            vals[vp] = _pairwise_leaf(a, at[t], m)
            vp += 1
            sp -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[t] == 0:  # the left half first
            stage[t] = 1
            at[sp], size[sp], stage[sp] = at[t], half, 0
            sp += 1
        elif stage[t] == 1:  # then the right
            stage[t] = 2
            at[sp], size[sp], stage[sp] = at[t] + half, m - half, 0
            sp += 1
        else:  # left + right
            vals[vp - 2] = vals[vp - 2] + vals[vp - 1]
            vp -= 1
            sp -= 1
    return vals[0]


@njit(cache=True)
def frame_scale(d_hat, work):
    """``unit_scale("frame", ...)`` of d_hat in compiled code (a task of a parallel region
    that assembles the system itself): the same bits where numpy sums as
    ``_pairwise_sum`` does (``tests``: against ``unit_scale``). ``work``: n float64 of
    room for d * d."""
    n = d_hat.shape[0]
    if n == 0:
        return 1.0
    for c in range(n):
        work[c] = d_hat[c] * d_hat[c]
    rms = np.sqrt(_pairwise_sum(work, 0, n) / n)
    return rms if rms > FRAME_FLOOR else 1.0


def to_units(x, variant, scale):
    """Divide the pressure-like columns of the float32 features ``x`` by ``scale`` in
    place; returns x."""
    if scale != 1.0:
        cols = pressure_columns(variant)
        x[:, cols] *= np.float32(1.0 / scale)
    return x

"""The liquid level set, rebuilt from the particles every step, in a narrow band.

The particles' cell-centred volume fraction f (from the P2G splat; 1 in a full cell) is
the trilinear hat integrated against the liquid: for a flat surface at signed distance d
(cells, |d| <= 1) above a cell centre, f = 1 - (1 - d)^2 / 2 for d >= 0 and (1 + d)^2 / 2
for d <= 0. The level set inverts that profile (``fit="splat"``): phi = -d, exact to the
sub-cell position for a flat surface, which the ghost-fluid condition needs (it places
p = 0 where phi crosses zero). ``fit="linear"`` is the secant (1/2 - f) / (3/4) through
f = 7/8 and 1/8, which is exact only when the surface lies on a face or a cell centre:
it flattens sub-cell displacements (slope 0.73 at a face), which made a half-cell
standing wave 6% slow with the ghost-fluid condition.

Cells next to the crossing keep this value; every other cell of the active box gets its
distance by fast sweeping (Zhao 2005) out to ``band`` cells, beyond which |phi| is
clamped. volume_fraction(phi) summed over a column gives the column's liquid height for
a flat surface, so the volume from this level set is the particles' own volume.

phi_hat is in cells (phi / dx), negative inside the liquid.
"""

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _solve_eikonal(a, b, c):
    # sort a <= b <= c
    if a > b:
        a, b = b, a
    if b > c:
        b, c = c, b
    if a > b:
        a, b = b, a
    u = a + 1.0
    if u > b:
        s = 2.0 - (a - b) ** 2
        u = 0.5 * (a + b + np.sqrt(max(s, 0.0)))
        if u > c:
            t = a + b + c
            q = t * t - 3.0 * (a * a + b * b + c * c - 1.0)
            u = (t + np.sqrt(max(q, 0.0))) / 3.0
    return u


@njit(cache=True)
def fast_sweep(dist, frozen, lo, hi, band):
    """Fast sweeping of |phi| (cells) over the box; frozen cells are the boundary data."""
    big = band
    for si in (1, -1):
        for sj in (1, -1):
            for sk in (1, -1):
                i0, i1 = (lo[0], hi[0]) if si > 0 else (hi[0] - 1, lo[0] - 1)
                j0, j1 = (lo[1], hi[1]) if sj > 0 else (hi[1] - 1, lo[1] - 1)
                k0, k1 = (lo[2], hi[2]) if sk > 0 else (hi[2] - 1, lo[2] - 1)
                for i in range(i0, i1, si):
                    for j in range(j0, j1, sj):
                        for k in range(k0, k1, sk):
                            if frozen[i, j, k]:
                                continue
                            a = big
                            if i > lo[0]:
                                a = min(a, dist[i - 1, j, k])
                            if i < hi[0] - 1:
                                a = min(a, dist[i + 1, j, k])
                            b = big
                            if j > lo[1]:
                                b = min(b, dist[i, j - 1, k])
                            if j < hi[1] - 1:
                                b = min(b, dist[i, j + 1, k])
                            c = big
                            if k > lo[2]:
                                c = min(c, dist[i, j, k - 1])
                            if k < hi[2] - 1:
                                c = min(c, dist[i, j, k + 1])
                            if a >= big and b >= big and c >= big:
                                continue
                            d = _solve_eikonal(a, b, c)
                            if d < dist[i, j, k]:
                                dist[i, j, k] = min(d, big)


@njit(parallel=True, cache=True)
def _seed_from_indicator(ind, lo, hi, band, dist, frozen, sign, keep_outside):
    """Cells beside a sign change of ``ind`` (positive outside, in cells) keep it as
    their distance; with ``keep_outside``, so do outside cells closer than one cell to the
    surface by their own value (a sheet too thin to put any cell inside); others start
    at ``band``."""
    nx, ny, nz = ind.shape
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                s = ind[i, j, k]
                sign[i, j, k] = 1 if s > 0.0 else -1
                near = False
                for d in range(6):
                    a, b, c = i, j, k
                    if d == 0:
                        a -= 1
                    elif d == 1:
                        a += 1
                    elif d == 2:
                        b -= 1
                    elif d == 3:
                        b += 1
                    elif d == 4:
                        c -= 1
                    else:
                        c += 1
                    if not (lo[0] <= a < hi[0] and lo[1] <= b < hi[1] and lo[2] <= c < hi[2]):
                        continue
                    if (ind[a, b, c] > 0.0) != (s > 0.0):
                        near = True
                        break
                if near or (keep_outside and 0.0 < s < 1.0):
                    dist[i, j, k] = min(abs(s), 1.0)
                    frozen[i, j, k] = 1
                else:
                    dist[i, j, k] = band
                    frozen[i, j, k] = 0


def signed_distance(indicator, lo, hi, band, keep_outside=False):
    """Signed distance (cells) over the box [lo, hi) from an indicator that is positive
    outside and about the distance in cells near its zero crossing; band elsewhere."""
    phi = np.full(indicator.shape, float(band))
    if np.any(hi <= lo):
        return phi
    dist = np.empty(indicator.shape)
    frozen = np.zeros(indicator.shape, np.uint8)
    sign = np.ones(indicator.shape, np.int8)
    _seed_from_indicator(indicator, lo, hi, float(band), dist, frozen, sign, keep_outside)
    fast_sweep(dist, frozen, lo, hi, float(band))
    sl = tuple(slice(a, b) for a, b in zip(lo, hi))
    phi[sl] = sign[sl] * dist[sl]
    return phi


SURFACE_FITS = ("splat", "linear")


def surface_indicator(density, fit="splat"):
    """phi_hat near the surface (cells, positive outside) from the volume fraction f."""
    if fit == "linear":
        return (0.5 - density) / 0.75
    f = np.clip(density, 0.0, 1.0)
    return np.where(f >= 0.5, np.sqrt(2.0 * (1.0 - f)) - 1.0, 1.0 - np.sqrt(2.0 * f))


def liquid_level_set(density, lo, hi, band, fit="splat", thin=False):
    """phi_hat (cells, negative inside) from the particles' volume fraction. ``thin``:
    cells with 0 < f < 1/2 keep their own distance even where no cell beside them is
    inside (a sheet or layer thinner than half a cell), so their volume counts."""
    return signed_distance(surface_indicator(density, fit), lo, hi, band, thin)


def solid_distance(solid, band):
    """Signed distance (cells, negative inside) to the voxelised obstacles, whole grid."""
    ind = np.where(solid != 0, -0.5, 0.5)
    n = np.array(solid.shape)
    return signed_distance(ind, np.zeros(3, np.int64), n, band)


def volume_fraction(phi_hat):
    """Liquid fraction of each cell from phi_hat: exact for an axis-aligned surface."""
    return np.clip(0.5 - phi_hat, 0.0, 1.0)

"""Trilinear sampling on the MAC grid: one helper for every staggered field.

A field sampled at world point x uses grid coordinate x/dx - offset, where the
offset is (0, .5, .5) for u, (.5, 0, .5) for v, (.5, .5, 0) for w and
(.5, .5, .5) for cell-centred fields. Coordinates are clamped to the sample
range, so weights always sum to one (mass is never lost at the walls).
"""

import numpy as np
from numba import njit

# Sample offsets per staggered component (u, v, w) and for cell centres.
OFFSETS = np.array([[0.0, 0.5, 0.5], [0.5, 0.0, 0.5], [0.5, 0.5, 0.0], [0.5, 0.5, 0.5]])


@njit(inline="always", cache=True)
def base_frac(g, n):
    """Lower sample index and fraction for grid coordinate g on an axis of n >= 2 samples."""
    if g < 0.0:
        g = 0.0
    top = n - 1.0
    if g > top:
        g = top
    b = int(g)
    if b > n - 2:
        b = n - 2
    return b, g - b


@njit(inline="always", cache=True)
def sample(field, x, y, z, inv_dx, ox, oy, oz):
    """Trilinear value of a grid field at world point (x, y, z)."""
    nx, ny, nz = field.shape
    i, fx = base_frac(x * inv_dx - ox, nx)
    j, fy = base_frac(y * inv_dx - oy, ny)
    k, fz = base_frac(z * inv_dx - oz, nz)
    c00 = field[i, j, k] * (1.0 - fx) + field[i + 1, j, k] * fx
    c10 = field[i, j + 1, k] * (1.0 - fx) + field[i + 1, j + 1, k] * fx
    c01 = field[i, j, k + 1] * (1.0 - fx) + field[i + 1, j, k + 1] * fx
    c11 = field[i, j + 1, k + 1] * (1.0 - fx) + field[i + 1, j + 1, k + 1] * fx
    c0 = c00 * (1.0 - fy) + c10 * fy
    c1 = c01 * (1.0 - fy) + c11 * fy
    return c0 * (1.0 - fz) + c1 * fz


@njit(inline="always", cache=True)
def sample_velocity(u, v, w, x, y, z, inv_dx):
    """Velocity (m/s) at a world point from the three face grids."""
    return (
        sample(u, x, y, z, inv_dx, 0.0, 0.5, 0.5),
        sample(v, x, y, z, inv_dx, 0.5, 0.0, 0.5),
        sample(w, x, y, z, inv_dx, 0.5, 0.5, 0.0),
    )


@njit(inline="always", cache=True)
def gradient(field, x, y, z, inv_dx, h):
    """Central-difference gradient (unnormalised, times 2h) of a cell-centred field."""
    return (sample(field, x + h, y, z, inv_dx, 0.5, 0.5, 0.5)
            - sample(field, x - h, y, z, inv_dx, 0.5, 0.5, 0.5),
            sample(field, x, y + h, z, inv_dx, 0.5, 0.5, 0.5)
            - sample(field, x, y - h, z, inv_dx, 0.5, 0.5, 0.5),
            sample(field, x, y, z + h, inv_dx, 0.5, 0.5, 0.5)
            - sample(field, x, y, z - h, inv_dx, 0.5, 0.5, 0.5))


@njit(inline="always", cache=True)
def sample_pair(f, g, x, y, z, inv_dx, ox, oy, oz):
    """Trilinear values of two fields of one shape at one point, with shared weights."""
    nx, ny, nz = f.shape
    i, fx = base_frac(x * inv_dx - ox, nx)
    j, fy = base_frac(y * inv_dx - oy, ny)
    k, fz = base_frac(z * inv_dx - oz, nz)
    gx = 1.0 - fx
    gy = 1.0 - fy
    gz = 1.0 - fz
    w000 = gx * gy * gz
    w100 = fx * gy * gz
    w010 = gx * fy * gz
    w110 = fx * fy * gz
    w001 = gx * gy * fz
    w101 = fx * gy * fz
    w011 = gx * fy * fz
    w111 = fx * fy * fz
    a = (f[i, j, k] * w000 + f[i + 1, j, k] * w100 + f[i, j + 1, k] * w010
         + f[i + 1, j + 1, k] * w110 + f[i, j, k + 1] * w001 + f[i + 1, j, k + 1] * w101
         + f[i, j + 1, k + 1] * w011 + f[i + 1, j + 1, k + 1] * w111)
    b = (g[i, j, k] * w000 + g[i + 1, j, k] * w100 + g[i, j + 1, k] * w010
         + g[i + 1, j + 1, k] * w110 + g[i, j, k + 1] * w001 + g[i + 1, j, k + 1] * w101
         + g[i, j + 1, k + 1] * w011 + g[i + 1, j + 1, k + 1] * w111)
    return a, b


KEY_BITS = 21  # cell_key packs i, j, k in 21 bits each (grids up to 2 097 152 cells a side)


@njit(inline="always", cache=True)
def cell_key(x, y, z, inv_dx, nx, ny, nz):
    """The grid cell of a point (the cell ``count`` gives it), packed as
    (i << 42) | (j << 21) | k in an int64."""
    i = min(max(int(x * inv_dx), 0), nx - 1)
    j = min(max(int(y * inv_dx), 0), ny - 1)
    k = min(max(int(z * inv_dx), 0), nz - 1)
    return (np.int64(i) << (2 * KEY_BITS)) | (np.int64(j) << KEY_BITS) | np.int64(k)


@njit(inline="always", cache=True)
def box_cell(key, lo, by, bz):
    """The box-local cell index (i-major, box of by x bz rows at ``lo``) of a ``cell_key``."""
    mask = (np.int64(1) << KEY_BITS) - 1
    return ((((key >> (2 * KEY_BITS)) - lo[0]) * by + (((key >> KEY_BITS) & mask) - lo[1])) * bz
            + ((key & mask) - lo[2]))

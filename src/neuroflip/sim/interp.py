"""Trilinear sampling on the MAC grid: one helper for every staggered field.

A field sampled at world point x uses grid coordinate x/dx - offset, where the
offset is (0, .5, .5) for u, (.5, 0, .5) for v, (.5, .5, 0) for w and
(.5, .5, .5) for cell-centred fields. Coordinates are clamped to the sample
range, so weights always sum to one (mass is never lost at the walls).
"""

import numpy as np
from numba import njit

from neuroflip.sim.simd import sample_pairs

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


# ------------------------------------------------------------------ flat, unsigned indexing
# The particle kernels' samples and splats read and write a C-ordered grid through its
# flat view at an unsigned offset: numba checks every signed index for a negative value
# (wraparound), three times a corner with 3-d indices, which cost the hot loops 20-40% of
# their time. Same corners, same weights, same order of operations: the same numbers.
@njit(inline="always", cache=True)
def base_frac_u(g, n):
    """``base_frac`` with the index as uint64."""
    b, f = base_frac(g, n)
    return np.uint64(b), f


@njit(inline="always", cache=True)
def strides_u(nx, ny, nz):
    """The (x, y) strides, in elements, of a C-ordered (nx, ny, nz) grid, as uint64."""
    return np.uint64(ny * nz), np.uint64(nz)


@njit(inline="always", cache=True)
def sample_flat(f, b, s0, s1, fx, fy, fz):
    """``sample`` at flat offset b (corner (i, j, k)) of the flat grid f of strides
    (s0, s1, 1): the same nested lerps."""
    one = np.uint64(1)
    c00 = f[b] * (1.0 - fx) + f[b + s0] * fx
    c10 = f[b + s1] * (1.0 - fx) + f[b + s0 + s1] * fx
    c01 = f[b + one] * (1.0 - fx) + f[b + s0 + one] * fx
    c11 = f[b + s1 + one] * (1.0 - fx) + f[b + s0 + s1 + one] * fx
    c0 = c00 * (1.0 - fy) + c10 * fy
    c1 = c01 * (1.0 - fy) + c11 * fy
    return c0 * (1.0 - fz) + c1 * fz


@njit(inline="always", cache=True)
def mac_bases(x, y, z, inv_dx, nx, ny, nz):
    """A world point's lower indices and fractions on the MAC grid of nx x ny x nz cells:
    (i, fx) on the faces (offset 0) and (ci, cfx) at the centres (offset 1/2) of each
    axis, indices as uint64, in the order (i, j, k, ci, cj, ck) then the fractions."""
    gx = x * inv_dx
    gy = y * inv_dx
    gz = z * inv_dx
    i, fx = base_frac_u(gx - 0.0, nx + 1)
    j, fy = base_frac_u(gy - 0.0, ny + 1)
    k, fz = base_frac_u(gz - 0.0, nz + 1)
    ci, cfx = base_frac_u(gx - 0.5, nx)
    cj, cfy = base_frac_u(gy - 0.5, ny)
    ck, cfz = base_frac_u(gz - 0.5, nz)
    return i, j, k, ci, cj, ck, fx, fy, fz, cfx, cfy, cfz


@njit(inline="always", cache=True)
def sample_velocity_flat(uf, vf, wf, x, y, z, inv_dx, nx, ny, nz, pairs=False):
    """``sample_velocity`` through the grids' flat views (uf, vf, wf of an nx x ny x nz
    MAC grid). ``pairs`` (a constant at the call: the inlined branch folds away): each
    sample reads its corners' k-pairs as vectors (``simd.sample_pairs``), the same numbers
    in a kernel compiled with fastmath={"contract"} (g2p_advect) and only there."""
    i, j, k, ci, cj, ck, fx, fy, fz, cfx, cfy, cfz = mac_bases(x, y, z, inv_dx, nx, ny, nz)
    s0, s1 = strides_u(nx + 1, ny, nz)
    q = i * s0 + cj * s1 + ck
    if pairs:
        a = sample_pairs(uf, q, s0, s1, fx, cfy, cfz)
    else:
        a = sample_flat(uf, q, s0, s1, fx, cfy, cfz)
    s0, s1 = strides_u(nx, ny + 1, nz)
    q = ci * s0 + j * s1 + ck
    if pairs:
        b = sample_pairs(vf, q, s0, s1, cfx, fy, cfz)
    else:
        b = sample_flat(vf, q, s0, s1, cfx, fy, cfz)
    s0, s1 = strides_u(nx, ny, nz + 1)
    q = ci * s0 + cj * s1 + k
    if pairs:
        c = sample_pairs(wf, q, s0, s1, cfx, cfy, fz)
    else:
        c = sample_flat(wf, q, s0, s1, cfx, cfy, fz)
    return a, b, c

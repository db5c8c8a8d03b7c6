"""Cell marking, body forces, solid face velocities and velocity extrapolation."""

import numpy as np
from numba import njit, prange

from neuroflip.sim.grid import AIR, FLUID, SOLID


@njit(parallel=True, cache=True)
def mark_fluid(flags, count, lo, hi):
    """Cells of the box that hold a particle and are not solid become FLUID."""
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                if count[i, j, k] > 0 and flags[i, j, k] != SOLID:
                    flags[i, j, k] = FLUID


@njit(parallel=True, cache=True)
def unmark_outside(flags, phi, lo, hi):
    """FLUID cells of the box that the level set puts outside the liquid (phi >= 0) become
    AIR: the ghost-fluid condition needs every FLUID cell inside its own surface (a cell
    holding a few particles beside a surface that passes below its centre)."""
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                if flags[i, j, k] == FLUID and phi[i, j, k] >= 0.0:
                    flags[i, j, k] = AIR


@njit(inline="always", cache=True)
def _face_is_solid(flags, axis, i, j, k, open_mask, n):
    """True if the face (axis, i, j, k) touches a wall or a SOLID cell."""
    idx = i if axis == 0 else (j if axis == 1 else k)
    if idx == 0:
        return open_mask[2 * axis] == 0
    if idx == n:
        return open_mask[2 * axis + 1] == 0
    if axis == 0:
        return flags[i - 1, j, k] == SOLID or flags[i, j, k] == SOLID
    if axis == 1:
        return flags[i, j - 1, k] == SOLID or flags[i, j, k] == SOLID
    return flags[i, j, k - 1] == SOLID or flags[i, j, k] == SOLID


@njit(parallel=True, cache=True)
def enforce_solid_faces(vel, axis, flags, lo, hi, open_mask, has_obstacles, solid_velocity):
    """Faces on walls, and (if the scene has obstacles) faces of SOLID cells, take the
    solid's normal velocity. Without obstacles only the two wall planes are visited."""
    n = flags.shape[axis]
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    if has_obstacles:
        for i in prange(lo[0], i1):
            for j in range(lo[1], j1):
                for k in range(lo[2], k1):
                    if _face_is_solid(flags, axis, i, j, k, open_mask, n):
                        vel[i, j, k] = solid_velocity
        return
    # walls only: the first and last face planes along this axis, if inside the box
    for side in range(2):
        idx = 0 if side == 0 else n
        if open_mask[2 * axis + side] != 0:
            continue
        if axis == 0 and lo[0] <= idx < i1:
            vel[idx, lo[1]:j1, lo[2]:k1] = solid_velocity
        elif axis == 1 and lo[1] <= idx < j1:
            vel[lo[0]:i1, idx, lo[2]:k1] = solid_velocity
        elif axis == 2 and lo[2] <= idx < k1:
            vel[lo[0]:i1, lo[1]:j1, idx] = solid_velocity


@njit(parallel=True, cache=True)
def fluid_face_mask(valid, axis, flags, lo, hi):
    """Faces with a FLUID cell on either side (the faces projection made divergence-free)."""
    n = flags.shape[axis]
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    for i in prange(lo[0], i1):
        for j in range(lo[1], j1):
            for k in range(lo[2], k1):
                idx = i if axis == 0 else (j if axis == 1 else k)
                f = False
                if idx > 0:
                    if axis == 0:
                        f = flags[i - 1, j, k] == FLUID
                    elif axis == 1:
                        f = flags[i, j - 1, k] == FLUID
                    else:
                        f = flags[i, j, k - 1] == FLUID
                if idx < n and not f:
                    f = flags[i, j, k] == FLUID
                valid[i, j, k] = 1 if f else 0


@njit(parallel=True, cache=True)
def _extrapolate_layer(vel, valid, i0, i1, j0, j1, k0, k1):
    nx, ny, nz = vel.shape
    for i in prange(i0, i1):
        for j in range(j0, j1):
            for k in range(k0, k1):
                if valid[i, j, k] != 0:
                    continue
                s = 0.0
                c = 0
                if i > 0 and valid[i - 1, j, k] == 1:
                    s += vel[i - 1, j, k]
                    c += 1
                if i < nx - 1 and valid[i + 1, j, k] == 1:
                    s += vel[i + 1, j, k]
                    c += 1
                if j > 0 and valid[i, j - 1, k] == 1:
                    s += vel[i, j - 1, k]
                    c += 1
                if j < ny - 1 and valid[i, j + 1, k] == 1:
                    s += vel[i, j + 1, k]
                    c += 1
                if k > 0 and valid[i, j, k - 1] == 1:
                    s += vel[i, j, k - 1]
                    c += 1
                if k < nz - 1 and valid[i, j, k + 1] == 1:
                    s += vel[i, j, k + 1]
                    c += 1
                if c > 0:
                    vel[i, j, k] = s / c
                    valid[i, j, k] = 2


@njit(parallel=True, cache=True)
def _promote(valid, i0, i1, j0, j1, k0, k1):
    for i in prange(i0, i1):
        for j in range(j0, j1):
            for k in range(k0, k1):
                if valid[i, j, k] == 2:
                    valid[i, j, k] = 1


def extrapolate(vel, valid, axis, lo, hi, layers):
    """Fill faces not marked valid, layer by layer, with the mean of valid neighbours.

    ``valid`` (uint8, 1 = known) is updated in place; faces never reached keep 0.
    """
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    for _ in range(layers):
        _extrapolate_layer(vel, valid, lo[0], i1, lo[1], j1, lo[2], k1)
        _promote(valid, lo[0], i1, lo[1], j1, lo[2], k1)
    sl = (slice(lo[0], i1), slice(lo[1], j1), slice(lo[2], k1))
    box = vel[sl]
    box[valid[sl] == 0] = 0.0


@njit(parallel=True, cache=True)
def _candidate_rows(valid, i0, i1, j0, j1, k0, k1, layers, clo, chi):
    """Per (i, j) row of the box, the k-range [clo, chi) that extrapolation can reach:
    a face filled in layer L <= layers has a known face within city-block distance L,
    so within [kmin - layers, kmax + layers] of the known faces of the rows within
    |di| + |dj| <= layers. Rows far from every known face get an empty range."""
    ni, nj = i1 - i0, j1 - j0
    kmin = np.empty((ni, nj), np.int64)
    kmax = np.empty((ni, nj), np.int64)
    for a in prange(ni):
        for b in range(nj):
            lo_ = k1
            hi_ = k0 - 1
            for k in range(k0, k1):
                if valid[i0 + a, j0 + b, k] != 0:
                    if k < lo_:
                        lo_ = k
                    hi_ = k
            kmin[a, b] = lo_
            kmax[a, b] = hi_
    for a in prange(ni):
        for b in range(nj):
            lo_ = k1
            hi_ = k0 - 1
            for da in range(-layers, layers + 1):
                aa = a + da
                if aa < 0 or aa >= ni:
                    continue
                r = layers - abs(da)
                for db in range(-r, r + 1):
                    bb = b + db
                    if bb < 0 or bb >= nj or kmax[aa, bb] < kmin[aa, bb]:
                        continue
                    lo_ = min(lo_, kmin[aa, bb])
                    hi_ = max(hi_, kmax[aa, bb])
            clo[a, b] = max(k0, lo_ - layers)
            chi[a, b] = min(k1, hi_ + layers + 1) if hi_ >= lo_ else clo[a, b]


@njit(inline="always", cache=True)
def _known(valid, vel, vel2, i, j, k, layer, s, s2, c):
    """Face (i, j, k)'s share of a layer's mean: added where it was known before the
    layer (marked 1..layer), in both fields (``vel2`` None: one field)."""
    q = valid[i, j, k]
    if q != 0 and q <= layer:
        s += vel[i, j, k]
        if vel2 is not None:
            s2 += vel2[i, j, k]
        c += 1
    return s, s2, c


@njit(parallel=True, cache=True)
def _extrapolate_layers(vel, valid, i0, i1, j0, j1, k0, k1, layers, vel2):
    """All layers of ``extrapolate`` in one call: a face filled in layer L is marked L + 1
    and read from layer L + 1 on, so no pass is needed to promote the marks (the same
    values as layer-by-layer: within a layer, only faces known before it are read).
    Each row is visited only over the k-range extrapolation can reach (_candidate_rows).
    ``vel2`` (None or a second field of vel's shape known on the same faces) is filled
    from the same neighbours in the same pass: what a second call would give it."""
    nx, ny, nz = vel.shape
    clo = np.empty((i1 - i0, j1 - j0), np.int64)
    chi = np.empty((i1 - i0, j1 - j0), np.int64)
    _candidate_rows(valid, i0, i1, j0, j1, k0, k1, layers, clo, chi)
    for layer in range(1, layers + 1):
        for i in prange(i0, i1):
            for j in range(j0, j1):
                for k in range(clo[i - i0, j - j0], chi[i - i0, j - j0]):
                    if valid[i, j, k] != 0:
                        continue
                    s, s2, c = 0.0, 0.0, 0
                    if i > 0:
                        s, s2, c = _known(valid, vel, vel2, i - 1, j, k, layer, s, s2, c)
                    if i < nx - 1:
                        s, s2, c = _known(valid, vel, vel2, i + 1, j, k, layer, s, s2, c)
                    if j > 0:
                        s, s2, c = _known(valid, vel, vel2, i, j - 1, k, layer, s, s2, c)
                    if j < ny - 1:
                        s, s2, c = _known(valid, vel, vel2, i, j + 1, k, layer, s, s2, c)
                    if k > 0:
                        s, s2, c = _known(valid, vel, vel2, i, j, k - 1, layer, s, s2, c)
                    if k < nz - 1:
                        s, s2, c = _known(valid, vel, vel2, i, j, k + 1, layer, s, s2, c)
                    if c > 0:
                        vel[i, j, k] = s / c
                        if vel2 is not None:
                            vel2[i, j, k] = s2 / c
                        valid[i, j, k] = layer + 1
    for i in prange(i0, i1):
        for j in range(j0, j1):
            for k in range(k0, k1):
                if valid[i, j, k] == 0:
                    vel[i, j, k] = 0.0
                    if vel2 is not None:
                        vel2[i, j, k] = 0.0
                else:
                    valid[i, j, k] = 1


def extrapolate_fast(vel, valid, axis, lo, hi, layers, vel2=None):
    """``extrapolate`` in one kernel call (the same values). ``vel2``: a second field
    known on the same faces (the position correction's displacement after the
    projection), filled in the same pass as a second call would fill it."""
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    _extrapolate_layers(vel, valid, lo[0], i1, lo[1], j1, lo[2], k1, int(layers), vel2)


@njit(parallel=True, cache=True)
def mark_box(flags, base_flags, count, lo, hi):
    """Every cell of the box: FLUID where it holds a particle and is not solid, else its
    base flag (SOLID or AIR); the box needs no reset beforehand."""
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                b = base_flags[i, j, k]
                flags[i, j, k] = FLUID if (count[i, j, k] > 0 and b != SOLID) else b


def box_difference(alo, ahi, blo, bhi):
    """The box [alo, ahi) minus the box [blo, bhi), as at most six disjoint boxes."""
    lo = [int(x) for x in alo]
    hi = [int(x) for x in ahi]
    out = []
    if any(h <= l for l, h in zip(lo, hi)):
        return out
    if any(int(h) <= int(l) for l, h in zip(blo, bhi)):  # nothing to take away
        return [(lo, hi)]
    for a in range(3):
        below = (lo[a], min(hi[a], int(blo[a])))
        above = (max(lo[a], int(bhi[a])), hi[a])
        for l, h in (below, above):
            if h > l:
                plo, phi = list(lo), list(hi)
                plo[a], phi[a] = l, h
                out.append((plo, phi))
        lo[a], hi[a] = max(lo[a], int(blo[a])), min(hi[a], int(bhi[a]))
        if hi[a] <= lo[a]:
            break
    return out


def box_slices(lo, hi, axis=None):
    """numpy slices of the box, of its cells (axis None) or of one face grid."""
    ext = [0, 0, 0]
    if axis is not None:
        ext[axis] = 1
    return tuple(slice(int(a), int(b) + e) for a, b, e in zip(lo, hi, ext))


def add_body_force(vel, axis, lo, hi, dv):
    """Add dv (m/s) to every face of one component inside the box."""
    if dv != 0.0:
        vel[box_slices(lo, hi, axis)] += dv


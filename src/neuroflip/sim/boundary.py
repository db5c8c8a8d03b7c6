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
    holding a few particles beside a surface that passes below its centre). Through the
    grids' flat views at unsigned offsets (no wraparound checks: the rows vectorise)."""
    ny, nz = flags.shape[1], flags.shape[2]
    ff, pf = flags.reshape(-1), phi.reshape(-1)
    k0, k1 = np.uint64(lo[2]), np.uint64(hi[2])
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            row = np.uint64((i * ny + j) * nz)
            for k in range(k0, k1):
                if ff[row + k] == FLUID and pf[row + k] >= 0.0:
                    ff[row + k] = AIR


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


@njit(inline="always", cache=True)
def _wall_planes(vel, axis, lo, hi, open_mask, value):
    """The first and last face planes of one axis (closed sides only), where they lie
    inside the box, take ``value``: the walls without obstacles (a few thousand faces, in
    serial loops)."""
    n = vel.shape[axis] - 1
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    for side in range(2):
        idx = 0 if side == 0 else n
        if open_mask[2 * axis + side] != 0:
            continue
        if axis == 0 and lo[0] <= idx < i1:
            for j in range(lo[1], j1):
                for k in range(lo[2], k1):
                    vel[idx, j, k] = value
        elif axis == 1 and lo[1] <= idx < j1:
            for i in range(lo[0], i1):
                for k in range(lo[2], k1):
                    vel[i, idx, k] = value
        elif axis == 2 and lo[2] <= idx < k1:
            for i in range(lo[0], i1):
                for j in range(lo[1], j1):
                    vel[i, j, idx] = value


@njit(parallel=True, cache=True)
def enforce_solid_faces(vel, axis, flags, lo, hi, open_mask, has_obstacles, solid_velocity):
    """Faces on walls, and (if the scene has obstacles) faces of SOLID cells, take the
    solid's normal velocity. Without obstacles only the two wall planes are visited."""
    if not has_obstacles:
        _wall_planes(vel, axis, lo, hi, open_mask, solid_velocity)
        return
    n = flags.shape[axis]
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    for i in prange(lo[0], i1):
        for j in range(lo[1], j1):
            for k in range(lo[2], k1):
                if _face_is_solid(flags, axis, i, j, k, open_mask, n):
                    vel[i, j, k] = solid_velocity


@njit(inline="always", cache=True)
def _either_fluid(vf, ff, vrow, row, ka, kb, below, lower, upper):
    """vf[vrow + k] = whether the cell below face k (row + k - below, where ``lower``) or
    above it (row + k, where ``upper``) is FLUID, for k in [ka, kb): one loop a case, its
    entries stored without a branch (a vector loop; a branch a face was not one)."""
    fl = np.uint8(FLUID)
    if lower and upper:
        for k in range(ka, kb):
            vf[vrow + k] = (ff[row + k - below] == fl) | (ff[row + k] == fl)
    elif lower:
        for k in range(ka, kb):
            vf[vrow + k] = ff[row + k - below] == fl
    elif upper:
        for k in range(ka, kb):
            vf[vrow + k] = ff[row + k] == fl
    else:
        for k in range(ka, kb):
            vf[vrow + k] = 0


@njit(parallel=True, cache=True)
def fluid_face_mask(valid, axis, flags, lo, hi):
    """Faces with a FLUID cell on either side (the faces projection made divergence-free).
    The grids are read through their flat views at unsigned offsets (no wraparound
    checks); each row's faces in one branch-free loop (``_either_fluid``; a call at R = 80
    takes 0.009-0.015 ms against 0.021-0.031 with a branch a face, this AVX2 EPYC,
    2026-12-24: the same masks), the faces on the grid's ends along k (one cell beside
    them) on their own."""
    ny, nz = flags.shape[1], flags.shape[2]
    n = flags.shape[axis]
    vy, vz = valid.shape[1], valid.shape[2]
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    ff, vf = flags.reshape(-1), valid.reshape(-1)
    below = np.uint64(ny * nz if axis == 0 else (nz if axis == 1 else 1))
    for i in prange(lo[0], i1):
        for j in range(lo[1], j1):
            row = np.uint64((i * ny + j) * nz)  # (the cell above the face, where idx < n)
            vrow = np.uint64((i * vy + j) * vz)
            ka, kb = np.uint64(lo[2]), np.uint64(k1)
            if axis == 2:  # (idx = k: faces 0 and n have one cell beside them)
                if ka == 0 and kb > 0:
                    _either_fluid(vf, ff, vrow, row, ka, ka + 1, below, False, n > 0)
                    ka += np.uint64(1)
                if kb == n + 1 and kb > ka:
                    _either_fluid(vf, ff, vrow, row, kb - 1, kb, below, True, False)
                    kb -= np.uint64(1)
                _either_fluid(vf, ff, vrow, row, ka, kb, below, True, True)
            else:
                idx = i if axis == 0 else j
                _either_fluid(vf, ff, vrow, row, ka, kb, below, idx > 0, idx < n)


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
def _known_rows(valid, i0, i1, j0, j1, k0, k1, flo, fhi):
    """Per (i, j) row of the box and the rows one beyond it (flo[1 + i - i0, 1 + j - j0]),
    the first and last k of its known faces within one face of the box along k (flo >
    fhi: none, also for rows beyond the grid): a known face beyond the box fills the
    face beside it inside the box, as in ``extrapolate``."""
    nx, ny, nz = valid.shape
    ka, kb = max(k0 - 1, 0), min(k1 + 1, nz)
    for a in prange(i1 - i0 + 2):
        for b in range(j1 - j0 + 2):
            i, j = i0 + a - 1, j0 + b - 1
            lo_, hi_ = kb, ka - 1
            if 0 <= i < nx and 0 <= j < ny:
                for k in range(ka, kb):
                    if valid[i, j, k] != 0:
                        lo_ = k
                        break
                for k in range(kb - 1, lo_ - 1, -1):
                    if valid[i, j, k] != 0:
                        hi_ = k
                        break
            flo[a, b], fhi[a, b] = lo_, hi_


@njit(inline="always", cache=True)
def _layer_range(flo, fhi, a, b, k0, k1):
    """The k-range [lo, hi) of box row (a, b) that a layer can fill, given each row's
    range [flo, fhi] (indexed with ``_known_rows``' one-row border) of the faces the last
    layer marked (for the first layer, the known ones): a face filled in this layer has
    such a face beside it, along k in its own row or at its own k in one of the four
    rows beside it."""
    a += 1
    b += 1
    lo_, hi_ = k1, k0 - 1
    if flo[a, b] <= fhi[a, b]:
        lo_, hi_ = flo[a, b] - 1, fhi[a, b] + 1
    if flo[a - 1, b] <= fhi[a - 1, b]:
        lo_, hi_ = min(lo_, flo[a - 1, b]), max(hi_, fhi[a - 1, b])
    if flo[a + 1, b] <= fhi[a + 1, b]:
        lo_, hi_ = min(lo_, flo[a + 1, b]), max(hi_, fhi[a + 1, b])
    if flo[a, b - 1] <= fhi[a, b - 1]:
        lo_, hi_ = min(lo_, flo[a, b - 1]), max(hi_, fhi[a, b - 1])
    if flo[a, b + 1] <= fhi[a, b + 1]:
        lo_, hi_ = min(lo_, flo[a, b + 1]), max(hi_, fhi[a, b + 1])
    if hi_ < lo_:
        return k0, k0  # (nothing marked in this row or the four beside it)
    return max(k0, lo_), min(k1, hi_ + 1)


@njit(inline="always", cache=True)
def _known(vf, wf, v2f, two, q, layer, s, s2, c):
    """The face at flat offset q's share of a layer's mean: added where it was known
    before the layer (marked 1..layer), in both fields (``two``; else wf alone); vf, wf,
    v2f: the flat marks and fields."""
    m = vf[q]
    if m != 0 and m <= layer:
        s += wf[q]
        if two:
            s2 += v2f[q]
        c += 1
    return s, s2, c


@njit(parallel=True, cache=True)
def _extrapolate_layers(vel, valid, i0, i1, j0, j1, k0, k1, layers, vel2, finish=True,
                        plus_dt=0.0):
    """All layers of ``extrapolate`` in one call: a face filled in layer L is marked L + 1
    and read from layer L + 1 on, so no pass is needed to promote the marks (the same
    values as layer-by-layer: within a layer, only faces known before it are read).
    A face still empty after layer L - 1 has no neighbour marked below L (it would have
    been filled), so layer L can fill only the faces beside those layer L - 1 marked:
    each row is visited over the k-range next to the last layer's marks in it and the
    four rows beside it (``_layer_range``), the deeper layers over thin strips only.
    ``vel2`` (None or a second field of vel's shape known on the same faces) is filled
    from the same neighbours in the same pass: what a second call would give it.
    ``finish`` False skips the last pass, which zeroes the faces no layer reached and
    turns the marks back into 1: for a caller whose unreached faces are zero already and
    who rewrites ``valid`` before reading it again. ``plus_dt`` > 0 (with vel2 and
    finish): that pass leaves vel + vel2 / plus_dt in vel2 (``velocity_plus_displacement``
    in the same pass: the same numbers)."""
    nx, ny, nz = vel.shape
    ni, nj = i1 - i0, j1 - j0
    # each row's range of the last layer's marks, and of this layer's (one-row border:
    # faces beyond the box are never filled, so the border rows stay empty after layer 1)
    flo = np.empty((ni + 2, nj + 2), np.int64)
    fhi = np.empty((ni + 2, nj + 2), np.int64)
    nlo = np.full((ni + 2, nj + 2), k1, np.int64)
    nhi = np.full((ni + 2, nj + 2), k0 - 1, np.int64)
    _known_rows(valid, i0, i1, j0, j1, k0, k1, flo, fhi)
    # the grids through their flat views at unsigned offsets (numba checks every signed
    # index for wraparound: 10-15% of this kernel's time, the same values)
    vf, wf = valid.reshape(-1), vel.reshape(-1)
    if vel2 is None:  # (numba prunes the branch the argument's type rules out)
        two, v2f = False, wf
    else:
        two, v2f = True, vel2.reshape(-1)
    s0, s1, one = np.uint64(ny * nz), np.uint64(nz), np.uint64(1)
    for layer in range(1, layers + 1):
        for i in prange(i0, i1):
            for j in range(j0, j1):
                a0, a1 = _layer_range(flo, fhi, i - i0, j - j0, k0, k1)
                mlo, mhi = k1, k0 - 1
                row = np.uint64((i * ny + j) * nz)
                for k in range(a0, a1):
                    q = row + np.uint64(k)
                    if vf[q] != 0:
                        continue
                    s, s2, c = 0.0, 0.0, 0
                    if i > 0:
                        s, s2, c = _known(vf, wf, v2f, two, q - s0, layer, s, s2, c)
                    if i < nx - 1:
                        s, s2, c = _known(vf, wf, v2f, two, q + s0, layer, s, s2, c)
                    if j > 0:
                        s, s2, c = _known(vf, wf, v2f, two, q - s1, layer, s, s2, c)
                    if j < ny - 1:
                        s, s2, c = _known(vf, wf, v2f, two, q + s1, layer, s, s2, c)
                    if k > 0:
                        s, s2, c = _known(vf, wf, v2f, two, q - one, layer, s, s2, c)
                    if k < nz - 1:
                        s, s2, c = _known(vf, wf, v2f, two, q + one, layer, s, s2, c)
                    if c > 0:
                        wf[q] = s / c
                        if two:
                            v2f[q] = s2 / c
                        vf[q] = layer + 1
                        mlo = min(mlo, k)
                        mhi = k
                nlo[1 + i - i0, 1 + j - j0], nhi[1 + i - i0, 1 + j - j0] = mlo, mhi
        flo, nlo = nlo, flo
        fhi, nhi = nhi, fhi
        if layer == 1:  # (the border rows' known faces counted in layer 1 only)
            nlo[:] = k1
            nhi[:] = k0 - 1
    if not finish:
        return
    plus = two and plus_dt > 0.0
    for i in prange(i0, i1):
        for j in range(j0, j1):
            row = np.uint64((i * ny + j) * nz)
            for k in range(k0, k1):
                q = row + np.uint64(k)
                if vf[q] == 0:
                    wf[q] = 0.0
                    if two:
                        v2f[q] = 0.0  # (plus: 0 + 0 / plus_dt)
                else:
                    vf[q] = 1
                    if plus:
                        v2f[q] = wf[q] + v2f[q] / plus_dt


def extrapolate_fast(vel, valid, axis, lo, hi, layers, vel2=None, finish=True, plus_dt=None):
    """``extrapolate`` in one kernel call (the same values). ``vel2``: a second field
    known on the same faces (the position correction's displacement after the
    projection), filled in the same pass as a second call would fill it. ``finish``
    False: leave the unreached faces as they are (the caller knows them to be zero) and
    the marks in ``valid`` as layer numbers (the caller rewrites it before it is read).
    ``plus_dt`` (with vel2 and finish): vel2 comes out as vel + vel2 / plus_dt over the
    box, as ``velocity_plus_displacement`` would make it after this call."""
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    if plus_dt is not None and not (plus_dt > 0 and vel2 is not None and finish):
        raise ValueError("plus_dt needs vel2, finish and a dt > 0")
    _extrapolate_layers(vel, valid, lo[0], i1, lo[1], j1, lo[2], k1, int(layers), vel2,
                        bool(finish), 0.0 if plus_dt is None else float(plus_dt))


@njit(parallel=True, cache=True)
def mark_box(flags, base_flags, count, lo, hi):
    """Every cell of the box: FLUID where it holds a particle and is not solid, else its
    base flag (SOLID or AIR); the box needs no reset beforehand. Through the grids' flat
    views at unsigned offsets (no wraparound checks: the rows vectorise, 7x faster)."""
    ny, nz = flags.shape[1], flags.shape[2]
    ff, bf, cf = flags.reshape(-1), base_flags.reshape(-1), count.reshape(-1)
    k0, k1 = np.uint64(lo[2]), np.uint64(hi[2])
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            row = np.uint64((i * ny + j) * nz)
            for k in range(k0, k1):
                b = bf[row + k]
                ff[row + k] = FLUID if (cf[row + k] > 0 and b != SOLID) else b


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


@njit(parallel=True, cache=True)
def velocity_plus_displacement(d, u, dt, axis, lo, hi):
    """d = u + d / dt over one component's faces of the box [lo, hi) (the faces one past
    hi along ``axis`` included), in place: the velocity that moves a particle by u dt and
    the displacement d (sim.volume_path=mid)."""
    e0, e1, e2 = int(axis == 0), int(axis == 1), int(axis == 2)
    for i in prange(lo[0], hi[0] + e0):
        for j in range(lo[1], hi[1] + e1):
            for k in range(lo[2], hi[2] + e2):
                d[i, j, k] = u[i, j, k] + d[i, j, k] / dt


@njit(parallel=True, cache=True)
def _add_to_box(vel, axis, lo, hi, dv):
    """vel += dv over one component's faces of the box (the faces one past hi along
    ``axis`` included), through the flat view: the box's rows in parallel."""
    ny, nz = vel.shape[1], vel.shape[2]
    e0, e1, e2 = int(axis == 0), int(axis == 1), int(axis == 2)
    vf = vel.reshape(-1)
    k0, k1 = np.uint64(lo[2]), np.uint64(hi[2] + e2)
    for i in prange(lo[0], hi[0] + e0):
        for j in range(lo[1], hi[1] + e1):
            row = np.uint64((i * ny + j) * nz)
            for k in range(k0, k1):
                vf[row + k] += dv


@njit(parallel=True, cache=True)
def copy_box_faces(u, v, w, uo, vo, wo, lo, hi):
    """(uo, vo, wo)[box faces] = (u, v, w)[box faces] (each grid's faces one past hi along
    its axis included): the three copies in one launch, the box's rows in parallel through
    flat views (numpy's slice copies ran on one thread)."""
    ni = hi[0] - lo[0] + 1
    for t in prange(3 * ni):
        a, i = t // ni, lo[0] + t % ni
        src = u if a == 0 else (v if a == 1 else w)
        dst = uo if a == 0 else (vo if a == 1 else wo)
        if i >= hi[0] + (1 if a == 0 else 0):
            continue
        ny, nz = src.shape[1], src.shape[2]
        sf, df = src.reshape(-1), dst.reshape(-1)
        k0, k1 = np.uint64(lo[2]), np.uint64(hi[2] + (1 if a == 2 else 0))
        for j in range(lo[1], hi[1] + (1 if a == 1 else 0)):
            row = np.uint64((i * ny + j) * nz)
            for k in range(k0, k1):
                df[row + k] = sf[row + k]


@njit(cache=True)
def enforce_walls(u, v, w, lo, hi, open_mask, solid_velocity):
    """``enforce_solid_faces`` without obstacles on the three face grids in one call (one
    compiled loop, no parallel launch: the three calls cost ~30 us each)."""
    _wall_planes(u, 0, lo, hi, open_mask, solid_velocity)
    _wall_planes(v, 1, lo, hi, open_mask, solid_velocity)
    _wall_planes(w, 2, lo, hi, open_mask, solid_velocity)


def add_body_force(vel, axis, lo, hi, dv):
    """Add dv (m/s) to every face of one component inside the box."""
    if dv != 0.0:
        _add_to_box(vel, int(axis), np.asarray(lo, np.int64), np.asarray(hi, np.int64),
                    float(dv))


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

import numba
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
        u = _two_sided(a, b)
        if u > c:
            u = _three_sided(a, b, c)
    return u


@njit(inline="always", cache=True)
def _two_sided(s0, s1):
    """The eikonal update's two-neighbour root for sorted s0 <= s1."""
    return 0.5 * (s0 + s1 + np.sqrt(max(2.0 - (s0 - s1) ** 2, 0.0)))


@njit(inline="always", cache=True)
def _three_sided(s0, s1, s2):
    """The eikonal update's three-neighbour root for sorted s0 <= s1 <= s2."""
    t = s0 + s1 + s2
    q = t * t - 3.0 * (s0 * s0 + s1 * s1 + s2 * s2 - 1.0)
    return (t + np.sqrt(max(q, 0.0))) / 3.0


@njit(inline="always", cache=True)
def _solve_eikonal_after(lo, hi, u_lohi, c):
    """``_solve_eikonal(a, b, c)``, bit for bit, given lo = min(a, b), hi = max(a, b)
    and u_lohi = ``_two_sided(lo, hi)``: the neighbours across i and j, which a sweep
    knows before c, its neighbour along k (the cell it has just updated). Where c is the
    largest, the two-sided case is then a comparison with c, and less of each update
    waits on the one before it: the inside sweep at R = 80 takes 0.84x as long."""
    if c >= hi:  # (lo, hi, c)
        u = lo + 1.0
        if u > hi:
            u = u_lohi
            if u > c:
                u = _three_sided(lo, hi, c)
    elif c >= lo:  # (lo, c, hi)
        u = lo + 1.0
        if u > c:
            u = _two_sided(lo, c)
            if u > hi:
                u = _three_sided(lo, c, hi)
    else:  # (c, lo, hi)
        u = c + 1.0
        if u > lo:
            u = _two_sided(c, lo)
            if u > hi:
                u = _three_sided(c, lo, hi)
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


# ------------------------------------------------------------------ the fast path
# The same distances as ``signed_distance`` (the reference above: same updates, same order
# of dependencies, so the same numbers), computed on box-local buffers and only where
# they can change anything:
# - the box's distance buffer is padded by one cell of ``band`` on every side, so the
#   update reads its six neighbours without bounds tests (the reference treats a
#   neighbour outside the box as ``band``: the same value);
# - cells that no sweep can bring below ``band`` are skipped: an eikonal update is at
#   least min(neighbours) + 1/sqrt(3), and a seed is >= 0, so a cell whose city-block
#   distance m to the nearest seed has m / sqrt(3) >= band keeps ``band``. Each (i, j)
#   row is swept only over its k-range of cells that can change, and a cell is updated
#   only when a neighbour has changed since its last update (its update is a function
#   of its neighbours, so it could not change either; Bak, McLaughlin & Renzi 2010's
#   "locking" sweeps);
# - each of the eight sweeps runs in parallel without changing its result: a sweep's
#   update at (i, j, k) reads the new values of the three neighbours before it (in the
#   sweep's order) and the old values of the three after it, in any order of the loop
#   that respects this. The k-range is split into T chunks (of about equal work) and the
#   i-range into blocks; chunk t works on block b at stage b + t, so when it reaches a
#   plane, the chunk before it has finished that plane and the chunk after it has not
#   started it (a pipelined wavefront; Detrixhe, Gibou & Min 2013 parallelise the same
#   dependency graph along diagonal planes instead).

SWEEP_BLOCK = 8  # i-planes per pipeline stage (a parallel launch costs ~2 us here)
SERIAL_SWEEP_CELLS = 32768  # smaller boxes sweep on one thread (the launches cost more)


@njit(inline="always", cache=True)
def _indicator(f, linear):
    """phi_hat near the surface (cells, positive outside) of one volume fraction f, as
    ``surface_indicator``."""
    if linear:
        return (0.5 - f) / 0.75
    f = min(max(f, 0.0), 1.0)
    if f >= 0.5:
        return np.sqrt(2.0 * (1.0 - f)) - 1.0
    return 1.0 - np.sqrt(2.0 * f)


@njit(inline="always", cache=True)
def _outside(f, linear):
    """``_indicator(f, linear) > 0`` without its square root: f < 1/2 (for the clamped f of
    the splat fit; 2f < 1 gives sqrt(2f) < 1 in IEEE arithmetic, and a NaN is outside
    neither way)."""
    if linear:
        return (0.5 - f) / 0.75 > 0.0
    return min(max(f, 0.0), 1.0) < 0.5


@njit(parallel=True, cache=True)
def _box_indicator(density, lo, hi, linear, ind):
    """phi_hat near the surface (cells, positive outside) over the box, as
    ``surface_indicator``."""
    bx, by, bz = ind.shape
    for i in prange(bx):
        for j in range(by):
            for k in range(bz):
                ind[i, j, k] = _indicator(density[lo[0] + i, lo[1] + j, lo[2] + k], linear)


@njit(parallel=True, cache=True)
def _sides(density, lo, hi, linear, side):
    """1 where a box cell's indicator is positive (outside the liquid: ``_outside``), else
    0; side: flat (bx, by, bz) uint8."""
    ny, nz = density.shape[1], density.shape[2]
    bx, by, bz = hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]
    df = density.reshape(-1)
    for a in prange(bx):
        for b in range(by):
            row = np.uint64(((lo[0] + a) * ny + lo[1] + b) * nz + lo[2])
            at = np.uint64((a * by + b) * bz)
            for c in range(np.uint64(bz)):
                side[at + c] = np.uint8(1) if _outside(df[row + c], linear) else np.uint8(0)


@njit(inline="always", cache=True)
def _row_near(side, at, a, b, bx, by, bz, near):
    """For box row (a, b) of the flat sides (row at offset ``at``), near[k] = 1 where a
    box neighbour of cell k lies on the other side, else 0; returns whether any does. In
    loops without branches: a row beyond the box is the row itself (the same side)."""
    one = np.uint64(1)
    xm = at - np.uint64(by * bz) if a > 0 else at
    xp = at + np.uint64(by * bz) if a < bx - 1 else at
    ym = at - np.uint64(bz) if b > 0 else at
    yp = at + np.uint64(bz) if b < by - 1 else at
    for c in range(np.uint64(bz)):
        o = side[at + c]
        near[c] = (side[xm + c] ^ o) | (side[xp + c] ^ o) | (side[ym + c] ^ o) \
            | (side[yp + c] ^ o)
    for c in range(one, np.uint64(bz)):  # (k - 1, k + 1: within the row)
        near[c] |= side[at + c - one] ^ side[at + c]
    for c in range(np.uint64(bz - 1)):
        near[c] |= side[at + c + one] ^ side[at + c]
    crossed = np.uint8(0)
    for c in range(np.uint64(bz)):
        crossed |= near[c]
    return crossed != 0


@njit(parallel=True, cache=True)
def _surface_phi(density, lo, hi, linear, band, keep_outside, phi, side):
    """``signed_distance_box(sweep=False)`` of ``_box_indicator``'s indicator from the
    volume fractions, with no indicator, distance, state or city-block buffer: at each box
    cell, its indicator s where a box neighbour lies on the other side of the surface (or,
    ``keep_outside``, where 0 < s < 1), clamped to |s| <= 1, else ``band``, signed by s
    (``_seed_box`` then ``_write_signed``: the same numbers). The sides come from
    ``_sides`` (no square root; the seeds alone take one), each row's neighbours compared
    in loops without branches (a row beyond the box is the row itself: the same side), a
    row with no seed written as +-band. Through the grids' flat views at unsigned offsets
    (no wraparound checks)."""
    ny, nz = density.shape[1], density.shape[2]
    bx, by, bz = hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]
    _sides(density, lo, hi, linear, side)
    df, pf = density.reshape(-1), phi.reshape(-1)
    for a in prange(bx):
        near = np.empty(bz, np.uint8)
        for b in range(by):
            at = np.uint64((a * by + b) * bz)
            crossed = _row_near(side, at, a, b, bx, by, bz, near)
            row = np.uint64(((lo[0] + a) * ny + lo[1] + b) * nz + lo[2])
            if not crossed and not keep_outside:  # (no seed in the row: +-band)
                for c in range(np.uint64(bz)):
                    pf[row + c] = band if side[at + c] != 0 else -band
                continue
            for c in range(np.uint64(bz)):
                out = side[at + c] != 0
                d = band
                if near[c] != 0 or (keep_outside and out):  # (out: s > 0)
                    s = _indicator(df[row + c], linear)
                    if near[c] != 0 or s < 1.0:
                        d = min(abs(s), 1.0)
                pf[row + c] = d if out else -d


@njit(parallel=True, cache=True)
def _seed_box(ind, band, keep_outside, dist, state, far):
    """``_seed_from_indicator`` on box-local arrays: dist (padded by one cell; every cell
    written: the seeds' distances, band elsewhere and on the padding), state 1 = seed
    (frozen), 0 = to sweep; ``far`` starts as the city-block distance to the nearest seed
    (0 at seeds, a large number elsewhere). The sides (ind > 0) first, then each row's
    neighbours compared as ``_surface_phi`` compares them (``_row_near``), through flat
    views at unsigned offsets."""
    bx, by, bz = ind.shape
    big = bx + by + bz + 1
    tf, sf, ff, df = ind.reshape(-1), state.reshape(-1), far.reshape(-1), dist.reshape(-1)
    dy, dz = dist.shape[1], dist.shape[2]
    side = np.empty(bx * by * bz, np.uint8)
    for a in prange(bx):
        for q in range(np.uint64(a * by * bz), np.uint64((a + 1) * by * bz)):
            side[q] = np.uint8(1) if tf[q] > 0.0 else np.uint8(0)
    for a in prange(bx + 2):  # the padding: planes 0 and bx + 1, the others' border rows
        plane = np.uint64(a * dy * dz)
        if a == 0 or a == bx + 1:
            for q in range(plane, plane + np.uint64(dy * dz)):
                df[q] = band
            continue
        for q in range(plane, plane + np.uint64(dz)):
            df[q] = band
        for q in range(plane + np.uint64((dy - 1) * dz), plane + np.uint64(dy * dz)):
            df[q] = band
        for b in range(1, dy - 1):
            df[plane + np.uint64(b * dz)] = band
            df[plane + np.uint64(b * dz + dz - 1)] = band
    for a in prange(bx):
        near = np.empty(bz, np.uint8)
        for b in range(by):
            at = np.uint64((a * by + b) * bz)
            _row_near(side, at, a, b, bx, by, bz, near)
            pad = np.uint64(((a + 1) * dy + b + 1) * dz + 1)
            for c in range(np.uint64(bz)):
                s = tf[at + c]
                if near[c] != 0 or (keep_outside and 0.0 < s < 1.0):
                    df[pad + c] = min(abs(s), 1.0)
                    sf[at + c] = 1
                    ff[at + c] = 0
                else:
                    df[pad + c] = band
                    sf[at + c] = 0
                    ff[at + c] = big


@njit(inline="always", cache=True)
def _relax_row(a, b, one):
    """a[k] = min(a[k], b[k] + 1) over two rows of one length (int32 throughout: a vector
    loop, which the int64 sums of mixed widths were not). Every entry is stored, the
    smaller one: a store only where b[k] + 1 is smaller was a branch a value, which LLVM
    did not make a vector loop (0.07 against 0.025 ms for one pass over 54k cells)."""
    for k in range(a.shape[0]):
        a[k] = min(a[k], b[k] + one)


@njit(parallel=True, cache=True)
def _city_block(far):
    """City-block distance transform in place (separable: one forward and one backward
    pass along each axis; the same minima in any order). The passes along i and j run row
    against row, as vector loops over contiguous rows (``_relax_row``); the scans along k
    run a plane's rows side by side, k outer (each step's update waits on the one before
    it only within its row, so the rows' updates overlap: a row's own scan waited on
    each update: 0.14-0.21 -> 0.08 ms with the rows' vector passes for a box of 80 x 17
    x 40, 0.35-0.51 -> 0.18 for 80 x 40 x 40, this AVX2 EPYC, 2026-12-24). int32 sums
    (far is int32); flat offsets unsigned in the k scans (no wraparound checks)."""
    bx, by, bz = far.shape
    f = far.reshape(-1)
    s0, s1 = by * bz, bz
    one = np.int32(1)
    for j in prange(by):  # (along i: the k-rows of one j)
        for i in range(1, bx):
            q = i * s0 + j * s1
            _relax_row(f[q:q + bz], f[q - s0:q - s0 + bz], one)
        for i in range(bx - 2, -1, -1):
            q = i * s0 + j * s1
            _relax_row(f[q:q + bz], f[q + s0:q + s0 + bz], one)
    us1, u1 = np.uint64(s1), np.uint64(1)
    for i in prange(bx):
        for j in range(1, by):  # (along j: row j from row j - 1)
            q = i * s0 + j * s1
            _relax_row(f[q:q + bz], f[q - s1:q - s1 + bz], one)
        for j in range(by - 2, -1, -1):
            q = i * s0 + j * s1
            _relax_row(f[q:q + bz], f[q + s1:q + s1 + bz], one)
        base = np.uint64(i * s0)
        for k in range(np.uint64(1), np.uint64(bz)):  # (along k: the plane's rows at k)
            q = base + k
            for _ in range(by):
                f[q] = min(f[q], f[q - u1] + one)
                q += us1
        for k in range(bz - 2, -1, -1):
            q = base + np.uint64(k)
            for _ in range(by):
                f[q] = min(f[q], f[q + u1] + one)
                q += us1


@njit(parallel=True, cache=True)
def _row_ranges(state, far, reach, rlo, rhi, ind, inside_only, dirty):
    """Per (i, j) row, the k-range [rlo, rhi) of cells to sweep (state 0 and within
    ``reach`` city-block steps of a seed, and with ``inside_only`` inside the liquid:
    ind <= 0); the other cells of state 0 get state 2. Each cell to sweep is flagged in
    the padded ``dirty`` (zero before) where a seed lies beside it: the cells the first
    update can change, those one city-block step from a seed (far == 1: seeds alone are
    at 0). Until 2026-12-24 a pass of its own flagged every seed's six neighbours, cells
    no sweep visits and the padding among them, whose flags no sweep reads. Through flat
    views at unsigned offsets."""
    bx, by, bz = state.shape
    dy, dz = dirty.shape[1], dirty.shape[2]
    sf, ff, tf, df = state.reshape(-1), far.reshape(-1), ind.reshape(-1), dirty.reshape(-1)
    for i in prange(bx):
        for j in range(by):
            at = np.uint64((i * by + j) * bz)
            pad = np.uint64(((i + 1) * dy + j + 1) * dz + 1)
            a = bz
            b = 0
            for k in range(bz):
                q = at + np.uint64(k)
                if sf[q] == 0:
                    if ff[q] < reach and not (inside_only and tf[q] > 0.0):
                        if k < a:
                            a = k
                        b = k + 1
                        if ff[q] == 1:
                            df[pad + np.uint64(k)] = 1
                    else:
                        sf[q] = 2
            rlo[i, j] = a
            rhi[i, j] = b


@njit(inline="always", cache=True)
def flag_neighbours_flat(tf, p, sdi, sdj):
    """Flag the six neighbours of flat offset p (unsigned) in the padded dirty array's
    flat view tf, of strides (sdi, sdj, 1)."""
    one = np.uint64(1)
    tf[p - sdi] = 1
    tf[p + sdi] = 1
    tf[p - sdj] = 1
    tf[p + sdj] = 1
    tf[p - one] = 1
    tf[p + one] = 1


@njit(cache=True)
def _sweep_rows(dist, state, dirty, rlo, rhi, ia, ib, si, sj, ka, kb, sk, big):
    """One sweep's updates over the planes [ia, ib) (step si), every row j (step sj), and
    the k-range [ka, kb) of each row (in the sweep's k direction); through flat views at
    unsigned offsets (no wraparound checks: 0.95-0.97x the time of the 3-d indexing at
    R = 80, the same updates), each update by ``_solve_eikonal_after``."""
    by, bz = state.shape[1], state.shape[2]
    dy, dz = dist.shape[1], dist.shape[2]
    df, tf, sf = dist.reshape(-1), dirty.reshape(-1), state.reshape(-1)
    sdi, sdj, one = np.uint64(dy * dz), np.uint64(dz), np.uint64(1)
    j0, j1 = (0, by) if sj > 0 else (by - 1, -1)
    for i in range(ia, ib, si):
        for j in range(j0, j1, sj):
            k0 = max(rlo[i, j], ka)
            k1 = min(rhi[i, j], kb)
            if k0 >= k1:
                continue
            kf, kl = (k0, k1) if sk > 0 else (k1 - 1, k0 - 1)
            base = np.uint64(((i + 1) * dy + j + 1) * dz + 1)  # (the padded cell of k = 0)
            sbase = np.uint64((i * by + j) * bz)
            for k in range(kf, kl, sk):
                p = base + np.uint64(k)
                if tf[p] == 0 or sf[sbase + np.uint64(k)] != 0:
                    continue
                tf[p] = 0
                a = min(df[p - sdi], df[p + sdi])
                b = min(df[p - sdj], df[p + sdj])
                c = min(df[p - one], df[p + one])
                if a >= big and b >= big and c >= big:
                    continue
                lo, hi = min(a, b), max(a, b)
                d = _solve_eikonal_after(lo, hi, _two_sided(lo, hi), c)
                if d < df[p]:
                    df[p] = min(d, big)
                    # only a changed value can change a neighbour's next update
                    flag_neighbours_flat(tf, p, sdi, sdj)


@njit(inline="always", cache=True)
def _sweep_block(dist, state, dirty, rlo, rhi, band, kcuts, block, d, b, chunk):
    """Sweep d's updates over block b of ``block`` i-planes (in the sweep's i order) and
    k-chunk ``chunk`` (in its k order) of ``_sweep_pipelined``."""
    bx = state.shape[0]
    T = kcuts.shape[0] - 1
    si = 1 if d & 4 == 0 else -1
    sj = 1 if d & 2 == 0 else -1
    sk = 1 if d & 1 == 0 else -1
    if si > 0:
        ia, ib = b * block, min(bx, (b + 1) * block)
    else:
        ia, ib = bx - 1 - b * block, max(-1, bx - 1 - (b + 1) * block)
    c = chunk if sk > 0 else np.int64(T - 1) - chunk
    _sweep_rows(dist, state, dirty, rlo, rhi, ia, ib, si, sj, kcuts[c], kcuts[c + 1], sk, band)


@njit(parallel=True, cache=True)
def _sweep_pipelined(dist, state, dirty, rlo, rhi, band, kcuts, block):
    """The eight sweeps; the k-range is cut into len(kcuts) - 1 chunks (one a thread),
    the i-range into blocks of ``block`` planes, and chunk t (in the sweep's k order)
    works on block b at stage b + t."""
    bx = state.shape[0]
    T = kcuts.shape[0] - 1
    nblk = (bx + block - 1) // block
    for d in range(8):
        for stage in range(nblk + T - 1):
            for t in prange(T):
                b = stage - t
                if b < 0 or b >= nblk:
                    continue
                _sweep_block(dist, state, dirty, rlo, rhi, band, kcuts, block, d, b,
                             np.int64(t))


@njit(cache=True)
def sweep_serial(dist, state, dirty, rlo, rhi, band):
    """The eight sweeps on the calling thread (``_sweep_pipelined`` with one chunk and one
    block: the same updates in the same order), for a task of a parallel region
    (sim/overlap.py), where a parallel loop would start a nested team of threads."""
    cuts = np.array([0, state.shape[2]], np.int64)
    for d in range(8):
        _sweep_block(dist, state, dirty, rlo, rhi, band, cuts, state.shape[0], d, 0,
                     np.int64(0))


@njit(cache=True)
def _to_sweep_per_k(state):
    """The number of cells to sweep (state 0) in each k-plane of the box."""
    bx, by, bz = state.shape
    per_k = np.zeros(bz, np.int64)
    for i in range(bx):
        for j in range(by):
            for k in range(bz):
                per_k[k] += state[i, j, k] == 0
    return per_k


def _balanced_cuts(state, T):
    """Cut the k-range into T chunks holding about the same number of cells to sweep."""
    per_k = _to_sweep_per_k(state).astype(np.float64)
    total = per_k.sum()
    bz = state.shape[2]
    if T <= 1 or total == 0 or bz < 2:
        return np.array([0, bz], np.int64)
    T = min(T, bz)
    c = np.cumsum(per_k)
    cuts = np.searchsorted(c, total * np.arange(1, T) / T) + 1
    return np.unique(np.concatenate([[0], np.clip(cuts, 1, bz - 1), [bz]])).astype(np.int64)


@njit(parallel=True, cache=True)
def _write_signed(phi, lo, ind, dist):
    """phi over the box: the distances (dist, padded by a cell) signed by the indicator;
    through flat views at unsigned offsets (no wraparound checks)."""
    bx, by, bz = ind.shape
    ny, nz = phi.shape[1], phi.shape[2]
    dy, dz = dist.shape[1], dist.shape[2]
    pf, tf, df = phi.reshape(-1), ind.reshape(-1), dist.reshape(-1)
    for i in prange(bx):
        for j in range(by):
            out = np.uint64(((lo[0] + i) * ny + lo[1] + j) * nz + lo[2])
            src = np.uint64(((i + 1) * dy + j + 1) * dz + 1)
            at = np.uint64((i * by + j) * bz)
            for k in range(np.uint64(bz)):
                d = df[src + k]
                pf[out + k] = d if tf[at + k] > 0.0 else -d


class PendingSweep:
    """A band-limited sweep set up and not yet run (``signed_distance_box(defer=True)``):
    phi already holds the seeds (and +-band elsewhere); ``finish`` runs the sweeps on
    ``threads`` threads and writes the swept distances, ``arrays`` are the sweep's own (a
    caller that runs it beside other work: ``sim.overlap``)."""

    def __init__(self, dist, state, dirty, rlo, rhi, band, threads, lo, ind, phi):
        self.arrays = (dist, state, dirty, rlo, rhi, float(band))
        self.threads = int(threads)
        self.lo, self.ind, self.phi = np.asarray(lo, np.int64), ind, phi

    def finish(self, swept=False):
        """Run the eight sweeps (unless ``swept``: someone ran them on ``arrays``), then
        write the distances into phi."""
        if not swept:
            state = self.arrays[1]
            if self.threads == 1 or state.size < SERIAL_SWEEP_CELLS:
                sweep_serial(*self.arrays)  # (one chunk, one block)
            else:
                _sweep_pipelined(*self.arrays, _balanced_cuts(state, self.threads),
                                 SWEEP_BLOCK)
        _write_signed(self.phi, self.lo, self.ind, self.arrays[0])
        return self.phi


def signed_distance_box(ind, lo, band, keep_outside, phi, threads=None, sweep=True,
                        defer=False):
    """The fast path of ``signed_distance``: ``ind`` is the indicator over the box at
    ``lo``; writes phi over the box in place (the caller keeps ``band`` elsewhere).

    ``sweep=False`` writes the seeds only (the cells beside the surface, the same values)
    and +-band, with the same sign, everywhere else: what the step itself reads of phi
    (``Simulation.phi`` sweeps the rest when it is read). ``sweep="inside"`` sweeps the
    liquid's side only and leaves +band outside the seeds: the same values inside, bit
    for bit, since a non-seed cell inside has no neighbour outside (it would be a seed),
    so no update inside reads, or is woken by, a cell outside. That is what a network's
    inputs read (phi at every FLUID cell and its six neighbours, inside or seeds).
    ``defer`` (with a sweep): write the seeds and return a ``PendingSweep`` instead of
    sweeping (the same distances once it finishes)."""
    if sweep not in (True, False, "inside"):
        raise ValueError(f"sweep must be True, False or 'inside', not {sweep!r}")
    shape = ind.shape
    if min(shape) <= 0:
        return phi
    T = int(threads or numba.get_num_threads())
    ind = np.ascontiguousarray(ind)  # (the kernels read flat views)
    dist = np.empty((shape[0] + 2, shape[1] + 2, shape[2] + 2))  # (_seed_box writes it all)
    state = np.empty(shape, np.uint8)
    far = np.empty(shape, np.int32)
    _seed_box(ind, float(band), keep_outside, dist, state, far)
    if not sweep:
        _write_signed(phi, np.asarray(lo, np.int64), ind, dist)
        return phi
    _city_block(far)
    rlo = np.empty(shape[:2], np.int32)
    rhi = np.empty(shape[:2], np.int32)
    dirty = np.zeros(dist.shape, np.uint8)
    # m / sqrt(3) >= band  <=>  m >= band sqrt(3): sweep cells with m < reach
    _row_ranges(state, far, int(np.ceil(float(band) * np.sqrt(3.0))), rlo, rhi, ind,
                sweep == "inside", dirty)
    pending = PendingSweep(dist, state, dirty, rlo, rhi, band, T, lo, ind, phi)
    if defer:
        _write_signed(phi, pending.lo, ind, dist)  # (the seeds, and +-band beyond them)
        return pending
    return pending.finish()


def liquid_level_set_into(phi, density, lo, hi, band, fit="splat", thin=False, sweep=True,
                          defer=False):
    """``liquid_level_set`` written into ``phi`` over the box [lo, hi) (phi must already
    hold ``band`` outside it): the simulation's path, with no full-grid temporaries.
    ``sweep=False``: the surface cells only; ``"inside"``: the liquid's side only
    (``signed_distance_box``). ``defer``: returns the ``PendingSweep`` (None for an empty
    box or no sweep), phi holding the seeds."""
    lo = np.asarray(lo, np.int64)
    hi = np.asarray(hi, np.int64)
    shape = tuple(int(x) for x in np.maximum(hi - lo, 0))
    if min(shape) <= 0:
        return None if defer else phi
    if not sweep:  # (the seeds alone: one pass, no box buffers)
        _surface_phi(density, lo, hi, fit == "linear", float(band), bool(thin), phi,
                     np.empty(shape[0] * shape[1] * shape[2], np.uint8))
        return None if defer else phi
    ind = np.empty(shape)
    _box_indicator(density, lo, hi, fit == "linear", ind)
    out = signed_distance_box(ind, lo, band, thin, phi, sweep=sweep, defer=defer and sweep)
    return (out if isinstance(out, PendingSweep) else None) if defer else out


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

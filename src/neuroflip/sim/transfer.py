"""Particle <-> grid transfers: P2G onto the MAC faces, G2P with a PIC/FLIP blend.

P2G is a scatter, which races under ``prange``. The reference kernel (``p2g``) has each
thread splat its own slice of particles into private buffers that are summed
afterwards, over the active box only; ``p2g_serial`` is the same splat on one thread.

The fast path (``cell_order``, then ``p2g_ordered``, or ``p2g_sorted`` once the arrays
are gathered into that order) orders the particles by cell (a stable counting sort), so
that a cell's particles are neighbours in memory and every stage that reads or writes
the grid through them touches memory in order. A particle splats into the cells and
faces of its own cell and the ones beside it, so slabs of at least two cells along x
whose particles are splatted in two colours (even slabs, then odd) never write the same
place at once: one set of box buffers, no per-thread copies to sum. Between sorts
(``p2g_chunks``) the particles are splatted in storage order, in the index ranges the
last sort's chunks had, for as long as the particles of two chunks of one colour stay
three slabs apart (``chunks_apart``, checked on their cells every step; where they do
not, the caller sorts again): no sort and no index array on most steps. G2P
samples u and u_old with the same weights (the FLIP update is u - u_old, linear in
both), so no du grids are made (``particles.g2p_advect``).
"""

import numba
import numpy as np
from numba import njit, prange

from neuroflip.sim.interp import KEY_BITS, base_frac, box_cell, cell_key, mac_bases, sample_velocity
from neuroflip.sim.simd import splat_cells, splat_pairs


@njit(inline="always", cache=True)
def _splat(buf_sum, buf_w, t, gx, gy, gz, n0, n1, n2, o0, o1, o2, value):
    """Trilinear splat of one sample; (n0, n1, n2) clamp to the full grid, (o0, o1, o2)
    is the buffer's origin (the active box's low corner)."""
    i, fx = base_frac(gx, n0)
    j, fy = base_frac(gy, n1)
    k, fz = base_frac(gz, n2)
    i -= o0
    j -= o1
    k -= o2
    for a in range(2):
        wx = fx if a else 1.0 - fx
        for b in range(2):
            wy = fy if b else 1.0 - fy
            for c in range(2):
                wz = fz if c else 1.0 - fz
                wt = wx * wy * wz
                buf_w[t, i + a, j + b, k + c] += wt
                buf_sum[t, i + a, j + b, k + c] += wt * value


@njit(inline="always", cache=True)
def _splat_range(pos, vel, start, end, inv_dx, t, shape, lo, su, wu, sv, wv, sw, ww, dens, cnt,
                 pmass):
    nx, ny, nz = shape[0], shape[1], shape[2]
    o0, o1, o2 = lo[0], lo[1], lo[2]
    for p in range(start, end):
        gx = pos[p, 0] * inv_dx
        gy = pos[p, 1] * inv_dx
        gz = pos[p, 2] * inv_dx
        _splat(su, wu, t, gx, gy - 0.5, gz - 0.5, nx + 1, ny, nz, o0, o1, o2, vel[p, 0])
        _splat(sv, wv, t, gx - 0.5, gy, gz - 0.5, nx, ny + 1, nz, o0, o1, o2, vel[p, 1])
        _splat(sw, ww, t, gx - 0.5, gy - 0.5, gz, nx, ny, nz + 1, o0, o1, o2, vel[p, 2])
        # cell-centred particle volume fraction (the level set's source) and occupancy
        ci, fx = base_frac(gx - 0.5, nx)
        cj, fy = base_frac(gy - 0.5, ny)
        ck, fz = base_frac(gz - 0.5, nz)
        ci -= o0
        cj -= o1
        ck -= o2
        for a in range(2):
            wx = fx if a else 1.0 - fx
            for b in range(2):
                wy = fy if b else 1.0 - fy
                for c in range(2):
                    wz = fz if c else 1.0 - fz
                    dens[t, ci + a, cj + b, ck + c] += wx * wy * wz * pmass
        ii = min(max(int(gx), 0), nx - 1) - o0
        jj = min(max(int(gy), 0), ny - 1) - o1
        kk = min(max(int(gz), 0), nz - 1) - o2
        cnt[t, ii, jj, kk] += 1


@njit(parallel=True, cache=True)
def _reduce_faces(s, wgt, out, valid, lo):
    T, bx, by, bz = s.shape
    for i in prange(bx):
        for j in range(by):
            for k in range(bz):
                sw = 0.0
                ww = 0.0
                for t in range(T):
                    sw += s[t, i, j, k]
                    ww += wgt[t, i, j, k]
                if ww > 1e-9:
                    out[lo[0] + i, lo[1] + j, lo[2] + k] = sw / ww
                    valid[lo[0] + i, lo[1] + j, lo[2] + k] = 1
                else:
                    out[lo[0] + i, lo[1] + j, lo[2] + k] = 0.0
                    valid[lo[0] + i, lo[1] + j, lo[2] + k] = 0


@njit(parallel=True, cache=True)
def _reduce_cells(dens, cnt, out_dens, out_cnt, lo):
    T, bx, by, bz = dens.shape
    for i in prange(bx):
        for j in range(by):
            for k in range(bz):
                d = 0.0
                c = 0
                for t in range(T):
                    d += dens[t, i, j, k]
                    c += cnt[t, i, j, k]
                out_dens[lo[0] + i, lo[1] + j, lo[2] + k] = d
                out_cnt[lo[0] + i, lo[1] + j, lo[2] + k] = c


@njit(parallel=True, cache=True)
def _splat_parallel(pos, vel, inv_dx, shape, lo, su, wu, sv, wv, sw, ww, dens, cnt, pmass):
    T = su.shape[0]
    n = pos.shape[0]
    for t in prange(T):
        _splat_range(pos, vel, (t * n) // T, ((t + 1) * n) // T, inv_dx, t, shape, lo,
                     su, wu, sv, wv, sw, ww, dens, cnt, pmass)


@njit(cache=True)
def _splat_serial(pos, vel, inv_dx, shape, lo, su, wu, sv, wv, sw, ww, dens, cnt, pmass):
    _splat_range(pos, vel, 0, pos.shape[0], inv_dx, 0, shape, lo, su, wu, sv, wv, sw, ww,
                 dens, cnt, pmass)


def splat_buffers(threads, lo, hi):
    """Zeroed per-thread buffers over the active box: (su, wu, sv, wv, sw, ww, dens, cnt)."""
    bx, by, bz = (int(h - l) for l, h in zip(lo, hi))
    su = np.zeros((threads, bx + 1, by, bz))
    sv = np.zeros((threads, bx, by + 1, bz))
    sw = np.zeros((threads, bx, by, bz + 1))
    return (su, np.zeros_like(su), sv, np.zeros_like(sv), sw, np.zeros_like(sw),
            np.zeros((threads, bx, by, bz)), np.zeros((threads, bx, by, bz), np.int32))


def _p2g(splat, threads, pos, vel, dx, shape, lo, hi, out, pmass):
    lo = np.asarray(lo, np.int64)
    hi = np.asarray(hi, np.int64)
    if np.any(hi <= lo):
        return
    bufs = splat_buffers(threads, lo, hi)
    splat(pos, vel, 1.0 / dx, np.asarray(shape, np.int64), lo, *bufs, pmass)
    su, wu, sv, wv, sw, ww, dens, cnt = bufs
    u, v, w, valid_u, valid_v, valid_w, density, count = out
    _reduce_faces(su, wu, u, valid_u, lo)
    _reduce_faces(sv, wv, v, valid_v, lo)
    _reduce_faces(sw, ww, w, valid_w, lo)
    _reduce_cells(dens, cnt, density, count, lo)


def p2g(pos, vel, dx, shape, lo, hi, out, pmass=0.125):
    """Particles to grid over the active box [lo, hi) of cells (faces up to hi inclusive).

    Every particle must lie inside the box. ``out`` = (u, v, w, valid_u, valid_v,
    valid_w, density, count): face velocities (m/s, weighted averages), uint8 masks of
    faces that received weight, the cell-centred particle volume fraction (each
    particle carries ``pmass`` cells of volume) and the int32 particle count per cell.
    Race-free: each thread splats its slice of particles into its own box buffers.
    """
    _p2g(_splat_parallel, numba.get_num_threads(), pos, vel, dx, shape, lo, hi, out, pmass)


def p2g_serial(pos, vel, dx, shape, lo, hi, out, pmass=0.125):
    """The same transfer on one thread: the reference for tests."""
    _p2g(_splat_serial, 1, pos, vel, dx, shape, lo, hi, out, pmass)


@njit(parallel=True, cache=True)
def g2p(pos, vel, u, v, w, du, dv, dw, dx, flip_ratio):
    """Grid to particles: PIC value blended with the FLIP update (du = u_new - u_old)."""
    inv_dx = 1.0 / dx
    for p in prange(pos.shape[0]):
        x, y, z = pos[p, 0], pos[p, 1], pos[p, 2]
        pu, pv, pw = sample_velocity(u, v, w, x, y, z, inv_dx)
        fu, fv, fw = sample_velocity(du, dv, dw, x, y, z, inv_dx)
        vel[p, 0] = (1.0 - flip_ratio) * pu + flip_ratio * (vel[p, 0] + fu)
        vel[p, 1] = (1.0 - flip_ratio) * pv + flip_ratio * (vel[p, 1] + fv)
        vel[p, 2] = (1.0 - flip_ratio) * pw + flip_ratio * (vel[p, 2] + fw)


# ------------------------------------------------------------------ the fast path
@njit(parallel=True, cache=True)
def cell_keys(pos, dx, shape, key):
    """Every particle's grid cell (``cell_key``) into key (int64)."""
    inv_dx = 1.0 / dx
    for p in prange(pos.shape[0]):
        key[p] = cell_key(pos[p, 0], pos[p, 1], pos[p, 2], inv_dx, shape[0], shape[1], shape[2])


@njit(cache=True)
def _counting_order(key, lo, bshape, start, order):
    """Stable counting sort of the particles by box-local cell (i-major): start[c] = first
    slot of box cell c, order[slot] = particle."""
    local = np.empty(key.shape[0], np.int32)
    by, bz = bshape[1], bshape[2]
    for p in range(key.shape[0]):
        c = box_cell(key[p], lo, by, bz)
        local[p] = c
        start[c + 1] += 1
    for c in range(1, start.shape[0]):
        start[c] += start[c - 1]
    fill = start[:-1].copy()
    for p in range(key.shape[0]):
        c = local[p]
        order[fill[c]] = p
        fill[c] += 1


@njit(parallel=True, cache=True)
def _counting_order_threads(key, lo, bshape, start, order, hist):
    """``_counting_order`` on T = hist.shape[0] threads, the same (stable) result: thread t
    counts its slice of particles into hist[t]; a cell's slots go to the threads in
    order, each taking its particles in storage order."""
    T, ncell = hist.shape
    n = key.shape[0]
    by, bz = bshape[1], bshape[2]
    local = np.empty(n, np.int32)
    for t in prange(T):
        for c in range(ncell):
            hist[t, c] = 0
        for p in range((t * n) // T, ((t + 1) * n) // T):
            c = box_cell(key[p], lo, by, bz)
            local[p] = c
            hist[t, c] += 1
    # cell totals -> start, in T blocks of cells: block sums, their prefix, then each block
    block = np.zeros(T + 1, np.int64)
    for t in prange(T):
        acc = 0
        for c in range((t * ncell) // T, ((t + 1) * ncell) // T):
            for u in range(T):
                acc += hist[u, c]
        block[t + 1] = acc
    for t in range(T):
        block[t + 1] += block[t]
    for t in prange(T):
        acc = block[t]
        for c in range((t * ncell) // T, ((t + 1) * ncell) // T):
            start[c] = acc
            for u in range(T):  # hist becomes each thread's first slot in the cell
                h = hist[u, c]
                hist[u, c] = acc
                acc += h
    start[ncell] = n
    for t in prange(T):
        for p in range((t * n) // T, ((t + 1) * n) // T):
            c = local[p]
            order[hist[t, c]] = p
            hist[t, c] += 1


@njit(parallel=True, cache=True)
def gather_rows(src, order, out):
    """out[q] = src[order[q]] for (n, 3) rows."""
    for q in prange(order.shape[0]):
        p = order[q]
        out[q, 0] = src[p, 0]
        out[q, 1] = src[p, 1]
        out[q, 2] = src[p, 2]


PARALLEL_SORT_CELLS = 1 << 24  # threads x box cells above which cell_order counts serially


def cell_order(key, lo, hi):
    """(start, order): the particles of box cell c (i-major) are order[start[c]:start[c+1]],
    in their storage order (a stable counting sort of ``key``, from ``cell_keys``, over the
    box [lo, hi), which must hold every particle)."""
    lo = np.asarray(lo, np.int64)
    bshape = np.maximum(np.asarray(hi, np.int64) - lo, 0)
    ncell = int(np.prod(bshape))
    start = np.zeros(ncell + 1, np.int64)
    order = np.empty(key.shape[0], np.int32)
    T = numba.get_num_threads()
    if T > 1 and T * ncell <= PARALLEL_SORT_CELLS and key.shape[0] >= 4 * ncell // 8:
        _counting_order_threads(key, lo, bshape, start, order, np.empty((T, ncell), np.int64))
    else:  # one count array per thread would cost more than the particles
        _counting_order(key, lo, bshape, start, order)
    return start, order


@njit(cache=True)
def _slab_edges(start, bx, plane, parts, width):
    """``slab_chunks``' loop (the particles of x-slab i: start[(i + 1) plane] - start[i plane])."""
    edges = np.empty(bx + 2, np.int64)
    edges[0] = 0
    m = 1
    target = max(1, start[start.shape[0] - 1] // max(1, parts))
    acc = 0
    for i in range(bx):
        if plane:
            acc += start[(i + 1) * plane] - start[i * plane]
        if acc >= target and i + 1 - edges[m - 1] >= width and bx - (i + 1) >= width:
            edges[m] = i + 1
            m += 1
            acc = 0
    edges[m] = bx
    return edges[:m + 1].copy()


def slab_chunks(start, bshape, parts, width=2):
    """Cut the box's x-slabs into chunks of >= ``width`` (>= 2) slabs holding about
    n / parts particles each: (edges of the chunks in slabs, as an int64 array)."""
    return _slab_edges(start, int(bshape[0]), int(bshape[1] * bshape[2]), int(parts),
                       max(2, int(width)))


def chunk_cuts(start, edges, bshape):
    """The particle (or order) index where each chunk of x-slabs (``slab_chunks``' edges)
    begins, and the count at the end: the chunks as ranges of the cell order."""
    return start[edges * int(bshape[1] * bshape[2])]


@njit(cache=True)
def split_chunks(cuts, per):
    """The ranges ``cuts`` (``chunk_cuts``) each cut into ``per`` of about equal size, in
    order: chunk c's pieces are c * per .. (c + 1) * per - 1 (``chunk_slabs_from_bounds``);
    piece q of chunk c begins at cuts[c] + (cuts[c + 1] - cuts[c]) * q // per. (A compiled
    loop: the step calls it every substep, where numpy's few small calls took 20-150 us.)"""
    m = cuts.shape[0] - 1
    out = np.empty(m * per + 1, np.int64)
    for c in range(m):
        for q in range(per):
            out[c * per + q] = cuts[c] + ((cuts[c + 1] - cuts[c]) * q) // per
    out[m * per] = cuts[m]
    return out


@njit(parallel=True, cache=True)
def _chunk_slabs(key, cuts, lo0, out):
    """Each chunk's (first, last) box x-slab of its particles' cells (``cell_key``);
    (1, 0) for an empty chunk."""
    for c in prange(cuts.shape[0] - 1):
        a, b = np.int64(1) << 62, np.int64(-1)
        for p in range(cuts[c], cuts[c + 1]):
            i = (key[p] >> (2 * KEY_BITS)) - lo0
            a = min(a, i)
            b = max(b, i)
        out[c, 0], out[c, 1] = (a, b) if cuts[c + 1] > cuts[c] else (1, 0)


@njit(cache=True)
def _apart(slabs):
    """Whether the chunks of each colour (even ones, odd ones) write apart: a particle of
    slab i writes slabs i - 1 .. i + 1 of the box buffers, so two chunks of a colour need
    three slabs between their particles' (a chunk of slabs [a, b] writes [a - 1, b + 1])."""
    m = slabs.shape[0]
    for c in range(m):
        if slabs[c, 1] < slabs[c, 0]:
            continue
        for c2 in range(c + 2, m, 2):
            if slabs[c2, 1] < slabs[c2, 0]:
                continue
            if slabs[c2, 0] - slabs[c, 1] < 3 and slabs[c, 0] - slabs[c2, 1] < 3:
                return False
    return True


@njit(cache=True)
def chunk_slabs_from_bounds(bounds, per, dx, nx, lo):
    """``_chunk_slabs`` from the particles' (min, max) positions in pieces of the chunks
    (bounds (S, 2, 3), ``per`` pieces a chunk, in order: ``particles.g2p_advect`` with
    the chunks' ranges cut into ``per`` each): a particle's x-slab is ``cell_key``'s,
    int(x / dx) within the grid, which rises with x, so a chunk's first and last slabs
    are those of its least and greatest x; (1, 0) for a chunk with no particle. (A
    compiled loop, as ``split_chunks``.)"""
    m = bounds.shape[0] // per
    slabs = np.empty((m, 2), np.int64)
    inv = 1.0 / dx
    for c in range(m):
        xlo, xhi = np.inf, -np.inf
        for q in range(c * per, (c + 1) * per):
            xlo = min(xlo, bounds[q, 0, 0])
            xhi = max(xhi, bounds[q, 1, 0])
        if xlo <= xhi:
            slabs[c, 0] = min(max(np.trunc(xlo * inv), 0.0), nx - 1.0) - lo[0]
            slabs[c, 1] = min(max(np.trunc(xhi * inv), 0.0), nx - 1.0) - lo[0]
        else:
            slabs[c, 0], slabs[c, 1] = 1, 0
    return slabs


def chunks_apart(key, cuts, lo, slabs=None):
    """Whether the particle ranges ``cuts`` (``chunk_cuts`` of an earlier cell order) can
    still be splatted in two colours, even ranges then odd ones, with no two threads
    writing one place: the particles have moved since the ranges were cut, and the
    test is on the cells they are in now (``key``; or each range's first and last
    x-slab, ``slabs``, where the caller has them: ``chunk_slabs_from_bounds``)."""
    if slabs is None:
        slabs = np.empty((cuts.shape[0] - 1, 2), np.int64)
        _chunk_slabs(key, cuts, np.int64(lo[0]), slabs)
    return bool(_apart(slabs))


@njit(inline="always", cache=True)
def _splat_particle(pos, vel, p, inv_dx, nx, ny, nz, o0, o1, o2, st, bu, bv, bw, dens, cnt,
                    pmass):
    """One particle's four splats and its count in its own cell (``_splat_ordered``); st:
    the buffers' element strides (u0, u1, v0, v1, w0, w1, c0, c1)."""
    su0, su1, sv0, sv1, sw0, sw1, sc0, sc1 = st
    two = np.uint64(2)
    i, j, k, ci, cj, ck, fx, fy, fz, cfx, cfy, cfz = mac_bases(
        pos[p, 0], pos[p, 1], pos[p, 2], inv_dx, nx, ny, nz)
    i, j, k, ci, cj, ck = i - o0, j - o1, k - o2, ci - o0, cj - o1, ck - o2
    splat_pairs(bu, i * su0 + cj * su1 + two * ck, su0, su1, fx, cfy, cfz, vel[p, 0])
    splat_pairs(bv, ci * sv0 + j * sv1 + two * ck, sv0, sv1, cfx, fy, cfz, vel[p, 1])
    splat_pairs(bw, ci * sw0 + cj * sw1 + two * k, sw0, sw1, cfx, cfy, fz, vel[p, 2])
    # the cell-centred volume fraction (the level set's source)
    splat_cells(dens, ci * sc0 + cj * sc1 + ck, sc0, sc1, cfx, cfy, cfz, pmass)
    cnt[i * sc0 + j * sc1 + k] += 1  # (the face indices are the particle's cell's: cell_key)


@njit(cache=True)
def _colour_runs(cuts, colour, T):
    """Chunks colour, colour + 2, ... of ``cuts`` (numbered c = 0, 1, ... within the
    colour) cut into T contiguous runs holding about equal numbers of particles: run t is
    c in [runs[t], runs[t + 1]). Each cut lies at the chunk boundary whose particle count
    before it is nearest t / T of the colour's."""
    m = (cuts.shape[0] - colour) // 2  # (the chunks colour, colour + 2, ... < nch)
    before = np.zeros(m + 1, np.int64)
    for c in range(m):
        ch = 2 * c + colour
        before[c + 1] = before[c] + cuts[ch + 1] - cuts[ch]
    runs = np.empty(T + 1, np.int64)
    runs[0] = 0
    runs[T] = m
    c = 0
    for t in range(1, T):
        target = before[m] * t / T
        while c < m and before[c + 1] <= target:
            c += 1
        if c < m and before[c + 1] - target < target - before[c]:
            c += 1
        runs[t] = max(c, runs[t - 1])
    return runs


@njit(parallel=True, cache=True)
def _splat_ordered(pos, vel, order, inv_dx, shape, lo, bshape, cuts, bu, bv, bw, dens, cnt,
                   pmass, sorted_, T):
    """Splat the particles in ``order`` (``sorted_``: in storage order, no index array
    read) chunk by chunk (chunk c: positions cuts[c] .. cuts[c + 1] - 1 of the order),
    even chunks then odd ones, each colour's as T runs of chunks (one a thread,
    ``_colour_runs``); bu/bv/bw: flat interleaved face buffers of the box, dens: flat box
    cells, cnt: each box cell's particle count. Each particle's face and centre indices
    and fractions are found once (``interp.mac_bases``) for its four splats."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    o0, o1, o2 = np.uint64(lo[0]), np.uint64(lo[1]), np.uint64(lo[2])
    by, bz = bshape[1], bshape[2]
    # element strides of the box buffers: u (bx+1, by, bz, 2), v (bx, by+1, bz, 2),
    # w (bx, by, bz+1, 2), cells (bx, by, bz)
    st = (np.uint64(2 * by * bz), np.uint64(2 * bz), np.uint64(2 * (by + 1) * bz),
          np.uint64(2 * bz), np.uint64(2 * by * (bz + 1)), np.uint64(2 * (bz + 1)),
          np.uint64(by * bz), np.uint64(bz))
    for colour in range(2):
        # the colour's chunks (colour, colour + 2, ...) as T runs of about equal particle
        # counts, one a thread (a static schedule over the chunks gave one thread 4 of 7,
        # 51k particles against 34k); which thread splats a chunk changes no sum
        runs = _colour_runs(cuts, colour, T)
        for t in prange(T):
            for c in range(runs[t], runs[t + 1]):
                ch = 2 * c + colour
                q0, q1 = cuts[ch], cuts[ch + 1]
                if sorted_:
                    for p in range(q0, q1):
                        _splat_particle(pos, vel, p, inv_dx, nx, ny, nz, o0, o1, o2, st, bu,
                                        bv, bw, dens, cnt, pmass)
                else:
                    for q in range(q0, q1):
                        _splat_particle(pos, vel, order[q], inv_dx, nx, ny, nz, o0, o1, o2,
                                        st, bu, bv, bw, dens, cnt, pmass)


@njit(parallel=True, cache=True)
def _splat_rows(cnt, bshape, rlo, rhi):
    """Where the splat can have written (``_splat_particle``): for every row (a, b) of the
    box buffers (a <= bx, b <= by: the face grids' rows too), the k-range [rlo, rhi) of
    entries that particles of the box cells (a - 1 .. a + 1, b - 1 .. b + 1) reach; rlo >= rhi
    where none does (cnt: the splat's count of each box cell's particles, flat). A
    particle of cell (i, j, k) splats its own cell and the ones beside it (the faces
    along its axis: i and i + 1), so a buffer row's entries lie within one of
    the k-extent of the particles in the 3 x 3 cell rows around it (one more for w's faces).
    Every entry outside these ranges is zero after the splat: the reductions write the
    grids' zeros there without reading the buffers."""
    bx, by, bz = bshape[0], bshape[1], bshape[2]
    kmin = np.empty((bx, by), np.int64)
    kmax = np.empty((bx, by), np.int64)
    for a in prange(bx):  # each cell row's first and last occupied cell
        for b in range(by):
            c = (a * by + b) * bz
            lo, hi = bz, -1
            for k in range(bz):
                if cnt[c + k] > 0:
                    lo = k
                    break
            if lo < bz:
                for k in range(bz - 1, lo - 1, -1):
                    if cnt[c + k] > 0:
                        hi = k
                        break
            kmin[a, b], kmax[a, b] = lo, hi
    for a in prange(bx + 1):
        for b in range(by + 1):
            lo, hi = bz, -1
            for a2 in range(max(a - 1, 0), min(a + 2, bx)):
                for b2 in range(max(b - 1, 0), min(b + 2, by)):
                    lo = min(lo, kmin[a2, b2])
                    hi = max(hi, kmax[a2, b2])
            rlo[a, b] = max(lo - 1, 0)
            rhi[a, b] = hi + 2 if hi >= 0 else 0  # (the buffers' own ends clip it)


@njit(inline="always", cache=True)
def _reduced_row(rlo, rhi, i, j, by, bz, lo, ny, nz):
    """Box row (i, j) of a reduction: the reached k-range [k0, k1) (``_splat_rows``'),
    the flat offset of its k = 0 in the grid (ny, nz its last two sizes) and in a box
    buffer of by x bz rows, unsigned."""
    k0 = np.uint64(min(rlo[i, j], bz))
    k1 = np.uint64(max(min(rhi[i, j], bz), k0))
    return (k0, k1, np.uint64(((lo[0] + i) * ny + lo[1] + j) * nz + lo[2]),
            np.uint64((i * by + j) * bz))


# The reductions below write each row in three loops: zeros before and after the reached
# range [k0, k1), and the reached entries without a branch an entry (the weighted mean
# selected where the weight is above 1e-9, else 0; numpy's error model: no zero-divisor
# check, whose result the selection drops). Through flat views at unsigned offsets. The
# same values as the loop with a branch an entry over 3-d indices (before 2026-12-24), which
# LLVM made no vector loop of: at R = 80, 0.034-0.035 against 0.039 ms a face grid, and
# 0.024-0.030 against 0.068 for the cells (this AVX2 EPYC, in one process).
@njit(parallel=True, cache=True, error_model="numpy")
def _reduce_interleaved(buf, out, valid, lo, rlo, rhi):
    """Face velocities (weighted means) and masks from an interleaved box buffer; where
    ``_splat_rows`` says no particle reached, the zeros without reading the buffer.
    ``valid`` None: the reached faces' velocities alone (no mask, nothing written where
    no particle reached), for a caller that reads neither before it rewrites them."""
    bx, by, bz = buf.shape[0], buf.shape[1], buf.shape[2]
    ny, nz = out.shape[1], out.shape[2]
    of, bf = out.reshape(-1), buf.reshape(-1)
    two, one = np.uint64(2), np.uint64(1)
    if valid is None:  # (numba prunes the branch the argument's type rules out)
        for i in prange(bx):
            for j in range(by):
                k0, k1, orow, brow = _reduced_row(rlo, rhi, i, j, by, bz, lo, ny, nz)
                brow *= two
                for k in range(k0, k1):
                    ww = bf[brow + two * k]
                    of[orow + k] = bf[brow + two * k + one] / ww if ww > 1e-9 else 0.0
                    bf[brow + two * k] = 0.0
                    bf[brow + two * k + one] = 0.0
        return
    vf = valid.reshape(-1)
    for i in prange(bx):
        for j in range(by):
            k0, k1, orow, brow = _reduced_row(rlo, rhi, i, j, by, bz, lo, ny, nz)
            brow *= two
            for k in range(np.uint64(0), k0):  # (the buffer is zero here: ww = 0)
                of[orow + k] = 0.0
                vf[orow + k] = 0
            for k in range(k0, k1):
                ww = bf[brow + two * k]
                has = ww > 1e-9
                of[orow + k] = bf[brow + two * k + one] / ww if has else 0.0
                vf[orow + k] = has
                bf[brow + two * k] = 0.0
                bf[brow + two * k + one] = 0.0
            for k in range(k1, np.uint64(bz)):
                of[orow + k] = 0.0
                vf[orow + k] = 0


@njit(parallel=True, cache=True)
def _copy_cells(dens, cnt, out_dens, out_cnt, lo, rlo, rhi):
    """The volume fractions and each cell's particle count out of the box buffers
    (zeroing them); where ``_splat_rows`` says no particle reached, zeros without reading
    the buffers."""
    bx, by, bz = dens.shape
    ny, nz = out_dens.shape[1], out_dens.shape[2]
    df, cf, odf, ocf = dens.reshape(-1), cnt.reshape(-1), out_dens.reshape(-1), out_cnt.reshape(-1)
    for i in prange(bx):
        for j in range(by):
            k0, k1, orow, brow = _reduced_row(rlo, rhi, i, j, by, bz, lo, ny, nz)
            for k in range(np.uint64(0), k0):  # (no particle in this cell or beside it)
                odf[orow + k] = 0.0
                ocf[orow + k] = 0
            for k in range(k0, k1):
                odf[orow + k] = df[brow + k]
                ocf[orow + k] = cf[brow + k]
                df[brow + k] = 0.0
                cf[brow + k] = 0
            for k in range(k1, np.uint64(bz)):
                odf[orow + k] = 0.0
                ocf[orow + k] = 0


_NO_ORDER = np.zeros(0, np.int32)  # (p2g_sorted: the order the splat does not read)


class SplatBuffers:
    """The box buffers of ``p2g_ordered``, kept from step to step. The reduction leaves
    every entry zero (it zeroes what it reads, and the splat wrote nothing else), so
    each buffer is the leading part of a flat zeroed store, viewed in the box's shape:
    a box of another shape (the liquid's box changes on about a third of the steps) needs
    new zeroed memory only when it is larger than any before."""

    def __init__(self):
        self.shape, self.arrays = None, None
        self._store = [np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0),
                       np.zeros(0, np.int32)]

    def _view(self, at, shape):
        size = int(np.prod(shape))
        if self._store[at].shape[0] < size:  # (a little room to grow into)
            self._store[at] = np.zeros(size + size // 4, self._store[at].dtype)
        return self._store[at][:size].reshape(shape)

    def get(self, bx, by, bz):
        if self.shape != (bx, by, bz):
            self.shape = (bx, by, bz)
            self.arrays = tuple(self._view(at, shape) for at, shape in enumerate((
                (bx + 1, by, bz, 2), (bx, by + 1, bz, 2), (bx, by, bz + 1, 2), (bx, by, bz),
                (bx, by, bz))))
        return self.arrays


def _p2g_cuts(pos, vel, order, cuts, dx, shape, lo, hi, out, pmass, buffers):
    """Splat through ``order`` (None: storage order) in the chunks ``cuts``
    (``_splat_ordered``), then the fields out of the buffers."""
    bx, by, bz = (int(x) for x in hi - lo)
    bu, bv, bw, dens, cnt = (buffers or SplatBuffers()).get(bx, by, bz)
    _splat_ordered(pos, vel, _NO_ORDER if order is None else order, 1.0 / dx,
                   np.asarray(shape, np.int64), lo, hi - lo, np.asarray(cuts, np.int64),
                   bu.reshape(-1), bv.reshape(-1), bw.reshape(-1), dens.reshape(-1),
                   cnt.reshape(-1), pmass, order is None, numba.get_num_threads())
    u, v, w, valid_u, valid_v, valid_w, density, count = out
    rlo = np.empty((bx + 1, by + 1), np.int64)
    rhi = np.empty((bx + 1, by + 1), np.int64)
    _splat_rows(cnt.reshape(-1), hi - lo, rlo, rhi)
    _reduce_interleaved(bu, u, valid_u, lo, rlo, rhi)
    _reduce_interleaved(bv, v, valid_v, lo, rlo, rhi)
    _reduce_interleaved(bw, w, valid_w, lo, rlo, rhi)
    _copy_cells(dens, cnt, density, count, lo, rlo, rhi)


def p2g_ordered(pos, vel, start, order, dx, shape, lo, hi, out, pmass=0.125, buffers=None,
                edges=None):
    """``p2g`` through a cell order (``cell_order``): the same fields (the sums taken in
    cell order), one set of box buffers splatted slab-chunk by slab-chunk in two colours,
    each face's weight and weighted velocity side by side in memory. ``buffers``
    (a SplatBuffers) keeps them for the next call. ``order`` None: the particles are
    already in cell order (``p2g_sorted``), read with no index array between. ``start``
    must be the order of these particles' own cells (``cell_keys`` of ``pos``): the
    colouring's chunks are cut along it, at ``edges`` (``slab_chunks``; None: 8 a
    thread, of >= 2 slabs). ``out`` as ``p2g``'s, or with None for the three face masks:
    then only the faces some particle reaches are written, and no mask
    (``_reduce_interleaved``)."""
    lo = np.asarray(lo, np.int64)
    hi = np.asarray(hi, np.int64)
    if np.any(hi <= lo):
        return
    if edges is None:
        edges = slab_chunks(start, hi - lo, 8 * numba.get_num_threads())
    _p2g_cuts(pos, vel, order, chunk_cuts(start, edges, hi - lo), dx, shape, lo, hi, out,
              pmass, buffers)


def p2g_sorted(pos, vel, start, dx, shape, lo, hi, out, pmass=0.125, buffers=None,
               edges=None):
    """``p2g`` for particles already in cell order (gathered through ``cell_order``)."""
    p2g_ordered(pos, vel, start, None, dx, shape, lo, hi, out, pmass, buffers, edges)


def p2g_chunks(pos, vel, key, cuts, dx, shape, lo, hi, out, pmass=0.125, buffers=None,
               slabs=None):
    """``p2g`` with no sort: the particles in storage order, in the index ranges ``cuts``
    (``chunk_cuts`` of the last cell order they were gathered into), when those ranges
    still write apart in two colours (``chunks_apart`` on their cells now, ``key``).
    Returns False, writing nothing, where they do not (or where the ranges do not cover
    the particles): the caller sorts them again. ``slabs``: the ranges' x-slabs now, where
    the caller has them (``chunks_apart``). The same fields as ``p2g_sorted`` but
    for the order of the sums (storage order, which the particles' moves since the sort
    have taken a little away from cell order)."""
    lo = np.asarray(lo, np.int64)
    hi = np.asarray(hi, np.int64)
    if np.any(hi <= lo):
        return True
    if cuts.shape[0] < 2 or cuts[0] != 0 or cuts[-1] != pos.shape[0]:
        return False
    if not chunks_apart(key, cuts, lo, slabs):
        return False
    _p2g_cuts(pos, vel, None, cuts, dx, shape, lo, hi, out, pmass, buffers)
    return True

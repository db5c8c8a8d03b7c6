"""The fast path's kernels (sim.kernels=fast) against the previous ones they replace
(sim.kernels=reference): the same fields, and the same frames within round-off."""

import numba
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from neuroflip.pipeline.config import build_simulation, compose
from neuroflip.sim import boundary, levelset, particles, transfer


def _box(rng, shape):
    lo = np.array([rng.integers(0, 3) for _ in range(3)], np.int64)
    hi = np.array(shape, np.int64) - np.array([rng.integers(0, 3) for _ in range(3)])
    return lo, hi


@pytest.mark.parametrize("trial", range(12))
def test_level_set_fast_equals_reference(trial, monkeypatch):
    """Band-limited, locking, pipelined sweeps give the reference's distances exactly,
    for any thread count (the dependency graph of every sweep is kept)."""
    monkeypatch.setattr(levelset, "SERIAL_SWEEP_CELLS", 0 if trial % 4 else 10 ** 9)
    rng = np.random.default_rng(trial)
    shape = tuple(int(x) for x in rng.integers(3, 26, 3))
    ind = rng.normal(size=shape) * rng.uniform(0.3, 3) + rng.uniform(-1, 1)
    if trial % 2:  # smooth surfaces, like a liquid's
        ind = gaussian_filter(ind, 2) * 5
    lo, hi = _box(rng, shape)
    band = float(rng.choice([2.0, 3.5, 5.0]))
    thin = trial % 3 == 0
    ref = levelset.signed_distance(ind, lo, hi, band, thin)
    sl = tuple(slice(a, b) for a, b in zip(lo, hi))
    for threads in (1, 2, 3):
        phi = np.full(shape, band)
        levelset.signed_distance_box(np.ascontiguousarray(ind[sl]), lo, band, thin, phi,
                                     threads=threads)
        np.testing.assert_array_equal(phi, ref)


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 4, 3), (5, 2, 7), (9, 11, 6)])
def test_the_seeds_write_every_cell_of_the_padded_distances(shape):
    """``_seed_box`` fills its padded distance buffer itself (seeds, band elsewhere and on
    the padding): one holding NaN comes out as one filled with band beforehand."""
    rng = np.random.default_rng(sum(shape))
    ind = np.ascontiguousarray(gaussian_filter(rng.normal(size=shape), 1) * 4)
    out = []
    for fill in (np.nan, 5.0):
        dist = np.full(tuple(n + 2 for n in shape), fill)
        state = np.empty(shape, np.uint8)
        far = np.empty(shape, np.int32)
        levelset._seed_box(ind, 5.0, True, dist, state, far)
        out.append((dist, state, far))
    assert np.isfinite(out[0][0]).all()
    for a, b in zip(*out):
        np.testing.assert_array_equal(a, b)


def _particles(rng, n, shape, dx):
    pos = rng.random((n, 3)) * np.array(shape) * dx
    pos[: n // 20] = np.clip(pos[: n // 20], 0, 0.3 * dx)  # some at the walls (clamped weights)
    return pos, rng.standard_normal((n, 3))


def _outputs(shape):
    nx, ny, nz = shape
    return [np.zeros((nx + 1, ny, nz)), np.zeros((nx, ny + 1, nz)), np.zeros((nx, ny, nz + 1)),
            np.zeros((nx + 1, ny, nz), np.uint8), np.zeros((nx, ny + 1, nz), np.uint8),
            np.zeros((nx, ny, nz + 1), np.uint8), np.zeros(shape), np.zeros(shape, np.int32)]


def test_sorted_coloured_p2g_equals_reference():
    rng = np.random.default_rng(3)
    shape, dx = (23, 9, 11), 0.05
    pos, vel = _particles(rng, 6000, shape, dx)
    pos[:, 0] *= 0.6  # particles in part of the box only, unevenly
    lo, hi = np.array([0, 0, 0], np.int64), np.array(shape, np.int64)
    ref, new = _outputs(shape), _outputs(shape)
    transfer.p2g_serial(pos, vel, dx, shape, lo, hi, ref)
    key = np.empty(len(pos), np.int64)
    transfer.cell_keys(pos, dx, np.array(shape, np.int64), key)
    start, order = transfer.cell_order(key, lo, hi)
    assert start[-1] == len(pos) and sorted(order) == list(range(len(pos)))
    transfer.p2g_ordered(pos, vel, start, order, dx, shape, lo, hi, new)
    for a, b in zip(ref, new):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    # the same through a physical sort (the arrays gathered into cell order)
    ps, vs = np.empty_like(pos), np.empty_like(vel)
    transfer.gather_rows(pos, order, ps)
    transfer.gather_rows(vel, order, vs)
    key2 = np.empty(len(pos), np.int64)
    transfer.cell_keys(ps, dx, np.array(shape, np.int64), key2)
    start2, order2 = transfer.cell_order(key2, lo, hi)
    np.testing.assert_array_equal(start2, start)
    np.testing.assert_array_equal(order2, np.arange(len(pos)))
    again = _outputs(shape)
    transfer.p2g_sorted(ps, vs, start2, dx, shape, lo, hi, again)
    for a, b in zip(ref, again):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_sparse_reduction_writes_every_face_of_the_box_and_leaves_the_buffers_zero():
    """The reductions skip the buffer rows no particle reached (``_splat_rows``): with
    particles in a few blobs of a box smaller than the grid, some in its last cells, at
    the walls, every field over the box is the reference's (the grids start full of
    stale values), and the kept buffers are all zero again for the next splat."""
    rng = np.random.default_rng(11)
    shape, dx = (26, 14, 12), 0.05
    lo, hi = np.array([1, 0, 2], np.int64), np.array([25, 14, 12], np.int64)
    blobs = []
    for centre, n in (((3.5, 2.0, 3.0), 900), ((20.0, 11.0, 9.0), 700), ((24.9, 13.9, 11.9), 300),
                      ((12.0, 0.2, 6.0), 400)):
        b = np.asarray(centre) + rng.normal(scale=1.2, size=(n, 3))
        # (a cell's margin inside the box's inner sides, which a splat must not cross;
        # up to the walls where the box reaches them)
        blobs.append(np.clip(b, [lo[0] + 1, 0, lo[2] + 1], [hi[0] - 1, 14 - 1e-3, 12 - 1e-3]) * dx)
    pos = np.concatenate(blobs)
    vel = rng.standard_normal(pos.shape)
    key = np.empty(len(pos), np.int64)
    transfer.cell_keys(pos, dx, np.array(shape, np.int64), key)
    start, order = transfer.cell_order(key, lo, hi)
    bshape = hi - lo
    rlo = np.empty((bshape[0] + 1, bshape[1] + 1), np.int64)
    rhi = np.empty_like(rlo)
    transfer._splat_rows(np.diff(start).astype(np.int32), bshape, rlo, rhi)
    assert 0.2 < np.mean(rhi <= rlo) < 0.95  # (rows are skipped, not all of them)
    ref = _outputs(shape)
    transfer.p2g_serial(pos, vel, dx, shape, lo, hi, ref)
    bufs = transfer.SplatBuffers()
    for _ in range(2):  # (the second call splats into the buffers the first one left)
        new = [np.full_like(a, 7) for a in _outputs(shape)]
        transfer.p2g_ordered(pos, vel, start, order, dx, shape, lo, hi, new, buffers=bufs)
        for a, b in zip(ref, new):  # (the box's faces: ref is zero beyond them, new stale)
            e = [int(a.shape[d] > shape[d]) for d in range(3)]
            sl = tuple(slice(int(l), int(h) + x) for l, h, x in zip(lo, hi, e))
            np.testing.assert_allclose(b[sl], a[sl], rtol=0, atol=1e-12)
        assert all(not np.any(x) for x in bufs.arrays)


def _sorted_particles(rng, n, shape, dx, lo, hi):
    """Particles gathered into cell order, their keys and starts."""
    pos, vel = _particles(rng, n, shape, dx)
    key = np.empty(n, np.int64)
    transfer.cell_keys(pos, dx, np.array(shape, np.int64), key)
    start, order = transfer.cell_order(key, lo, hi)
    pos, vel = pos[order].copy(), vel[order].copy()
    transfer.cell_keys(pos, dx, np.array(shape, np.int64), key)
    return pos, vel, key, start


def test_the_kept_pressure_grid_is_the_last_solve_on_the_grid():
    """``p_prev`` is rewritten in place every step (zeroed at the last system's cells, then
    the scatter; rescaled at those cells alone): after each step it is the solve's
    pressure on a zero grid, and a kept system's crop of it does not change."""
    cfg = compose("simulate", ["scene=dam_break", "resolution=16", "frames=8"])
    sim = build_simulation(cfg, capture={"p_prev"})
    kept = []

    def check(system, result, k):
        np.testing.assert_array_equal(sim.p_prev, system.to_grid(result.p))
        kept.append((system.extras["p_prev"], system.extras["p_prev"].copy()))

    for _ in range(8):
        sim.advance_frame(on_step=check)
    assert len(kept) >= 8 and np.abs(kept[-1][1]).max() > 0
    for crop, copy in kept:
        np.testing.assert_array_equal(crop, copy)


def test_the_kept_buffers_serve_boxes_of_every_shape():
    """One ``SplatBuffers`` for a run of boxes of other shapes (growing, shrinking, along
    each axis): each splat gives the reference's fields, and the store it views stays
    zero, so that a box of another shape needs no new memory unless it is larger."""
    rng = np.random.default_rng(12)
    shape, dx = (24, 14, 12), 0.05
    bufs = transfer.SplatBuffers()
    stores = []
    for lo, hi in (((2, 0, 1), (20, 9, 11)), ((2, 0, 1), (20, 12, 11)), ((4, 0, 0), (16, 6, 12)),
                   ((0, 0, 0), (24, 14, 12)), ((3, 1, 2), (21, 10, 9)), ((0, 0, 0), (24, 14, 12))):
        lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
        pos = (lo + 1 + rng.random((3000, 3)) * (hi - lo - 2)) * dx  # (a cell inside the box)
        pos = np.minimum(pos, np.array(shape) * dx - 1e-9)
        vel = rng.standard_normal(pos.shape)
        key = np.empty(len(pos), np.int64)
        transfer.cell_keys(pos, dx, np.array(shape, np.int64), key)
        start, order = transfer.cell_order(key, lo, hi)
        ref = _outputs(shape)
        transfer.p2g_serial(pos, vel, dx, shape, lo, hi, ref)
        new = _outputs(shape)
        transfer.p2g_ordered(pos, vel, start, order, dx, shape, lo, hi, new, buffers=bufs)
        for a, b in zip(ref, new):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
        assert all(not np.any(x) for x in bufs._store)
        stores.append([x.ctypes.data for x in bufs._store])
    assert stores[-1] == stores[3]  # (the largest box came before: the same memory)


def test_unsorted_p2g_in_the_last_sorts_chunks_equals_reference():
    """Between sorts the fast path splats the particles in storage order, in the index
    ranges of the last sort's chunks (``p2g_chunks``): after the particles have moved a
    little, the fields are the reference's, and the kept buffers are zero again."""
    rng = np.random.default_rng(5)
    shape, dx = (40, 9, 11), 0.05
    lo, hi = np.array([0, 0, 0], np.int64), np.array(shape, np.int64)
    pos, vel, key, start = _sorted_particles(rng, 8000, shape, dx, lo, hi)
    edges = transfer.slab_chunks(start, hi - lo, 16, width=4)
    assert len(edges) > 5 and np.all(np.diff(edges) >= 4)
    cuts = transfer.chunk_cuts(start, edges, hi - lo)
    assert cuts[0] == 0 and cuts[-1] == len(pos)
    # every particle moves up to a third of a cell: the storage order is no longer the
    # cell order, the chunks still write apart
    pos = np.clip(pos + rng.uniform(-dx / 3, dx / 3, pos.shape), 0, np.array(shape) * dx - 1e-9)
    key2 = np.empty_like(key)
    transfer.cell_keys(pos, dx, np.array(shape, np.int64), key2)
    assert not np.all(np.diff(key2) >= 0)
    ref = _outputs(shape)
    transfer.p2g_serial(pos, vel, dx, shape, lo, hi, ref)
    bufs = transfer.SplatBuffers()
    for _ in range(2):
        new = [np.full_like(a, 7) for a in _outputs(shape)]
        assert transfer.p2g_chunks(pos, vel, key2, cuts, dx, shape, lo, hi, new, buffers=bufs)
        for a, b in zip(ref, new):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
        assert all(not np.any(x) for x in bufs.arrays)
    # one particle of the first chunk taken into the third one's slabs: the two even
    # chunks would write one place, so nothing is written and the caller sorts again
    far = pos.copy()
    far[0, 0] = (edges[2] + 0.5) * dx
    transfer.cell_keys(far, dx, np.array(shape, np.int64), key2)
    new = [np.full_like(a, 7) for a in _outputs(shape)]
    assert not transfer.p2g_chunks(far, vel, key2, cuts, dx, shape, lo, hi, new, buffers=bufs)
    assert all(np.all(a == 7) for a in new)
    # ranges that do not cover the particles (some were removed since the sort)
    assert not transfer.p2g_chunks(pos[1:], vel[1:], key2[1:], cuts, dx, shape, lo, hi, new,
                                   buffers=bufs)


def test_p2g_without_masks_writes_the_reached_faces_as_the_reference():
    """With no face masks in ``out`` (the fast path where no stage reads them, or a face
    no particle reached, before the extrapolation rewrites both), P2G writes each face its
    particles reach with the reference's value, leaves the faces beyond them as they were,
    the cells' fields everywhere, and zeroes its buffers."""
    rng = np.random.default_rng(8)
    shape, dx = (30, 12, 14), 0.05
    lo, hi = np.array([0, 0, 0], np.int64), np.array(shape, np.int64)
    pos, vel = _particles(rng, 6000, shape, dx)
    keep = (pos[:, 1] < 5 * dx) & (pos[:, 2] < 9 * dx)  # (a corner of the box stays empty)
    key = np.empty(int(keep.sum()), np.int64)
    transfer.cell_keys(pos[keep], dx, hi, key)
    start, order = transfer.cell_order(key, lo, hi)
    pos, vel = pos[keep][order].copy(), vel[keep][order].copy()
    ref = _outputs(shape)
    transfer.p2g_serial(pos, vel, dx, shape, lo, hi, ref)
    bufs = transfer.SplatBuffers()
    new = [np.full_like(a, 7) for a in _outputs(shape)]
    out = (*new[:3], None, None, None, *new[6:])
    transfer.p2g_sorted(pos, vel, start, dx, shape, lo, hi, out, buffers=bufs)
    for a in range(3):
        u, want, mask = new[a], ref[a], ref[3 + a]
        np.testing.assert_allclose(u[mask == 1], want[mask == 1], rtol=0, atol=1e-12)
        untouched = u == 7
        assert untouched.any() and not np.any(mask[untouched]) and not np.any(want[untouched])
        written = ~untouched
        np.testing.assert_allclose(u[written], want[written], rtol=0, atol=1e-12)
        assert np.all(new[3 + a] == 7)  # (no mask written)
    for a, b in zip(ref[6:], new[6:]):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    assert all(not np.any(x) for x in bufs.arrays)


@pytest.mark.parametrize("gap,apart", [(2, False), (3, True)])
def test_chunks_of_one_colour_write_apart_three_slabs_away(gap, apart):
    """A particle of x-slab i writes slabs i - 1 .. i + 1 of the box buffers: chunks 0 and
    2 (one colour) write apart when their particles lie three slabs apart, not two; the
    odd chunk between may touch both."""
    slabs = [(1, 4), (5, 6), (4 + gap, 9)]  # (the particles' slabs of chunks 0, 1, 2)
    key, cuts = [], [0]
    for a, b in slabs:
        key += [int(i) << 42 for i in (a, b)]
        cuts.append(len(key))
    key, cuts = np.array(key, np.int64), np.array(cuts, np.int64)
    assert transfer.chunks_apart(key, cuts, np.zeros(3, np.int64)) == apart
    # and the box's offset is taken off the keys
    assert transfer.chunks_apart(key + (np.int64(3) << 42), cuts, np.array([3, 0, 0])) == apart


def test_each_colours_chunks_split_into_runs_of_about_equal_particles():
    """P2G's threads take runs of a colour's chunks by particle count (``_colour_runs``):
    every chunk of the colour once, in order, and no run more than one chunk above an
    equal share (a static schedule over the chunks gave one thread 4 of 7)."""
    rng = np.random.default_rng(4)
    for trial in range(200):
        nch = int(rng.integers(1, 30))
        sizes = rng.integers(0, 20000, nch) if trial % 3 else rng.integers(9000, 15000, nch)
        cuts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        for colour in (0, 1):
            ch = sizes[colour::2]
            for T in (1, 2, 3, 4, 8):
                runs = transfer._colour_runs(cuts, colour, T)
                assert runs[0] == 0 and runs[-1] == len(ch) and np.all(np.diff(runs) >= 0)
                per = [int(ch[runs[t]:runs[t + 1]].sum()) for t in range(T)]
                biggest = int(ch.max()) if len(ch) else 0
                assert max(per) <= ch.sum() / T + biggest, (sizes, colour, T, runs)
    sizes = [14029, 13803, 11689, 11923, 10220, 10753, 12660]  # a dam break's colour 0
    chunks = np.zeros(2 * len(sizes) - 1, np.int64)
    chunks[0::2] = sizes  # (colour 1's chunks empty)
    cuts = np.concatenate([[0], np.cumsum(chunks)]).astype(np.int64)
    runs = transfer._colour_runs(cuts, 0, 2)
    assert runs.tolist() == [0, 3, 7]  # 39.5k and 45.6k particles, not 51.4k and 33.6k


def test_a_particle_writes_its_slab_and_the_ones_beside_it_only():
    """The footprint ``chunks_apart`` assumes: a particle anywhere in x-slab i writes
    box-buffer slabs i - 1 .. i + 1 only (the walls' clamped ones included)."""
    rng = np.random.default_rng(9)
    shape, dx = (12, 5, 6), 0.1
    lo, hi = np.zeros(3, np.int64), np.array(shape, np.int64)
    bufs = transfer.SplatBuffers()
    for x in [0.0, 0.02, 0.5, 0.98, 5.01, 5.5, 5.99, 11.0, 11.5, 12 - 1e-9]:
        p = np.array([[x * dx, rng.uniform(0, 5 * dx), rng.uniform(0, 6 * dx)]])
        v = np.ones((1, 3))
        key = np.empty(1, np.int64)
        transfer.cell_keys(p, dx, np.array(shape, np.int64), key)
        i = int(key[0] >> 42)
        bu, bv, bw, dens, cnt = bufs.get(*shape)
        transfer._splat_ordered(p, v, transfer._NO_ORDER, 1 / dx, np.array(shape, np.int64),
                                lo, hi, np.array([0, 1], np.int64), bu.reshape(-1),
                                bv.reshape(-1), bw.reshape(-1), dens.reshape(-1),
                                cnt.reshape(-1), 0.125, True, 1)
        for b in (bu, bv, bw, dens, cnt):
            hit = np.nonzero(b.reshape(b.shape[0], -1).any(axis=1))[0]
            assert hit.min() >= i - 1 and hit.max() <= i + 1, (x, i, hit)
            b[...] = 0


def test_slab_chunks_are_two_slabs_wide():
    for bx in (1, 2, 3, 5, 17, 40):
        start = np.concatenate([[0], np.cumsum(np.random.default_rng(bx).integers(0, 50, bx * 6))])
        edges = transfer.slab_chunks(start, np.array([bx, 2, 3]), 16)
        assert edges[0] == 0 and edges[-1] == bx
        if len(edges) > 2:
            assert np.all(np.diff(edges) >= 2)


def _flow(rng, n, shape, dx):
    """Particles, face velocities before and after (u_old, u), the extent and an open
    side (x+: particles may leave through it), for the G2P + advection tests."""
    pos, vel = _particles(rng, n, shape, dx)
    nx, ny, nz = shape
    u = [rng.standard_normal(s) for s in ((nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1))]
    u_old = [a + 0.1 * rng.standard_normal(a.shape) for a in u]
    return pos, vel, u, u_old, np.array(shape) * dx, np.array([0, 1, 0, 0, 0, 0], np.uint8)


def test_fused_g2p_advect_equals_g2p_then_advect():
    rng = np.random.default_rng(5)
    shape, dx, dt = (10, 8, 6), 0.1, 0.02
    pos, vel, u, u_old, extent, open_mask = _flow(rng, 3000, shape, dx)
    p1, v1 = pos.copy(), vel.copy()
    transfer.g2p(p1, v1, *u, *[a - b for a, b in zip(u, u_old)], dx, 0.95)
    gone1 = np.zeros(len(pos), np.bool_)
    particles.advect(p1, *u, dx, dt, extent, open_mask, gone1)
    p3, v3 = pos.copy(), vel.copy()
    gone3 = np.zeros(len(pos), np.bool_)
    key = np.empty(len(pos), np.int64)
    T = numba.get_num_threads()
    bounds = np.empty((T, 2, 3))
    particles.g2p_advect(p3, v3, *u, *u_old, dx, dt, 0.95, extent, open_mask, gone3, key,
                         np.array(shape, np.int64), bounds)
    np.testing.assert_allclose(v3, v1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(p3, p1, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(gone3, gone1)
    assert gone1.any()
    want = np.empty_like(key)
    transfer.cell_keys(p3, dx, np.array(shape, np.int64), want)
    np.testing.assert_array_equal(key, want)
    np.testing.assert_allclose(bounds[:, 0].min(0), p3.min(0))
    np.testing.assert_allclose(bounds[:, 1].max(0), p3.max(0))


def test_pieces_taken_from_a_counter_give_the_same_bits():
    """``sched``: the fused G2P + advection cut into any number of pieces, taken by any
    number of workers, gives the same particles, cells and bounds to the bit; and the
    counter hands out every piece exactly once when the threads race for it."""
    from neuroflip.sim.sched import fetch_add

    @numba.njit(parallel=True)
    def take_all(pieces, workers, seen):
        taken = np.zeros(1, np.int64)
        for _ in numba.prange(workers):
            while True:
                q = fetch_add(taken, 0, 1)
                if q >= pieces:
                    break
                seen[q] += 1

    seen = np.zeros(100_000, np.int64)
    take_all(seen.shape[0], 2, seen)
    assert np.all(seen == 1)
    rng = np.random.default_rng(7)
    shape, dx, dt = (12, 9, 7), 0.1, 0.02
    pos, vel, u, u_old, extent, open_mask = _flow(rng, 5000, shape, dx)
    n = len(pos)
    runs = []
    for pieces, workers in ((1, 0), (2, 2), (16, 2), (37, 3), (16, 16)):
        p, v = pos.copy(), vel.copy()
        gone, key, bounds = np.zeros(n, np.bool_), np.empty(n, np.int64), np.empty((pieces, 2, 3))
        particles.g2p_advect(p, v, *u, *u_old, dx, dt, 0.95, extent, open_mask, gone, key,
                             np.array(shape, np.int64), bounds, None, None, None, 0, workers)
        runs.append((p, v, gone, key, bounds[:, 0].min(0), bounds[:, 1].max(0)))
    for run in runs[1:]:
        for a, b in zip(runs[0], run):
            np.testing.assert_array_equal(b, a)


def test_g2p_pieces_along_the_chunks_give_their_slabs():
    """The fused G2P + advection in pieces cut along P2G's chunks (``cuts``) gives the same
    particles as equal pieces, and its bounds per piece give each chunk's first and last
    x-slab of its particles' new cells (``chunk_slabs_from_bounds``): what the next
    step's check reads instead of a pass over the keys."""
    rng = np.random.default_rng(17)
    shape, dx, dt = (30, 9, 7), 0.1, 0.05
    pos, vel, u, u_old, extent, _ = _flow(rng, 6000, shape, dx)
    open_mask = np.zeros(6, np.uint8)  # (closed: every particle stays)
    lo, hi = np.zeros(3, np.int64), np.array(shape, np.int64)
    key = np.empty(len(pos), np.int64)
    transfer.cell_keys(pos, dx, hi, key)
    start, order = transfer.cell_order(key, lo, hi)
    pos, vel = pos[order].copy(), vel[order].copy()
    chunks = transfer.chunk_cuts(start, transfer.slab_chunks(start, hi - lo, 8, width=4), hi - lo)
    per = 3
    cuts = transfer.split_chunks(chunks, per)
    assert cuts[0] == 0 and cuts[-1] == len(pos) and np.all(np.diff(cuts) >= 0)
    runs = []
    for c in (particles.EQUAL_PIECES, cuts):
        p, v, n = pos.copy(), vel.copy(), len(pos)
        gone, k = np.zeros(n, np.bool_), np.empty(n, np.int64)
        bounds = np.empty((max(len(c) - 1, 4), 2, 3))
        particles.g2p_advect(p, v, *u, *u_old, dx, dt, 0.95, extent, open_mask, gone, k,
                             hi, bounds, threads=2, cuts=c)
        runs.append((p, v, gone, k, bounds))
    for a, b in zip(runs[0][:4], runs[1][:4]):
        np.testing.assert_array_equal(b, a)
    p, _, gone, k, bounds = runs[1]
    assert not gone.any()  # (no particle left: every one is in its chunk's bounds)
    want = np.empty((len(chunks) - 1, 2), np.int64)
    transfer._chunk_slabs(k, chunks, np.int64(0), want)
    got = transfer.chunk_slabs_from_bounds(bounds, per, dx, shape[0], lo)
    np.testing.assert_array_equal(got, want)
    assert transfer.chunks_apart(k, chunks, lo) == transfer.chunks_apart(k, chunks, lo, got)


def test_g2p_advect_takes_the_displacement_in_its_pass():
    """With the position correction's displacement, the fused pass gives G2P + advection
    and then the displacement's move on either path (sim.volume_path: its value where
    the particle stood, ``advect`` through it with dt = 1, or through the velocity plus
    it over dt at the midpoint), within the round-off of its fused multiply-adds, and the
    cells and bounds of the final positions."""
    rng = np.random.default_rng(6)
    shape, dx, dt = (10, 8, 6), 0.1, 0.02
    pos, vel = _particles(rng, 3000, shape, dx)
    fs = ((11, 8, 6), (10, 9, 6), (10, 8, 7))
    u = [rng.standard_normal(s) for s in fs]
    u_old = [a + 0.1 * rng.standard_normal(a.shape) for a in u]
    disp = [0.3 * dx * rng.standard_normal(s) for s in fs]
    extent = np.array(shape) * dx
    open_mask = np.array([0, 1, 0, 0, 0, 0], np.uint8)
    T = numba.get_num_threads()
    n = len(pos)
    runs = []
    for d in ((), (*disp, particles.PATHS["rk2"]), (*disp, particles.PATHS["start"])):
        p, v = pos.copy(), vel.copy()
        gone, key, bounds = np.zeros(n, np.bool_), np.empty(n, np.int64), np.empty((T, 2, 3))
        particles.g2p_advect(p, v, *u, *u_old, dx, dt, 0.95, extent, open_mask, gone, key,
                             np.array(shape, np.int64), bounds, *d)
        runs.append((p, v, gone, key, bounds))
    (p1, v1, gone1, _, _), (p2, v2, gone2, key2, bounds2), (p3, v3, gone3, key3, _) = runs
    # sim.volume_path=start: the displacement where the particle stood, then the moves
    np.testing.assert_array_equal(v3, v1)
    d0 = np.empty_like(pos)
    particles.displacement_at(pos, *disp, dx, d0)
    want3, gone_s = p1.copy(), gone1.copy()
    particles.displace(want3, d0, dx, extent, open_mask, gone_s)
    np.testing.assert_allclose(p3, want3, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(gone3, gone_s)
    assert not np.array_equal(p3, p2)
    cells = np.empty_like(key3)
    transfer.cell_keys(p3, dx, np.array(shape, np.int64), cells)
    np.testing.assert_array_equal(key3, cells)
    # sim.volume_path=rk2: advect's RK2 path through it from the moved position
    np.testing.assert_array_equal(v2, v1)  # the displacement moves, it does not accelerate
    stay = ~gone1
    gone_d = np.zeros(int(stay.sum()), np.bool_)
    want = p1[stay].copy()
    particles.advect(want, *disp, dx, 1.0, extent, open_mask, gone_d)
    np.testing.assert_allclose(p2[stay], want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(gone2[stay], gone_d)
    assert gone1.any() and np.all(gone2[gone1]) and not np.array_equal(p2, p1)
    cells = np.empty_like(key2)
    transfer.cell_keys(p2, dx, np.array(shape, np.int64), cells)
    np.testing.assert_array_equal(key2, cells)
    np.testing.assert_array_equal(bounds2[:, 1].max(0), p2.max(0))
    # sim.volume_path=mid: u + d / dt read by the velocity's RK2 midpoint sample, which is
    # ``advect`` with that sum as its midpoint's grids (its first sample, G2P's weights
    # against nested lerps: round-off apart)
    mid = [a + d / dt for a, d in zip(u, disp)]
    p4, v4 = pos.copy(), vel.copy()
    gone4, key4, bounds4 = np.zeros(n, np.bool_), np.empty(n, np.int64), np.empty((T, 2, 3))
    particles.g2p_advect(p4, v4, *u, *u_old, dx, dt, 0.95, extent, open_mask, gone4, key4,
                         np.array(shape, np.int64), bounds4, *mid, particles.PATHS["mid"])
    np.testing.assert_array_equal(v4, v1)
    want4, gone_m = pos.copy(), np.zeros(n, np.bool_)
    particles.advect(want4, *u, dx, dt, extent, open_mask, gone_m, *mid)
    np.testing.assert_allclose(p4, want4, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(gone4, gone_m)
    assert not np.allclose(p4, p1, rtol=0, atol=1e-6) and not np.allclose(p4, p3, rtol=0,
                                                                          atol=1e-6)
    transfer.cell_keys(p4, dx, np.array(shape, np.int64), cells)
    np.testing.assert_array_equal(key4, cells)
    np.testing.assert_array_equal(bounds4[:, 1].max(0), p4.max(0))


@pytest.mark.parametrize("scene", ["dam_obstacles", "flood_city"])
def test_gradient_over_fluid_cells_is_the_box_loops(scene):
    """The projection visits the FLUID cells only: the same face velocities, bit for bit,
    as the loop over every face of the box (walls, obstacles, open sides, the ghost-fluid
    surface)."""
    from neuroflip.sim import poisson

    cfg = compose("simulate", [f"scene={scene}", "resolution=16", "frames=6"])
    sim = build_simulation(cfg)
    for _ in range(6):
        sim.advance_frame()
    s = sim.last_system
    assert s.ghost_phi.size and s.n > 50
    p = np.random.default_rng(2).standard_normal(s.n)
    args = (s.index, p, s.lo, 0.7, s.flags, sim.open_mask, s.ghost_phi, s.theta_min)
    want = []
    for axis in range(3):
        base = np.random.default_rng(axis).standard_normal(sim.u[axis].shape)
        a, b = base.copy(), base.copy()
        poisson._apply_gradient(a, axis, *args)
        poisson._apply_gradient_fluid(b, axis, s.cells, s.nbr, *args)
        np.testing.assert_array_equal(b, a)
        assert not np.array_equal(a, base)
        want.append(a)
    # the three grids in one pass over the cells (the projection's call)
    got = [np.random.default_rng(axis).standard_normal(sim.u[axis].shape) for axis in range(3)]
    poisson._apply_gradient_cells(*got, s.cells, s.nbr, *args)
    for a, b in zip(want, got):
        np.testing.assert_array_equal(b, a)


@pytest.mark.parametrize("scene", ["dam_break", "dam_obstacles"])
def test_the_displacement_reads_no_face_the_step_did_not_write(scene):
    """The fast path writes the position correction's displacement without zeroing the box
    first (the gradient sets the FLUID cells' faces, the extrapolation every other one):
    steps whose displacement grids start as NaN give the same particles, bit for bit, as
    steps from what the last step left there, and no NaN inside the box."""
    import copy

    cfg = compose("simulate", [f"scene={scene}", "resolution=16", "frames=8",
                               "sim.volume_mode=position"])
    sim = build_simulation(cfg)
    for _ in range(5):
        sim.advance_frame()
    assert sim.fast and sim._disp is not None
    poisoned = copy.deepcopy(sim)
    for a in poisoned._disp:
        a[...] = np.nan
    for s in (sim, poisoned):
        for _ in range(3):
            s.step(0.4 * s.cfl_dt())
    np.testing.assert_array_equal(poisoned.pos, sim.pos)
    np.testing.assert_array_equal(poisoned.vel, sim.vel)
    for a in range(3):
        box = poisoned._disp[a][boundary.box_slices(poisoned.lo, poisoned.hi, a)]
        assert np.isfinite(box).all()
        assert box.any()


def test_extrapolation_in_one_call_equals_layer_by_layer():
    rng = np.random.default_rng(7)
    for axis in range(3):
        shape = [9, 8, 7]
        shape[axis] += 1
        vel = rng.standard_normal(shape)
        scattered = (rng.random(shape) < 0.15).astype(np.uint8)
        blob = np.zeros(shape, np.uint8)  # known faces in one corner: far rows are skipped
        blob[1:3, 0:2, 2:4] = 1
        for valid in (scattered, blob):
            lo, hi = np.array([1, 0, 2]), np.array([9, 7, 7])
            a_vel, a_valid = vel.copy(), valid.copy()
            b_vel, b_valid = vel.copy(), valid.copy()
            boundary.extrapolate(a_vel, a_valid, axis, lo, hi, 3)
            boundary.extrapolate_fast(b_vel, b_valid, axis, lo, hi, 3)
            np.testing.assert_array_equal(b_vel, a_vel)
            np.testing.assert_array_equal(b_valid, a_valid)
            # a second field known on the same faces, in the same pass: what its own call
            # gives it (the displacement beside the velocity after the projection)
            other = rng.standard_normal(shape)
            c_vel, c_other, c_valid = vel.copy(), other.copy(), valid.copy()
            d_other, d_valid = other.copy(), valid.copy()
            boundary.extrapolate_fast(c_vel, c_valid, axis, lo, hi, 3, c_other)
            boundary.extrapolate(d_other, d_valid, axis, lo, hi, 3)
            np.testing.assert_array_equal(c_vel, a_vel)
            np.testing.assert_array_equal(c_other, d_other)
            np.testing.assert_array_equal(c_valid, a_valid)


def test_extrapolation_layers_beside_the_last_layers_marks_only():
    """Each layer visits only the faces beside the last layer's marks: the same values as
    the layer-by-layer reference for blobs of known faces, 1 to 5 layers, known faces just
    beyond the box, and a second field filled in the same pass."""
    rng = np.random.default_rng(11)
    for axis in range(3):
        shape = [14, 12, 13]
        shape[axis] += 1
        g = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
        ball = (np.linalg.norm(g - np.array([6.0, 4.0, 7.0]), axis=-1) < 3.5)
        slab = g[..., 1] < 3  # a pool: long rows of known faces
        holes = ball & (rng.random(shape) < 0.7)  # a splash with gaps inside it
        for known in (ball, slab | ball, holes):
            valid = known.astype(np.uint8)
            vel, other = rng.standard_normal(shape), rng.standard_normal(shape)
            for lo, hi in ((np.array([0, 0, 0]), np.array([14, 12, 13])),
                           (np.array([3, 2, 4]), np.array([11, 9, 10]))):
                for layers in (1, 2, 3, 5):
                    a_vel, a_valid, a_other = vel.copy(), valid.copy(), other.copy()
                    boundary.extrapolate(a_vel, a_valid, axis, lo, hi, layers)
                    boundary.extrapolate(a_other, valid.copy(), axis, lo, hi, layers)
                    b_vel, b_valid, b_other = vel.copy(), valid.copy(), other.copy()
                    boundary.extrapolate_fast(b_vel, b_valid, axis, lo, hi, layers, b_other)
                    np.testing.assert_array_equal(b_vel, a_vel)
                    np.testing.assert_array_equal(b_valid, a_valid)
                    np.testing.assert_array_equal(b_other, a_other)
                    # plus_dt: the second field made vel + other / dt in the same pass
                    c_vel, c_valid, c_other = vel.copy(), valid.copy(), other.copy()
                    boundary.extrapolate_fast(c_vel, c_valid, axis, lo, hi, layers, c_other,
                                              plus_dt=0.013)
                    boundary.velocity_plus_displacement(b_other, b_vel, 0.013, axis, lo, hi)
                    np.testing.assert_array_equal(c_vel, a_vel)
                    np.testing.assert_array_equal(c_valid, a_valid)
                    np.testing.assert_array_equal(c_other, b_other)


def test_extrapolation_unfinished_where_the_unreached_faces_are_zero():
    """``finish`` False (before the projection, after P2G's reduction zeroed every face it
    gave no weight): the reference's velocities, the same known faces (marked by layer
    number), for scattered and blob-like known faces, known faces just beyond the box."""
    rng = np.random.default_rng(5)
    shape = (13, 11, 12)
    for axis in range(3):
        fshape = list(shape)
        fshape[axis] += 1
        gf = np.stack(np.meshgrid(*[np.arange(n) for n in fshape], indexing="ij"), -1)
        blob = np.linalg.norm(gf - np.array([6.0, 3.0, 5.0]), axis=-1) < 3.2
        for lo, hi in ((np.array([0, 0, 0]), np.array(shape)),
                       (np.array([2, 1, 3]), np.array([11, 8, 10]))):
            inner = np.zeros(fshape, bool)
            inner[boundary.box_slices(lo, hi, axis)] = True
            for known in (rng.random(fshape) < 0.2, blob | (gf[..., 1] < 2),
                          blob & (rng.random(fshape) < 0.7)):
                valid = known.astype(np.uint8)
                vel = np.where(inner & ~known, 0.0, rng.standard_normal(fshape))
                for layers in (1, 3):
                    a_vel, a_valid = vel.copy(), valid.copy()
                    boundary.extrapolate(a_vel, a_valid, axis, lo, hi, layers)
                    b_vel, b_valid = vel.copy(), valid.copy()
                    boundary.extrapolate_fast(b_vel, b_valid, axis, lo, hi, layers,
                                              finish=False)
                    np.testing.assert_array_equal(b_vel, a_vel)
                    np.testing.assert_array_equal(b_valid > 0, a_valid > 0)
                    assert b_valid.max() <= layers + 1


def test_the_box_faces_copy_is_the_slice_copy():
    """``copy_box_faces`` (FLIP's u_old) copies each grid's box faces, as numpy's slices of
    ``box_slices`` do, and nothing beyond them."""
    rng = np.random.default_rng(23)
    shape = (9, 7, 8)
    for lo, hi in (((0, 0, 0), shape), ((1, 0, 2), (9, 5, 8)), ((2, 1, 1), (7, 6, 7))):
        lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
        src = [rng.standard_normal([n + (a == d) for d, n in enumerate(shape)])
               for a in range(3)]
        got = [np.full_like(g, 7.0) for g in src]
        want = [np.full_like(g, 7.0) for g in src]
        boundary.copy_box_faces(*src, *got, lo, hi)
        for a in range(3):
            sl = boundary.box_slices(lo, hi, a)
            want[a][sl] = src[a][sl]
            np.testing.assert_array_equal(got[a], want[a])


def test_the_walls_in_one_call_are_the_wall_slices():
    """Without obstacles, ``enforce_walls`` and ``enforce_solid_faces`` (per axis) set the
    closed wall planes inside the box, and nothing else, as numpy's slices of the box do:
    boxes at and away from the walls, closed and open sides."""
    rng = np.random.default_rng(21)
    shape = (9, 7, 8)
    flags = np.full(shape, boundary.AIR, np.uint8)
    written = 0
    for lo, hi in (((0, 0, 0), shape), ((1, 0, 2), (9, 5, 8)), ((2, 1, 1), (7, 6, 7))):
        lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
        for open_mask in (np.zeros(6, np.uint8), np.array([0, 1, 0, 0, 1, 0], np.uint8)):
            grids = [rng.standard_normal([n + (a == d) for d, n in enumerate(shape)])
                     for a in range(3)]
            want = [g.copy() for g in grids]
            for a in range(3):
                for side, idx in ((0, 0), (1, shape[a])):
                    box = list(boundary.box_slices(lo, hi, a))
                    if open_mask[2 * a + side] == 0 and box[a].start <= idx < box[a].stop:
                        box[a] = idx  # (the wall plane within the box)
                        want[a][tuple(box)] = 0.25
            each = [g.copy() for g in grids]
            for a in range(3):
                boundary.enforce_solid_faces(each[a], a, flags, lo, hi, open_mask, False, 0.25)
            boundary.enforce_walls(*grids, lo, hi, open_mask, 0.25)
            for a, b, c in zip(want, grids, each):
                np.testing.assert_array_equal(b, a)
                np.testing.assert_array_equal(c, a)
                written += int(np.sum(b == 0.25))
    assert written > 100


def test_box_difference_is_exact():
    rng = np.random.default_rng(11)
    for _ in range(50):
        alo, ahi = rng.integers(0, 4, 3), rng.integers(4, 9, 3)
        blo, bhi = rng.integers(0, 6, 3), rng.integers(3, 10, 3)
        want = np.zeros((10, 10, 10), np.int32)
        want[tuple(slice(a, b) for a, b in zip(alo, ahi))] = 1
        want[tuple(slice(a, b) for a, b in zip(blo, bhi))] = 0
        got = np.zeros_like(want)
        for lo, hi in boundary.box_difference(alo, ahi, blo, bhi):
            got[tuple(slice(a, b) for a, b in zip(lo, hi))] += 1
        np.testing.assert_array_equal(got, want)  # covered once, nothing else


@pytest.mark.parametrize("scene,res,frames,extra", [
    ("dam_break", 16, 24, ()), ("dam_obstacles", 16, 16, ()), ("ball_hits_surface", 16, 16, ()),
    # the position correction (a fixed count of sweeps), on its default path
    ("dam_obstacles", 16, 12, ("solver=jacobi", "solver.tol=null", "solver.max_iters=8",
                               "sim.volume_mode=position"))])
def test_fast_frames_equal_reference_frames(scene, res, frames, extra):
    """The whole step: the fast kernels give the reference kernels' frames (volume,
    energy, solver iterations) within round-off."""
    rows = {}
    for k in ("reference", "fast"):
        cfg = compose("simulate", [f"scene={scene}", f"resolution={res}", f"frames={frames}",
                                   f"sim.kernels={k}", *extra])
        sim = build_simulation(cfg)
        rows[k] = [sim.advance_frame() for _ in range(frames)]
    for a, b in zip(rows["reference"], rows["fast"]):
        assert a["particles"] == b["particles"]
        assert a["solver_iters"] == b["solver_iters"]
        assert abs(a["volume_ratio"] - b["volume_ratio"]) < 1e-9
        ke = a["kinetic_energy"]
        assert abs(ke - b["kinetic_energy"]) <= 1e-9 * max(1.0, ke)


@pytest.mark.parametrize("scene,extra", [
    ("dam_break", ()), ("dam_obstacles", ()), ("pour_steps", ()),
    ("dam_obstacles", ("solver=jacobi", "solver.tol=null", "solver.max_iters=8",
                       "sim.volume_mode=position"))])
def test_the_extrapolation_before_the_projection_changes_no_frame(scene, extra):
    """Without a frame record (no u_star, u_prev over the box) the fast path does not fill
    the faces beyond the liquid before the projection: every later reader reads faces P2G
    gave a weight. The particles after a short run are the same bits as a run recording
    every field (which fills them)."""
    from neuroflip.sim.simulation import RECORD_FIELDS
    out = []
    for capture in (frozenset(), RECORD_FIELDS):
        cfg = compose("simulate", [f"scene={scene}", "resolution=20", "frames=14", *extra])
        sim = build_simulation(cfg, capture=capture)
        assert sim._extrapolate_first == bool(capture)
        for _ in range(14):
            sim.advance_frame()
        out.append((sim.pos.copy(), sim.vel.copy(), sim.u[1].copy()))
    for a, b in zip(*out):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("scene,refuse", [("dam_break", False), ("dam_obstacles", False),
                                          ("dam_break", True)])
def test_the_cells_are_written_where_they_are_read(scene, refuse, monkeypatch):
    """The fused G2P writes the particles' cells only on the step before a sort (and the
    push out of obstacles rewrites them): every sort and every chunk check that reads them
    sees the particles' cells as they are, also where P2G's check refuses the last sort's
    chunks (``refuse``: every other check), which sorts on a step no G2P foresaw."""
    from neuroflip.sim import simulation

    reads, checks = [], []
    held = {}  # (the simulation, once built: its constructor sorts once)

    def current(key, pos):
        if "sim" not in held:
            return True
        want = np.empty_like(key)
        transfer.cell_keys(pos, held["sim"].dx, np.asarray(held["sim"].grid.shape, np.int64),
                           want)
        return bool(np.array_equal(key, want))

    cell_order, p2g_chunks = transfer.cell_order, transfer.p2g_chunks

    def order_spy(key, lo, hi):
        reads.append(("sort", current(key, held["sim"].pos if "sim" in held else key)))
        return cell_order(key, lo, hi)

    def chunks_spy(pos, vel, key, cuts, *a, slabs=None, **k):
        if slabs is None and cuts.shape[0] > 1 and cuts[-1] == pos.shape[0]:
            reads.append(("check", current(key, pos)))
        checks.append(1)
        if refuse and len(checks) % 2:
            return False
        return p2g_chunks(pos, vel, key, cuts, *a, slabs=slabs, **k)

    monkeypatch.setattr(transfer, "cell_order", order_spy)
    monkeypatch.setattr(transfer, "p2g_chunks", chunks_spy)
    cfg = compose("simulate", [f"scene={scene}", "resolution=20", "frames=14"])
    sim = held["sim"] = build_simulation(cfg)
    assert sim.fast and simulation.transfer is transfer
    for _ in range(14):
        sim.advance_frame()
    assert sum(1 for what, _ in reads if what == "sort") >= 3
    assert all(ok for _, ok in reads), reads


def test_parallel_counting_order_is_the_serial_one():
    rng = np.random.default_rng(13)
    shape, dx = (14, 9, 6), 0.1
    pos = rng.random((5000, 3)) * np.array(shape) * dx
    key = np.empty(len(pos), np.int64)
    transfer.cell_keys(pos, dx, np.array(shape, np.int64), key)
    lo, hi = np.array([0, 0, 0], np.int64), np.array(shape, np.int64)
    bshape = hi - lo
    ncell = int(np.prod(bshape))
    want_start, want = np.zeros(ncell + 1, np.int64), np.empty(len(pos), np.int32)
    transfer._counting_order(key, lo, bshape, want_start, want)
    for T in (1, 2, 3):
        start, order = np.zeros(ncell + 1, np.int64), np.empty(len(pos), np.int32)
        transfer._counting_order_threads(key, lo, bshape, start, order,
                                         np.empty((T, ncell), np.int64))
        np.testing.assert_array_equal(start, want_start)
        np.testing.assert_array_equal(order, want)


def test_max_speed_is_numpys_to_the_last_bit():
    """The CFL check's parallel max speed gives numpy's einsum-then-max value exactly (so
    the same dt and frames), with any thread count, and NaN where a velocity is NaN."""
    from neuroflip.sim.particles import _max_speed2, max_speed

    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 1000, 54321):
        vel = rng.standard_normal((n, 3)) * rng.random() * 10
        want = float(np.sqrt(np.max(np.einsum("ij,ij->i", vel, vel))))
        assert max_speed(vel) == want
        for T in (1, 2, 3):
            assert float(np.sqrt(np.max(_max_speed2(vel, T)))) == want
        vel[n // 2, 1] = np.nan
        assert np.isnan(max_speed(vel))
    assert max_speed(np.zeros((0, 3))) == 0.0


@pytest.mark.parametrize("scene", ["dam_break", "dam_obstacles"])
def test_surface_only_level_set_gives_the_same_frames(scene):
    """A PCG run sweeps phi only where it is read: the same frames, bit for bit, as a run
    that sweeps every step (a frame record's capture), and the same phi once read."""
    cfg = compose("simulate", [f"scene={scene}", "resolution=16", "frames=12"])
    lazy, full = build_simulation(cfg), build_simulation(cfg)
    full.phi_sweep = True
    assert lazy.phi_sweep is False
    for _ in range(12):
        a, b = lazy.advance_frame(), full.advance_frame()
        assert lazy._phi_pending and not full._phi_pending
        assert {k: a[k] for k in a if "ms" not in k} == {k: b[k] for k in b if "ms" not in k}
    np.testing.assert_array_equal(lazy.pos, full.pos)
    np.testing.assert_array_equal(lazy.vel, full.vel)
    assert not np.array_equal(lazy._phi, full._phi)  # the unswept cells hold +-band
    np.testing.assert_array_equal(np.sign(lazy._phi), np.sign(full._phi))
    np.testing.assert_array_equal(lazy.phi, full.phi)  # swept when read
    assert not lazy._phi_pending


def test_a_network_gets_the_inside_and_a_frame_record_every_distance():
    cfg = compose("simulate", ["scene=dam_break", "resolution=16"])
    assert build_simulation(cfg).phi_sweep is False
    assert build_simulation(cfg, capture={"phi"}).phi_sweep is True
    nn = compose("simulate", ["scene=dam_break", "resolution=16", "solver=nn"])
    assert build_simulation(nn).phi_sweep == "inside"
    assert build_simulation(nn, capture={"phi"}).phi_sweep is True


def test_the_city_block_transform_is_scipys():
    """``_city_block`` (row against row, flat views) is the taxicab distance to the nearest
    seed, as scipy's chamfer transform gives it, on boxes of every thin and thick shape."""
    from scipy.ndimage import distance_transform_cdt

    rng = np.random.default_rng(19)
    for shape in ((11, 9, 13), (1, 7, 5), (6, 1, 9), (5, 8, 1), (17, 12, 10)):
        seeds = rng.random(shape) < 0.03
        seeds.flat[rng.integers(seeds.size)] = True
        big = sum(shape) + 1
        far = np.where(seeds, 0, big).astype(np.int32)
        levelset._city_block(far)
        np.testing.assert_array_equal(far, distance_transform_cdt(~seeds, metric="taxicab"))


def test_the_inside_sweep_is_the_full_sweep_inside():
    """sweep="inside" gives the full sweep's distances, bit for bit, at every cell inside
    the liquid and at the seeds beside the surface; +band at the other cells outside."""
    from neuroflip.sim.levelset import _box_indicator, signed_distance_box

    rng = np.random.default_rng(5)
    for trial in range(3):
        n = (23, 17, 19)
        x, y, z = np.meshgrid(*(np.arange(m) for m in n), indexing="ij")
        # a wavy pool with a few blobs and holes: inside and outside regions of every shape
        h = 7 + 3 * np.sin(0.4 * x + trial) * np.cos(0.3 * z)
        dens = np.clip(h - y + 0.5, 0, 1) + 0.0
        for _ in range(6):
            c = rng.uniform(0, 1, 3) * n
            r = rng.uniform(1.5, 4)
            blob = np.clip(r - np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2), 0, 1)
            dens = np.abs(dens - blob) if rng.random() < 0.5 else np.maximum(dens, blob)
        lo = np.zeros(3, np.int64)
        ind = np.empty(n)
        _box_indicator(dens, lo, np.asarray(n, np.int64), False, ind)
        full = signed_distance_box(ind, lo, 5.0, True, np.full(n, 5.0))
        inside = signed_distance_box(ind, lo, 5.0, True, np.full(n, 5.0), sweep="inside")
        seeds = signed_distance_box(ind, lo, 5.0, True, np.full(n, 5.0), sweep=False)
        seed = np.abs(seeds) < 5.0
        keep = (ind <= 0) | seed
        assert (ind <= 0).sum() > 100 and (~keep).sum() > 100
        np.testing.assert_array_equal(inside[keep], full[keep])
        assert np.all(inside[~keep] == 5.0)
        assert not np.array_equal(inside, full)  # the outside was not swept
        for T in (1, 2):  # the pipelined sweep on any thread count
            again = signed_distance_box(ind, lo, 5.0, True, np.full(n, 5.0), threads=T,
                                        sweep="inside")
            np.testing.assert_array_equal(again, inside)


def test_the_seeds_in_one_pass_are_the_seeds_of_the_indicator():
    """The level set without sweeps (a classical solver's step) in one pass from the
    volume fractions gives what the indicator, the seeds and the signed write give, bit
    for bit: both fits, with and without thin sheets, in a box inside a larger grid."""
    from neuroflip.sim.levelset import _box_indicator, signed_distance_box

    rng = np.random.default_rng(11)
    n = (21, 18, 23)
    x, y, z = np.meshgrid(*(np.arange(m) for m in n), indexing="ij")
    dens = np.clip(8 + 3 * np.sin(0.5 * x) * np.cos(0.3 * z) - y + 0.5, 0, 1)
    dens = dens + rng.uniform(-0.3, 0.3, n) * (rng.random(n) < 0.3)  # some outside [0, 1]
    dens[rng.random(n) < 0.02] = 0.5  # on the crossing itself
    for lo, hi in (((0, 0, 0), n), ((2, 1, 3), (19, 15, 20)), ((5, 0, 0), (6, 18, 23))):
        lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
        sl = tuple(slice(a, b) for a, b in zip(lo, hi))
        for fit, thin in (("splat", False), ("splat", True), ("linear", False),
                          ("linear", True)):
            ind = np.empty(tuple(hi - lo))
            _box_indicator(dens, lo, hi, fit == "linear", ind)
            want = np.full(n, 3.0)
            signed_distance_box(ind, lo, 3.0, thin, want, sweep=False)
            got = np.full(n, 3.0)
            assert levelset.liquid_level_set_into(got, dens, lo, hi, 3.0, fit, thin,
                                                  sweep=False) is got
            np.testing.assert_array_equal(got, want)
            assert np.sum(np.abs(got[sl]) < 3.0) > 50  # (seeds on both sides)


def test_a_network_run_sweeping_the_inside_gives_the_same_frames():
    """The network's step sweeps the liquid's side only: the same frames, bit for bit, as
    a run that sweeps every distance, and the same phi once read (sim.overlap off in
    both: with it the position solve's round-off differs, test_overlap_gives_the_same_frames)."""
    cfg = compose("simulate", ["scene=dam_break", "resolution=16", "frames=12", "solver=nn",
                               "solver.warmup_frames=4", "sim.overlap=off"])
    lazy, full = build_simulation(cfg), build_simulation(cfg)
    full.phi_sweep = True
    for _ in range(10):
        a, b = lazy.advance_frame(), full.advance_frame()
        assert {k: a[k] for k in a if "ms" not in k} == {k: b[k] for k in b if "ms" not in k}
    assert a["solver"] == "nn" and lazy._phi_pending
    np.testing.assert_array_equal(lazy.pos, full.pos)
    np.testing.assert_array_equal(lazy.vel, full.vel)
    np.testing.assert_array_equal(lazy.phi, full.phi)


def test_flat_advection_is_the_3d_samplers_to_the_bit():
    """particles.advect reads the grids' flat views: the same positions as the RK2 step
    through interp.sample_velocity on the 3-d grids, bit for bit."""
    from numba import njit

    from neuroflip.sim.interp import sample_velocity

    @njit
    def reference(pos, u, v, w, dx, dt):
        inv = 1.0 / dx
        out = pos.copy()
        for p in range(pos.shape[0]):
            x, y, z = pos[p, 0], pos[p, 1], pos[p, 2]
            a, b, c = sample_velocity(u, v, w, x, y, z, inv)
            a, b, c = sample_velocity(u, v, w, x + 0.5 * dt * a, y + 0.5 * dt * b,
                                      z + 0.5 * dt * c, inv)
            out[p, 0], out[p, 1], out[p, 2] = x + dt * a, y + dt * b, z + dt * c
        return out

    rng = np.random.default_rng(17)
    shape, dx, dt = (9, 7, 5), 0.1, 0.01
    pos, _ = _particles(rng, 4000, shape, dx)
    pos = np.clip(pos, 0.2 * dx, np.array(shape) * dx - 0.2 * dx)
    u = [rng.standard_normal(s) for s in ((10, 7, 5), (9, 8, 5), (9, 7, 6))]
    want = reference(pos, *u, dx, dt)
    inside = np.all((want > 1e-4 * dx) & (want < np.array(shape) * dx - 1e-4 * dx), axis=1)
    got = pos.copy()
    gone = np.zeros(len(pos), np.bool_)
    particles.advect(got, *u, dx, dt, np.array(shape) * dx, np.zeros(6, np.uint8), gone)
    assert inside.mean() > 0.9
    np.testing.assert_array_equal(got[inside], want[inside])


def test_vector_splats_are_the_scalar_expressions_to_the_bit():
    """``simd.splat_pairs`` / ``splat_cells`` add, at each corner, what the scalar
    expressions ((x_a * y_b) * z_c) [* value] give, bit for bit, onto what was there."""
    from numba import njit

    from neuroflip.sim.simd import splat_cells, splat_pairs

    @njit
    def pairs(buf, b, di, dj, fx, fy, fz, v):
        splat_pairs(buf, b, di, dj, fx, fy, fz, v)

    @njit
    def cells(buf, b, di, dj, fx, fy, fz, m):
        splat_cells(buf, b, di, dj, fx, fy, fz, m)

    rng = np.random.default_rng(23)
    for _ in range(50):
        fx, fy, fz = rng.random(3)
        v, m = rng.standard_normal(), rng.random()
        base = rng.standard_normal(64)
        gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
        want = base.copy()
        for xa, yb, off in ((gx, gy, 3), (gx, fy, 3 + 8), (fx, gy, 3 + 20), (fx, fy, 3 + 28)):
            for dk, zc in ((0, gz), (2, fz)):
                w = xa * yb * zc
                want[off + dk] += w
                want[off + dk + 1] += w * v
        got = base.copy()
        pairs(got, np.uint64(3), np.uint64(20), np.uint64(8), fx, fy, fz, v)
        assert got.tobytes() == want.tobytes()
        want = base.copy()
        for xa, yb, off in ((gx, gy, 5), (gx, fy, 5 + 7), (fx, gy, 5 + 30), (fx, fy, 5 + 37)):
            want[off] += xa * yb * gz * m
            want[off + 1] += xa * yb * fz * m
        got = base.copy()
        cells(got, np.uint64(5), np.uint64(30), np.uint64(7), fx, fy, fz, m)
        assert got.tobytes() == want.tobytes()


def test_vector_samples_are_sample_flat_to_the_bit():
    """``simd.sample_pairs`` / ``sample_two``, in a kernel compiled as g2p_advect is
    (fastmath={"contract"}), give ``interp.sample_flat``'s numbers there, bit for bit:
    one field, and two fields at one point; on random grids, offsets and fractions,
    the fractions 0 and 1 included."""
    from numba import njit

    from neuroflip.sim.interp import sample_flat
    from neuroflip.sim.simd import sample_pairs, sample_two

    @njit(fastmath={"contract"})
    def scalar(f, g, bs, fr, s0, s1, out):
        for n in range(bs.shape[0]):
            b = np.uint64(bs[n])
            out[n, 0] = sample_flat(f, b, s0, s1, fr[n, 0], fr[n, 1], fr[n, 2])
            out[n, 1] = sample_flat(g, b, s0, s1, fr[n, 0], fr[n, 1], fr[n, 2])

    @njit(fastmath={"contract"})
    def vector(f, g, bs, fr, s0, s1, one, two):
        for n in range(bs.shape[0]):
            b = np.uint64(bs[n])
            one[n, 0] = sample_pairs(f, b, s0, s1, fr[n, 0], fr[n, 1], fr[n, 2])
            one[n, 1] = sample_pairs(g, b, s0, s1, fr[n, 0], fr[n, 1], fr[n, 2])
            two[n, 0], two[n, 1] = sample_two(f, g, b, s0, s1, fr[n, 0], fr[n, 1], fr[n, 2])

    rng = np.random.default_rng(29)
    nx, ny, nz = 9, 8, 7
    f, g = rng.standard_normal(nx * ny * nz), 1e3 * rng.standard_normal(nx * ny * nz)
    s0, s1 = np.uint64(ny * nz), np.uint64(nz)
    i, j, k = (rng.integers(0, m - 1, 4000) for m in (nx, ny, nz))
    bs = (i * ny * nz + j * nz + k).astype(np.uint64)
    fr = rng.random((4000, 3))
    fr[:200] = np.round(fr[:200])  # (corners and edges: fractions 0 and 1)
    want, one, two = np.empty((4000, 2)), np.empty((4000, 2)), np.empty((4000, 2))
    scalar(f, g, bs, fr, s0, s1, want)
    vector(f, g, bs, fr, s0, s1, one, two)
    assert one.tobytes() == want.tobytes()
    assert two.tobytes() == want.tobytes()


def test_velocity_plus_displacement_over_the_box():
    """sim.volume_path=mid's grids: u + d / dt on the box's faces of each axis (numpy's
    value, bit for bit), d untouched beyond them."""
    rng = np.random.default_rng(21)
    shape, lo, hi, dt = (9, 7, 8), np.array([1, 2, 0], np.int64), np.array([7, 5, 8]), 0.013
    for axis in range(3):
        fs = list(shape)
        fs[axis] += 1
        u, d = rng.standard_normal(fs), rng.standard_normal(fs)
        want = d.copy()
        sl = boundary.box_slices(lo, hi, axis)
        want[sl] = u[sl] + d[sl] / dt
        boundary.velocity_plus_displacement(d, u, dt, axis, lo, hi)
        np.testing.assert_array_equal(d, want)


def test_overlap_gives_the_same_frames(monkeypatch):
    """sim.overlap=on: the network's inside sweep beside the position solve's factor and
    first PCG pass (two tasks of one parallel region) runs once a substep and gives the
    frames of sim.overlap=off to round-off (the PCG pass's dot products split otherwise
    on one thread; the sweep is the same bit for bit). Its first task also finishes the
    converged passes (the potential's rescatter and the displacement's gradient, done[0]
    = 1): at least one of them here, so that path is what the frames compare."""
    import inspect

    from neuroflip.learn import nn_solver, step_region
    from neuroflip.learn.nn_solver import NNSolver
    from neuroflip.sim import simulation

    calls = []
    kernel = simulation.overlap.sweep_beside_pcg

    def counted(*args):
        kernel(*args)
        calls.append(int(args[-1][0]))  # (done)

    monkeypatch.setattr(simulation.overlap, "sweep_beside_pcg", counted)
    # past the warm-up the network's step runs its region (learn/step_region.py), whose
    # task 0 runs the same position task
    run = nn_solver.RegionForward.run
    at = list(inspect.signature(step_region.assemble_sweep_forward.py_func).parameters)

    def counted_region(self, args):
        run(self, args)
        if args[at.index("position")] and args[at.index("meta")][2]:
            calls.append(int(args[at.index("done")][0]))

    monkeypatch.setattr(nn_solver.RegionForward, "run", counted_region)
    rows = {}
    for mode in ("off", "on"):
        cfg = compose("simulate", ["scene=dam_break", "resolution=24", "frames=10",
                                   f"sim.overlap={mode}"])
        sim = build_simulation(cfg, solver=NNSolver(warmup_frames=2))
        rows[mode] = [sim.advance_frame() for _ in range(10)]
        if mode == "off":
            assert not calls
    assert len(calls) == sum(r["substeps"] for r in rows["on"])
    assert sum(calls) >= 1
    for a, b in zip(rows["off"], rows["on"]):
        assert a["substeps"] == b["substeps"] and a["particles"] == b["particles"]
        assert abs(a["volume_ratio"] - b["volume_ratio"]) < 1e-9
        assert abs(a["kinetic_energy"] - b["kinetic_energy"]) <= 1e-9 * a["kinetic_energy"]


@pytest.mark.parametrize("threads", [2, 1])
def test_the_networks_step_region_gives_the_stages_bits(threads, monkeypatch):
    """The network's step in one region (learn/step_region.py: the assembly and the
    position solve beside the inside sweep, then the forward pass on both threads) gives
    the particles and grids of the stages one by one, bit for bit, and on one thread too
    (its tasks then run one after the other: the forward falls to the second). The
    region runs on every substep past the warm-up."""
    from neuroflip.learn import nn_solver
    from neuroflip.learn.nn_solver import NNSolver
    from neuroflip.sim.simulation import Simulation

    ran = []
    run = nn_solver.RegionForward.run

    def counted(self, args):
        ran.append(1)
        run(self, args)

    monkeypatch.setattr(nn_solver.RegionForward, "run", counted)
    plan = Simulation._region_plan
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        out = {}
        for region in (False, True):
            monkeypatch.setattr(Simulation, "_region_plan", plan if region else
                                (lambda self, pending, dt: None))
            cfg = compose("simulate", ["scene=dam_break", "resolution=24", "frames=8",
                                       "sim.overlap=on"])
            sim = build_simulation(cfg, solver=NNSolver(warmup_frames=2))
            steps = 0
            for f in range(8):
                row = sim.advance_frame()
                steps += row["substeps"] if f >= 2 else 0
            out[region] = (sim.pos.copy(), sim.vel.copy(), sim._phi.copy(),
                           [a.copy() for a in sim.u], sim.p_prev.copy())
            if region:
                assert len(ran) == steps > 0
            else:
                assert not ran
    finally:
        numba.set_num_threads(before)
    for a, b in zip(out[False][:3] + (out[False][4],), out[True][:3] + (out[True][4],)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(out[False][3], out[True][3]):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_body_force_adds_to_the_box_faces_alone(axis):
    """``add_body_force`` (a parallel kernel over the box's rows) adds dv to one
    component's faces of the box, the face one past its end along the axis included, as
    numpy's slice of them: the same bits, nothing outside."""
    rng = np.random.default_rng(axis)
    shape = [12, 9, 7]
    shape[axis] += 1
    vel = rng.standard_normal(shape)
    want = vel.copy()
    lo, hi = np.array([2, 1, 3], np.int64), np.array([11, 6, 7], np.int64)
    boundary.add_body_force(vel, axis, lo, hi, -0.0123)
    want[boundary.box_slices(lo, hi, axis)] += -0.0123
    np.testing.assert_array_equal(vel, want)


def test_the_fluid_face_mask_is_either_side_fluid():
    """``boundary.fluid_face_mask`` (a branch-free loop a row, the grid's end faces along k
    on their own) marks a face of the box exactly where a cell beside it is FLUID, and
    leaves every face outside the box as it was."""
    from neuroflip.sim.grid import FLUID

    rng = np.random.default_rng(23)
    for shape in ((7, 5, 6), (1, 1, 1), (3, 1, 4), (9, 8, 2), (4, 6, 1)):
        flags = rng.integers(0, 3, shape).astype(np.uint8)
        fluid = np.pad(flags == FLUID, 1)  # (no cell beyond the grid)
        for axis in range(3):
            lo = np.array([rng.integers(0, n) for n in shape], np.int64)
            hi = np.array([rng.integers(a + 1, n + 1) for a, n in zip(lo, shape)], np.int64)
            step = np.eye(3, dtype=np.int64)[axis]
            face_hi = hi + step  # (the box's faces along the axis: one more)
            valid = np.full(np.array(shape) + step, 7, np.uint8)
            boundary.fluid_face_mask(valid, axis, flags, lo, hi)
            want = np.full_like(valid, 7)
            for f in np.ndindex(*(face_hi - lo)):
                f = np.array(f) + lo
                if np.all(f < valid.shape):
                    below, above = tuple(f - step + 1), tuple(f + 1)
                    want[tuple(f)] = fluid[below] or fluid[above]
            np.testing.assert_array_equal(valid, want, err_msg=f"{shape} axis {axis}")

"""Particles: seeding, RK2 advection, push-out of solids, removal past open sides."""

import math

import numba
import numpy as np
from numba import njit, prange

from neuroflip.sim.interp import (
    cell_key,
    gradient,
    mac_bases,
    sample,
    sample_velocity,
    sample_velocity_flat,
    strides_u,
)
from neuroflip.sim.sched import fetch_add
from neuroflip.sim.simd import sample_pairs, sample_two


def seed_particles(liquid_mask_fn, solid, dx, rng, jitter=1.0, surface_band=0.0):
    """Seed 2x2x2 jittered particles per cell: one per sub-cell, kept where the sub-cell
    point lies inside the liquid (``liquid_mask_fn(points) -> bool``) and outside solids.
    ``jitter`` is the width of the uniform random offset around the sub-cell's centre, as
    a share of the sub-cell (1: anywhere in it; 0: a regular lattice).

    ``surface_band`` (cells): sub-cells whose centre lies within this distance of the
    liquid's outside (the nearest sub-cell centre outside every liquid shape; the domain's
    walls and obstacles do not count) take their centre, unjittered. The level set reads
    the surface from the particles' volume fraction, which random offsets roughen by about
    a tenth of a cell; a band of two cells or more makes the surface cells' fraction (and
    so phi there) exactly the scene's for a flat surface, so a tank seeded at rest is at
    rest for the ghost-fluid condition, while the bulk stays jittered.

    Returns (positions (n, 3) in metres, number of points dropped inside obstacles).
    """
    nx, ny, nz = solid.shape
    ii, jj, kk = np.meshgrid(np.arange(2 * nx), np.arange(2 * ny), np.arange(2 * nz), indexing="ij")
    sub = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1).astype(np.float64)
    off = rng.random(sub.shape)
    if jitter != 1.0:  # (the same draws, so jitter 1 keeps every earlier scene bit for bit)
        off = 0.5 + jitter * (off - 0.5)
    if surface_band > 0 and jitter > 0:
        from scipy.ndimage import distance_transform_edt

        centre_in = liquid_mask_fn((sub + 0.5) * (0.5 * dx))
        dist = distance_transform_edt(centre_in.reshape(2 * nx, 2 * ny, 2 * nz)) * 0.5
        near = centre_in & (dist.ravel() <= surface_band)
        off[near] = 0.5
    pts = (sub + off) * (0.5 * dx)
    inside = liquid_mask_fn(pts)
    pts = pts[inside]
    cells = np.minimum((pts / dx).astype(np.int64), np.array([nx - 1, ny - 1, nz - 1]))
    in_solid = solid[cells[:, 0], cells[:, 1], cells[:, 2]] != 0
    return np.ascontiguousarray(pts[~in_solid]), int(in_solid.sum())


@njit(inline="always", cache=True)
def _keep_inside(x, lo, hi, open_lo, open_hi):
    """Clamp one coordinate into [lo, hi] at walls; returns (x, left_domain)."""
    if x < lo:
        if open_lo:
            return x, True
        return lo, False
    if x > hi:
        if open_hi:
            return x, True
        return hi, False
    return x, False


@njit(inline="always", cache=True)
def _move(pos, gone, p, x, y, z, eps, extent, open_mask):
    """Particle p to (x, y, z), walls clamped (``_keep_inside``), ``gone`` set past an open
    side; returns the position it takes."""
    out = False
    x, o = _keep_inside(x, eps, extent[0] - eps, open_mask[0], open_mask[1])
    out |= o
    y, o = _keep_inside(y, eps, extent[1] - eps, open_mask[2], open_mask[3])
    out |= o
    z, o = _keep_inside(z, eps, extent[2] - eps, open_mask[4], open_mask[5])
    out |= o
    pos[p, 0], pos[p, 1], pos[p, 2] = x, y, z
    gone[p] = out
    return x, y, z


@njit(inline="always", cache=True)
def _rk2_target(uf, vf, wf, x, y, z, dt, inv_dx, nx, ny, nz):
    """Where the midpoint (RK2) step of dt through the flat face grids takes (x, y, z)."""
    a, b, c = sample_velocity_flat(uf, vf, wf, x, y, z, inv_dx, nx, ny, nz)
    a, b, c = sample_velocity_flat(uf, vf, wf, x + 0.5 * dt * a, y + 0.5 * dt * b,
                                   z + 0.5 * dt * c, inv_dx, nx, ny, nz)
    return x + dt * a, y + dt * b, z + dt * c


@njit(parallel=True, cache=True)
def advect(pos, u, v, w, dx, dt, extent, open_mask, gone, ua=None, va=None, wa=None):
    """Midpoint (RK2) advection through the grid velocity; walls clamp, open sides flag
    ``gone``. With (ua, va, wa), the midpoint's sample reads them instead (the velocity
    plus the position correction's displacement over dt: sim.volume_path=mid). The grids
    are read through their flat views (``interp.sample_flat``): the same numbers as
    ``sample_velocity`` on the 3-d arrays."""
    inv_dx = 1.0 / dx
    eps = 1e-4 * dx
    nx, ny, nz = v.shape[0], u.shape[1], u.shape[2]
    uf, vf, wf = u.reshape(-1), v.reshape(-1), w.reshape(-1)
    if ua is None:  # (numba prunes the branch the argument's type rules out)
        af, bf, cf = uf, vf, wf
    else:
        af, bf, cf = ua.reshape(-1), va.reshape(-1), wa.reshape(-1)
    for p in prange(pos.shape[0]):
        x, y, z = pos[p, 0], pos[p, 1], pos[p, 2]
        a, b, c = sample_velocity_flat(uf, vf, wf, x, y, z, inv_dx, nx, ny, nz)
        a, b, c = sample_velocity_flat(af, bf, cf, x + 0.5 * dt * a, y + 0.5 * dt * b,
                                       z + 0.5 * dt * c, inv_dx, nx, ny, nz)
        _move(pos, gone, p, x + dt * a, y + dt * b, z + dt * c, eps, extent, open_mask)


@njit(parallel=True, cache=True)
def displacement_at(pos, du, dv, dw, dx, out):
    """The face displacements (m) at the particles (n, 3): ``sample_velocity``."""
    inv_dx = 1.0 / dx
    for p in prange(pos.shape[0]):
        out[p, 0], out[p, 1], out[p, 2] = sample_velocity(du, dv, dw, pos[p, 0], pos[p, 1],
                                                          pos[p, 2], inv_dx)


@njit(parallel=True, cache=True)
def displace(pos, d, dx, extent, open_mask, gone):
    """Move each particle not yet ``gone`` by d (n, 3), walls clamped as in ``advect``."""
    eps = 1e-4 * dx
    for p in prange(pos.shape[0]):
        if not gone[p]:
            _move(pos, gone, p, pos[p, 0] + d[p, 0], pos[p, 1] + d[p, 1], pos[p, 2] + d[p, 2],
                  eps, extent, open_mask)


# where the fused pass moves a particle by the position correction's displacement
# (sim.volume_path): by its value where the particle stood (start), along its own RK2 path
# after the velocity's move (rk2), or through the velocity's midpoint sample of u + d / dt
# (mid: the caller passes that sum as the displacement)
PATHS = {"start": 0, "rk2": 1, "mid": 2}
EQUAL_PIECES = np.zeros(0, np.int64)  # (g2p_advect's cuts: S pieces of equal size)


# G2P's samples as fused multiply-adds (LLVM contracts a * b + c where it may): the pass
# takes 1/1.12 as long on the Zen 4 VM of 2026-12-21 (scripts/issue12_kernel_ab.py), for
# products rounded once instead of twice (positions and velocities within 1e-15 of the
# separate passes', not to the bit). Since 2026-12-23 G2P's samples of u and u_old are
# sample_flat's nested lerps, both fields' k-pairs in one vector (simd.sample_two), where
# they were a sum of eight weighted corners: the kernel 1/1.11 as long alone on one thread
# of the AVX2 EPYC (velocities within 3e-15 of the sums')
@njit(parallel=True, cache=True, fastmath={"contract"})
def g2p_advect(pos, vel, u, v, w, u_old, v_old, w_old, dx, dt, flip_ratio, extent, open_mask,
               gone, key, shape, bounds, du=None, dv=None, dw=None, path=0, threads=0,
               cuts=EQUAL_PIECES, keys=True):
    """G2P (``transfer.flip_update``, the PIC/FLIP blend of ``transfer.g2p``) and then RK2
    advection (``advect``) in one pass over the particles: the first advection sample is
    the PIC value G2P already took. With face displacements (du, dv, dw: metres, the
    position correction's), each particle that stays in the domain also moves by them,
    along ``path`` (``PATHS``): 0, by their value where it stood before the velocity's
    move (with G2P's weights; ``displacement_at`` then ``displace``); 1, along them from
    where that move took it (``advect`` with dt = 1 through them); 2, with (du, dv, dw)
    the velocity plus the displacement over dt, whose sample the RK2 midpoint reads
    (``advect`` with them as its midpoint's grids: no sample more than without them).
    The numbers of those passes one after the other, within round-off.
    Also writes each particle's new cell (``interp.cell_key``) into ``key`` (``keys``
    False: leaves ``key`` as it is, for a caller that does not read it) and the new
    positions' (min, max) per piece into bounds (S, 2, 3), for the next step's sort and
    active box: the particles are cut into S contiguous pieces, which the threads take
    from a shared counter as they finish the last (``sched``: a busy core holds up only
    the pieces it is running); ``threads``: the workers that take them (numba's thread
    count, from the caller: a kernel calling ``numba.get_num_threads`` is not cached; 0,
    one per piece); ``cuts`` (S + 1 indices, empty: pieces of equal size): where each
    piece begins (the caller's ranges, whose bounds it reads: P2G's chunks). The grids
    are read through their flat views, each sample's k-pairs as vectors
    (``simd.sample_two``, ``simd.sample_pairs``: the numbers of ``interp.sample_flat``
    here): the numbers of
    ``g2p`` then ``advect`` but for the rounding of the fused multiply-adds (within
    1e-15)."""
    if du is None:  # (numba prunes the branch the argument's type rules out)
        displace = False
        df, dvf, dwf = u.reshape(-1), v.reshape(-1), w.reshape(-1)
    else:
        displace = True
        df, dvf, dwf = du.reshape(-1), dv.reshape(-1), dw.reshape(-1)
    from_start = displace and path == 0
    along = displace and path == 1
    mid = displace and path == 2
    inv_dx = 1.0 / dx
    eps = 1e-4 * dx
    r = flip_ratio
    S = bounds.shape[0]
    T = S if threads <= 0 else min(threads, S)
    taken = np.zeros(1, np.int64)  # (the pieces handed out so far)
    n = pos.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    uf, vf, wf = u.reshape(-1), v.reshape(-1), w.reshape(-1)
    uof, vof, wof = u_old.reshape(-1), v_old.reshape(-1), w_old.reshape(-1)
    # the RK2 midpoint's grids: the velocity's, or (mid) the velocity's plus d / dt
    mf, mvf, mwf = (df, dvf, dwf) if mid else (uf, vf, wf)
    su0, su1 = strides_u(nx + 1, ny, nz)
    sv0, sv1 = strides_u(nx, ny + 1, nz)
    sw0, sw1 = strides_u(nx, ny, nz + 1)
    for _ in prange(T):
        while True:  # (each thread takes pieces until none are left)
            piece = fetch_add(taken, 0, 1)
            if piece >= S:
                break
            l0, l1, l2 = np.inf, np.inf, np.inf
            h0, h1, h2 = -np.inf, -np.inf, -np.inf
            if cuts.shape[0] > S:
                p0, p1 = cuts[piece], cuts[piece + 1]
            else:
                p0, p1 = (piece * n) // S, ((piece + 1) * n) // S
            for p in range(p0, p1):
                x, y, z = pos[p, 0], pos[p, 1], pos[p, 2]
                i, j, k, ci, cj, ck, fx, fy, fz, cfx, cfy, cfz = mac_bases(x, y, z, inv_dx, nx,
                                                                           ny, nz)
                # u and u_old at once (simd.sample_two: sample_flat of each)
                pu, ou = sample_two(uf, uof, i * su0 + cj * su1 + ck, su0, su1, fx, cfy, cfz)
                pv, ov = sample_two(vf, vof, ci * sv0 + j * sv1 + ck, sv0, sv1, cfx, fy, cfz)
                pw, ow = sample_two(wf, wof, ci * sw0 + cj * sw1 + k, sw0, sw1, cfx, cfy, fz)
                if from_start:  # (sample_velocity's arithmetic, G2P's corners)
                    qa = sample_pairs(df, i * su0 + cj * su1 + ck, su0, su1, fx, cfy, cfz)
                    qb = sample_pairs(dvf, ci * sv0 + j * sv1 + ck, sv0, sv1, cfx, fy, cfz)
                    qc = sample_pairs(dwf, ci * sw0 + cj * sw1 + k, sw0, sw1, cfx, cfy, fz)
                else:
                    qa, qb, qc = 0.0, 0.0, 0.0
                vel[p, 0] = (1.0 - r) * pu + r * (vel[p, 0] + (pu - ou))
                vel[p, 1] = (1.0 - r) * pv + r * (vel[p, 1] + (pv - ov))
                vel[p, 2] = (1.0 - r) * pw + r * (vel[p, 2] + (pw - ow))
                # the RK2 midpoint step (as ``advect``)
                a, b, c = sample_velocity_flat(mf, mvf, mwf, x + 0.5 * dt * pu, y + 0.5 * dt * pv,
                                               z + 0.5 * dt * pw, inv_dx, nx, ny, nz, True)
                nxp, nyp, nzp = _move(pos, gone, p, x + dt * a, y + dt * b, z + dt * c, eps, extent,
                                      open_mask)
                if from_start and not gone[p]:  # (``displace``)
                    nxp, nyp, nzp = _move(pos, gone, p, nxp + qa, nyp + qb, nzp + qc, eps, extent,
                                          open_mask)
                elif along and not gone[p]:  # (``advect``'s RK2 step, dt = 1)
                    tx, ty, tz = _rk2_target(df, dvf, dwf, nxp, nyp, nzp, 1.0, inv_dx, nx, ny, nz)
                    nxp, nyp, nzp = _move(pos, gone, p, tx, ty, tz, eps, extent, open_mask)
                if keys:
                    key[p] = cell_key(nxp, nyp, nzp, inv_dx, nx, ny, nz)
                l0, l1, l2 = min(l0, nxp), min(l1, nyp), min(l2, nzp)
                h0, h1, h2 = max(h0, nxp), max(h1, nyp), max(h2, nzp)
            bounds[piece, 0, 0], bounds[piece, 0, 1], bounds[piece, 0, 2] = l0, l1, l2
            bounds[piece, 1, 0], bounds[piece, 1, 1], bounds[piece, 1, 2] = h0, h1, h2


@njit(parallel=True, cache=True)
def push_out_of_solids(pos, solid_sdf, dx, extent):
    """Move particles that lie within a tenth of a cell of (or inside) a solid out along
    the solid's distance gradient. ``solid_sdf`` is cell-centred, metres, negative inside."""
    inv_dx = 1.0 / dx
    margin = 0.1 * dx
    h = 0.25 * dx
    eps = 1e-4 * dx
    for p in prange(pos.shape[0]):
        for _ in range(3):
            x, y, z = pos[p, 0], pos[p, 1], pos[p, 2]
            d = sample(solid_sdf, x, y, z, inv_dx, 0.5, 0.5, 0.5)
            if d >= margin:
                break
            gx, gy, gz = gradient(solid_sdf, x, y, z, inv_dx, h)
            g = np.sqrt(gx * gx + gy * gy + gz * gz)
            if g < 1e-12:
                break
            s = (margin - d) / g
            pos[p, 0] = min(max(x + s * gx, eps), extent[0] - eps)
            pos[p, 1] = min(max(y + s * gy, eps), extent[1] - eps)
            pos[p, 2] = min(max(z + s * gz, eps), extent[2] - eps)


@njit(parallel=True, cache=True)
def _max_speed2(vel, T):
    """Largest |v|^2 of each thread's share of the particles (T,); NaN in a share with a
    NaN velocity."""
    n = vel.shape[0]
    part = np.zeros(T)
    for t in prange(T):
        m = 0.0
        for p in range((t * n) // T, ((t + 1) * n) // T):
            # (x^2 + z^2) + y^2: the order of numpy's einsum, which this replaced (the
            # same dt to the last bit, so the same frames)
            s = (vel[p, 0] * vel[p, 0] + vel[p, 2] * vel[p, 2]) + vel[p, 1] * vel[p, 1]
            if not s <= m:  # larger, or NaN
                m = s
                if s != s:
                    break
        part[t] = m
    return part


def max_speed(vel):
    """Largest particle speed (m/s); NaN if any velocity is NaN. (One parallel pass: the
    CFL check runs every substep, and numpy's einsum then max took 1.5 ms of it at 154 k
    particles.)"""
    if vel.shape[0] == 0:
        return 0.0
    return float(np.sqrt(np.max(_max_speed2(vel, numba.get_num_threads()))))


@njit(parallel=True, cache=True)
def _bounds(pos, T):
    n = pos.shape[0]
    lo = np.full((T, 3), np.inf)
    hi = np.full((T, 3), -np.inf)
    for t in prange(T):
        for p in range((t * n) // T, ((t + 1) * n) // T):
            for a in range(3):
                x = pos[p, a]
                if x < lo[t, a]:
                    lo[t, a] = x
                if x > hi[t, a]:
                    hi[t, a] = x
    out = np.empty((2, 3))
    for a in range(3):
        out[0, a] = lo[:, a].min()
        out[1, a] = hi[:, a].max()
    return out


@njit(cache=True)
def total_bounds(bounds):
    """The (min, max) (2, 3) over pieces' bounds (S, 2, 3) (``g2p_advect``'s)."""
    out = np.empty((2, 3))
    for a in range(3):
        lo, hi = np.inf, -np.inf
        for s in range(bounds.shape[0]):
            lo = min(lo, bounds[s, 0, a])
            hi = max(hi, bounds[s, 1, a])
        out[0, a], out[1, a] = lo, hi
    return out


def active_box(pos, shape, dx, margin, bounds=None):
    """Cell index box [lo, hi) holding every particle plus ``margin`` cells, clipped to the
    grid; ``bounds`` (2, 3), the particles' (min, max), if already known."""
    if pos.shape[0] == 0:
        return np.zeros(3, np.int64), np.zeros(3, np.int64)
    b = _bounds(pos, numba.get_num_threads()) if bounds is None else bounds
    # (three numbers a side: Python's floats, not numpy's per-call overhead)
    lo = [min(max(math.floor(x / dx) - margin, 0), int(m)) for x, m in zip(b[0].tolist(), shape)]
    hi = [min(max(math.floor(x / dx) + 1 + margin, 0), int(m))
          for x, m in zip(b[1].tolist(), shape)]
    return np.array(lo, np.int64), np.array(hi, np.int64)

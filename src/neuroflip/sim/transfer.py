"""Particle <-> grid transfers: P2G onto the MAC faces, G2P with a PIC/FLIP blend.

P2G is a scatter, which races under ``prange``; each thread therefore splats
its own slice of particles into private buffers that are summed afterwards,
over the active box only. ``p2g_serial`` is the same splat on one thread and is
the reference the parallel kernel is tested against.
"""

import numba
import numpy as np
from numba import njit, prange

from neuroflip.sim.interp import base_frac, sample_velocity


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

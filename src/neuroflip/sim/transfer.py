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
def _splat(buf_sum, buf_w, t, gx, gy, gz, value):
    nx, ny, nz = buf_w.shape[1], buf_w.shape[2], buf_w.shape[3]
    i, fx = base_frac(gx, nx)
    j, fy = base_frac(gy, ny)
    k, fz = base_frac(gz, nz)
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
def _splat_range(pos, vel, start, end, inv_dx, t, su, wu, sv, wv, sw, ww, dens, cnt, pmass):
    nx, ny, nz = cnt.shape[1], cnt.shape[2], cnt.shape[3]
    for p in range(start, end):
        gx = pos[p, 0] * inv_dx
        gy = pos[p, 1] * inv_dx
        gz = pos[p, 2] * inv_dx
        _splat(su, wu, t, gx, gy - 0.5, gz - 0.5, vel[p, 0])
        _splat(sv, wv, t, gx - 0.5, gy, gz - 0.5, vel[p, 1])
        _splat(sw, ww, t, gx - 0.5, gy - 0.5, gz, vel[p, 2])
        # cell-centred particle volume fraction (the level set's source) and occupancy
        ci, fx = base_frac(gx - 0.5, nx)
        cj, fy = base_frac(gy - 0.5, ny)
        ck, fz = base_frac(gz - 0.5, nz)
        for a in range(2):
            wx = fx if a else 1.0 - fx
            for b in range(2):
                wy = fy if b else 1.0 - fy
                for c in range(2):
                    wz = fz if c else 1.0 - fz
                    dens[t, ci + a, cj + b, ck + c] += wx * wy * wz * pmass
        ii = min(max(int(gx), 0), nx - 1)
        jj = min(max(int(gy), 0), ny - 1)
        kk = min(max(int(gz), 0), nz - 1)
        cnt[t, ii, jj, kk] += 1


@njit(parallel=True, cache=True)
def _reduce_faces(s, wgt, out, valid, lo, hi, axis):
    T = s.shape[0]
    i1 = hi[0] + (1 if axis == 0 else 0)
    j1 = hi[1] + (1 if axis == 1 else 0)
    k1 = hi[2] + (1 if axis == 2 else 0)
    for i in prange(lo[0], i1):
        for j in range(lo[1], j1):
            for k in range(lo[2], k1):
                sw = 0.0
                ww = 0.0
                for t in range(T):
                    sw += s[t, i, j, k]
                    ww += wgt[t, i, j, k]
                if ww > 1e-9:
                    out[i, j, k] = sw / ww
                    valid[i, j, k] = 1
                else:
                    out[i, j, k] = 0.0
                    valid[i, j, k] = 0


@njit(parallel=True, cache=True)
def _reduce_cells(dens, cnt, out_dens, out_cnt, lo, hi):
    T = dens.shape[0]
    for i in prange(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                d = 0.0
                c = 0
                for t in range(T):
                    d += dens[t, i, j, k]
                    c += cnt[t, i, j, k]
                out_dens[i, j, k] = d
                out_cnt[i, j, k] = c


@njit(parallel=True, cache=True)
def _splat_parallel(pos, vel, inv_dx, su, wu, sv, wv, sw, ww, dens, cnt, pmass):
    T = su.shape[0]
    n = pos.shape[0]
    for t in prange(T):
        _splat_range(pos, vel, (t * n) // T, ((t + 1) * n) // T, inv_dx, t,
                     su, wu, sv, wv, sw, ww, dens, cnt, pmass)


@njit(cache=True)
def _splat_serial(pos, vel, inv_dx, su, wu, sv, wv, sw, ww, dens, cnt, pmass):
    _splat_range(pos, vel, 0, pos.shape[0], inv_dx, 0, su, wu, sv, wv, sw, ww, dens, cnt, pmass)


def _p2g(splat, threads, pos, vel, dx, shape, lo, hi, out, pmass):
    nx, ny, nz = shape
    su = np.zeros((threads, nx + 1, ny, nz))
    wu = np.zeros_like(su)
    sv = np.zeros((threads, nx, ny + 1, nz))
    wv = np.zeros_like(sv)
    sw = np.zeros((threads, nx, ny, nz + 1))
    ww = np.zeros_like(sw)
    dens = np.zeros((threads, nx, ny, nz))
    cnt = np.zeros((threads, nx, ny, nz), dtype=np.int32)
    splat(pos, vel, 1.0 / dx, su, wu, sv, wv, sw, ww, dens, cnt, pmass)
    u, v, w, valid_u, valid_v, valid_w, density, count = out
    _reduce_faces(su, wu, u, valid_u, lo, hi, 0)
    _reduce_faces(sv, wv, v, valid_v, lo, hi, 1)
    _reduce_faces(sw, ww, w, valid_w, lo, hi, 2)
    _reduce_cells(dens, cnt, density, count, lo, hi)


def p2g(pos, vel, dx, shape, lo, hi, out, pmass=0.125):
    """Particles to grid over the active box [lo, hi) of cells (faces up to hi inclusive).

    ``out`` = (u, v, w, valid_u, valid_v, valid_w, density, count): face velocities
    (m/s, weighted averages), uint8 face masks of faces that received weight, the
    cell-centred particle volume fraction (each particle carries ``pmass`` cells of
    volume) and the int32 particle count per cell. Race-free: one buffer per thread.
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

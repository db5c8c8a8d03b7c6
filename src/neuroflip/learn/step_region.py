"""The network's step from the assembly to its pressure in one parallel region
(``sim.overlap``, a ``local`` network on the numba engine).

The step's serial pieces after the level set's seeds are the inside sweep (the network's
inputs read those distances), the assembly of the system and the position solve (MIC(0)
factor, PCG pass and finish). ``sim/overlap.py`` runs the sweep beside the position
solve, after the assembly and before the forward pass. Here one region runs:

- task 0: the assembly (``poisson.assemble_task``, after the numbering the caller did),
  the network's unit scale and its inputs' previous pressure, then the position solve
  (``overlap.position_task``);
- task 1: the inside sweep and the distances written into phi;
- then both: the network's forward pass (``cpu_mlp.local_block``), blocks taken from a
  shared counter, once the assembly and the sweep are done; the residual pass it reads
  first is run by whichever task gets there first.

Each piece is the kernel the step runs otherwise, on one thread: the same numbers (the
unit scale too: ``units.frame_scale`` sums as numpy does). A task never waits on work
that has not started: a task that finishes its own work before the other's inputs are
ready leaves the forward to the other, so the region finishes in any order of its
tasks (one thread running both in turn included). The sweep writes phi while task 0 may
read it; task 0 reads phi only where a FLUID cell and its AIR neighbour lie on two
sides of the surface (the ghost-fluid terms), that is at seeds, which the sweep leaves
as they are, and elsewhere only its sign, which the sweep does not change.
"""

from __future__ import annotations

import numpy as np
from numba import literally, njit, prange

from neuroflip.learn.cpu_mlp import BLOCK, local_block, local_block_buffers
from neuroflip.learn.features import local_residual
from neuroflip.learn.units import frame_scale
from neuroflip.sim.levelset import _write_signed, sweep_serial
from neuroflip.sim.overlap import position_task
from neuroflip.sim.poisson import assemble_task
from neuroflip.sim.sched import fetch_add, fetch_add_seq

_write_signed_serial = njit(_write_signed.py_func)  # (a task's: no nested team)

# the slots of the region's int64 ``sync`` array: the flags, then the block counter on a
# cache line of its own (the flags' readers do not stall its adds)
ASSEMBLED, SWEPT, RESIDUAL_CLAIMED, RESIDUAL_DONE, BLOCKS_DONE = range(5)
NEXT_BLOCK = 16
SYNC_SLOTS = 24
TAKE = 4  # forward blocks a task takes at a time


@njit(cache=True)
def _forward_share(sync, cells, nbr, lo, hi, flags, phi, r, diag, d_hat, pp, scale_out,
                   floor, W0, b0, Wh, bh, Wo, bo, out, ni, nh):
    """A task's share of the forward pass, where the assembly and the sweep are both done
    (else nothing: the task that finishes last does it all)."""
    if fetch_add_seq(sync, ASSEMBLED, 0) == 0 or fetch_add_seq(sync, SWEPT, 0) == 0:
        return
    n = cells.shape[0]
    scale = scale_out[0]  # (written before ASSEMBLED was set)
    inv_scale = np.float32(1.0 / scale)
    if fetch_add_seq(sync, RESIDUAL_CLAIMED, 1) == 0:
        for c in range(n):
            r[c] = local_residual(pp, nbr, diag, d_hat, inv_scale, c)
        fetch_add_seq(sync, RESIDUAL_DONE, 1)
    else:  # (the other task claimed it and is running it: no wait on work not started)
        while fetch_add_seq(sync, RESIDUAL_DONE, 0) == 0:
            pass
    A, H1, H2, h, ls, p0 = local_block_buffers(ni, nh)
    ran = _take_blocks(sync, cells, nbr, lo, hi, flags.reshape(-1), phi.reshape(-1),
                       flags.shape[1], flags.shape[2], r, diag, pp, inv_scale, floor, W0, b0,
                       Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni, nh)
    fetch_add_seq(sync, BLOCKS_DONE, ran)


# (no reference counting, numpy's error model: in a plain function, each call that
# local_block's inputs make with array arguments counted references, atomic adds, and
# the divisions checked their divisors: 1.55 -> 1.0 ms for the 794 blocks at R = 80 on
# one thread, where a parallel loop's body, compiled without either, takes 0.96. It
# allocates nothing: the caller's buffers. The same numbers.)
@njit(_nrt=False, error_model="numpy", cache=True)
def _take_blocks(sync, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor,
                 W0, b0, Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni, nh):
    """Forward blocks taken TAKE at a time from sync[NEXT_BLOCK] until none are left
    (``cpu_mlp.local_block`` each, into out); returns how many this task ran."""
    nblk = (cells.shape[0] + BLOCK - 1) // BLOCK
    ran = 0
    while True:  # (TAKE blocks a fetch: an atomic add a block cost 0.1-0.2 ms at R = 80)
        first = fetch_add(sync, NEXT_BLOCK, TAKE)
        if first >= nblk:
            break
        for blk in range(first, min(first + TAKE, nblk)):
            local_block(blk, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale,
                        floor, W0, b0, Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni,
                        nh)
            ran += 1
    return ran


@njit(cache=True)
def _assembly_and_position(flags, cells, index, lo, open_mask, u, v, w, dt_dx, ghost_phi,
                           theta_min, density, stiffness, nbr, diag, touches_air, d_hat,
                           source, label, singular, counts, meta, position, warm, x, negsrc,
                           tol, max_iters, precon, tau, sigma, it_out, finish, q_prev,
                           old_cells, du, dv, dw, dx, done, p_prev, pp, work, units_frame,
                           fixed_scale, scale_out, sync):
    """Task 0 of ``assemble_sweep_forward`` up to the forward pass. (A function of its
    own: in a parallel loop's body, numba hoists reads of an array that a call in the
    body writes, such as meta's, out of the loop.)"""
    n = cells.shape[0]
    assemble_task(flags, cells, index, lo, open_mask, u, v, w, dt_dx, ghost_phi, theta_min,
                  density, stiffness, nbr, diag, touches_air, d_hat, source, label, singular,
                  counts, meta)
    scale_out[0] = frame_scale(d_hat, work) if units_frame else fixed_scale
    for c in range(n):
        pp[c] = np.float32(p_prev[cells[c, 0], cells[c, 1], cells[c, 2]])
    solve = position and meta[2] != 0
    if solve:
        for c in range(n):
            negsrc[c] = -source[c]
            x[c] = q_prev[cells[c, 0], cells[c, 1], cells[c, 2]] if warm else 0.0
    fetch_add_seq(sync, ASSEMBLED, 1)
    if solve:
        m = meta[0]
        position_task(nbr, diag, source, x, tol, max_iters, precon, label, singular[:m],
                      counts[:m], meta[1] != 0, tau, sigma, it_out, negsrc, finish, warm,
                      q_prev, old_cells, cells, du, dv, dw, index, lo, dx, flags, open_mask,
                      ghost_phi, theta_min, done)


@njit(cache=True)
def _sweep_and_write(dist, state, dirty, rlo, rhi, band, phi, box_lo, ind, sync):
    """Task 1 of ``assemble_sweep_forward`` up to the forward pass."""
    sweep_serial(dist, state, dirty, rlo, rhi, band)
    _write_signed_serial(phi, box_lo, ind, dist)
    fetch_add_seq(sync, SWEPT, 1)


@njit(parallel=True, cache=True)
def assemble_sweep_forward(dist, state, dirty, rlo, rhi, band, box_lo, ind,
                           flags, cells, index, lo, hi, open_mask, u, v, w, dt_dx, phi,
                           ghost_phi, theta_min, density, stiffness, nbr, diag, touches_air,
                           d_hat, source, label, singular, counts, meta,
                           position, warm, x, negsrc, tol, max_iters, precon, tau, sigma,
                           it_out, finish, q_prev, old_cells, du, dv, dw, dx, done,
                           p_prev, pp, r, work, units_frame, fixed_scale, scale_out, floor,
                           W0, b0, Wh, bh, Wo, bo, out, sync, ni, nh):
    """The region (module docstring). Task 1: ``sweep_serial`` on (dist, state, dirty,
    rlo, rhi, band), then phi over the box at box_lo signed by ind. Task 0:
    ``assemble_task`` into (nbr .. meta); the unit scale into scale_out[0]
    (``units_frame``: the rms of d_hat, else ``fixed_scale``); pp = p_prev at the cells
    (float32); then, with ``position`` and a nonzero source (meta[2]), the position
    solve's ``position_task`` from x (q_prev at the cells with ``warm``, else 0) on
    A x = source, its residual against negsrc = -source. Then both: the network's
    pressure at every cell into out (sync[BLOCKS_DONE] counts the blocks done)."""
    literally(ni)
    literally(nh)
    for t in prange(2):
        if t == 1:
            _sweep_and_write(dist, state, dirty, rlo, rhi, band, phi, box_lo, ind, sync)
        else:
            _assembly_and_position(flags, cells, index, lo, open_mask, u, v, w, dt_dx,
                                   ghost_phi, theta_min, density, stiffness, nbr, diag,
                                   touches_air, d_hat, source, label, singular, counts, meta,
                                   position, warm, x, negsrc, tol, max_iters, precon, tau,
                                   sigma, it_out, finish, q_prev, old_cells, du, dv, dw, dx,
                                   done, p_prev, pp, work, units_frame, fixed_scale,
                                   scale_out, sync)
        _forward_share(sync, cells, nbr, lo, hi, flags, phi, r, diag, d_hat, pp, scale_out,
                       floor, W0, b0, Wh, bh, Wo, bo, out, ni, nh)

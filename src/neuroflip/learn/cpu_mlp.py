"""The folded pressure MLP's forward pass as one numba kernel for the CPU, fp32.

torch's fp32 path runs each linear layer as an MKL GEMM and each ReLU as another pass:
on the shipped network's 27-wide layers those passes over the (cells, 27) activations,
not the FLOPs, bound it (17-26% of the GEMM rate on this 2-core machine). Here each
thread takes blocks of BLOCK cells and runs every layer on the block with its
activations transposed, (width, BLOCK), in a few kB that stay in L1: a hidden layer's
outputs are computed three at a time for the BLOCK cells, as vectors of LANES cells (8,
AVX2; 16 where the CPU has AVX-512), nine (AVX2) or twelve independent multiply-add
chains over the layer's inputs (``sim.simd``'s intrinsic: LLVM's vectoriser made one or
two chains of the loop over one output, bound by the multiply-add's latency; 1.03-1.11 ->
0.65-0.68 ms for 19.2 k cells of the shipped network, the same numbers; 16 lanes: 0.29 ->
0.19 ms on an AVX-512 Zen 5, the same numbers again, since each lane does what it did in
a vector of 8), the bias and the ReLU applied in registers; the output layer is the same
intrinsic without the ReLU. The widths are literal arguments, so a kernel is compiled,
and cached, per network shape. The same weights and order of the sums as a plain loop,
one fused multiply-add a term, so it agrees with torch's to float32 round-off (not bit
for bit: MKL orders its sums its own way).

``_local_forward`` is the loop's kernel for a ``local`` network (``solver.fused_forward``):
each block's 21 inputs are built in its feature-major buffer (``features.local_cell``'s)
and the pressure formed from the output, so the (n, 21) inputs are never written out
and read back: 0.92 -> 0.70 ms at R = 80 and 5.09 -> 3.72 at 160 for features and
forward (``neuroflip-bench task=nn_speed``, 2026-12-20, Zen 5), the same numbers bit for
bit. Each block's seven residual inputs are divided by their cells' scales in vector
loops over the block (``features.local_cell_raw``, then ``local_scale``), not a scalar
chain a cell: 0.86-0.93 -> 0.53-0.75 ms for features and forward at 19k cells (an AVX2
EPYC, 2026-12-22), the same numbers again.

It takes the networks this project trains (``PressureMLP``: equal hidden widths, ReLU
between them, one linear output); ``supports`` says whether a folded network is one.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from numba import literally, njit, prange, types

from neuroflip.learn.features import (
    local_cell_raw,
    local_residual,
    local_scale,
    pressure_from_local,
)
from neuroflip.sim.simd import dense_relu_rows, float32_lanes

LANES = float32_lanes()  # float32 lanes of the CPU's vectors: 16 with AVX-512F, else 8
# cells a block: as many vectors a row as keep a group's accumulators (3 rows x the vectors),
# its inputs (the vectors) and its three weights in the CPU's vector registers: AVX-512 has
# 32 (4 vectors: 12 + 4 + 3; Zen 5: 64 cells 0.19 ms, 32 0.21, 48 0.19, against 0.29 with
# 8 lanes), AVX2 16 (3 vectors: 9 + 3 + 3; with 4 the 19 spill: 0.40-0.45 -> 0.35 ms for
# the layers of 19.2 k cells, an AVX2 EPYC, 2026-12-22; 2 vectors 0.40)
BLOCK = (4 if LANES == 16 else 3) * LANES


# a dense layer's outputs three (two, one) at a time, each as BLOCK // LANES vectors of
# LANES cells: 9 (AVX2) or 12 independent multiply-add chains for three rows (sim/simd.py)
_DENSE3 = dense_relu_rows(3, BLOCK, LANES)
_DENSE2 = dense_relu_rows(2, BLOCK, LANES)
_DENSE1 = dense_relu_rows(1, BLOCK, LANES)
_LINEAR1 = dense_relu_rows(1, BLOCK, LANES, relu=False)  # the output layer


@njit(inline="always", fastmath=True, cache=True)
def _dense_relu(W, bias, A, H, ni, nh):
    """H[:, b] = relu(W @ A[:, b] + bias) for the BLOCK cells of a block (flat,
    feature-major (ni, BLOCK) -> (nh, BLOCK)): the outputs in groups of three where nh
    allows (27: nine groups), else two, else one."""
    if nh % 3 == 0:
        for o in range(0, nh, 3):
            _DENSE3(W, bias, A, H, o, ni)
    elif nh % 2 == 0:
        for o in range(0, nh, 2):
            _DENSE2(W, bias, A, H, o, ni)
    else:
        for o in range(nh):
            _DENSE1(W, bias, A, H, o, ni)


@njit(inline="always", cache=True)
def layers(W0, b0, Wh, bh, Wo, bo, A, H1, H2, out, ni, nh):
    """The folded layers on one block of BLOCK cells held feature-major (A: flat (ni,
    BLOCK)): ni -> nh (ReLU), Wh.shape[0] layers nh -> nh (ReLU), nh -> 1 (Wo (1, nh), bo
    (1,)) into out (BLOCK,). H1, H2: (nh * BLOCK) scratch. Every layer is the dense
    intrinsic's, so the numbers do not depend on the caller's fastmath flags."""
    _dense_relu(W0, b0, A, H1, ni, nh)
    L = Wh.shape[0]
    for layer in range(L):
        if layer % 2 == 0:
            _dense_relu(Wh[layer], bh[layer], H1, H2, nh, nh)
        else:
            _dense_relu(Wh[layer], bh[layer], H2, H1, nh, nh)
    _LINEAR1(Wo, bo, H2 if L % 2 == 1 else H1, out, 0, nh)


@njit(inline="always", cache=True)
def _block_buffers(ni, nh):
    """A thread's (A, H1, H2, h) for ``layers``: the inputs (zeroed: a first, short
    block's other columns), two hidden layers' and the output's, one block each."""
    return (np.zeros(ni * BLOCK, np.float32), np.empty(nh * BLOCK, np.float32),
            np.empty(nh * BLOCK, np.float32), np.empty(BLOCK, np.float32))


@njit(parallel=True, fastmath=True, cache=True)
def _forward(x, W0, b0, Wh, bh, Wo, bo, out, T, ni, nh):
    """out[c] = the MLP of x[c] (float32 (n, ni) -> (n,)): ``layers`` on T threads, each a
    contiguous range of blocks."""
    literally(ni)
    literally(nh)
    n = x.shape[0]
    nblk = (n + BLOCK - 1) // BLOCK
    for t in prange(T):
        A, H1, H2, h = _block_buffers(ni, nh)
        for blk in range((t * nblk) // T, ((t + 1) * nblk) // T):
            c0 = blk * BLOCK
            m = min(BLOCK, n - c0)
            for b in range(m):  # (a last, short block's other columns: the last block's)
                for i in range(ni):
                    A[i * BLOCK + b] = x[c0 + b, i]
            layers(W0, b0, Wh, bh, Wo, bo, A, H1, H2, h, ni, nh)
            for b in range(m):
                out[c0 + b] = h[b]


@njit(parallel=True, cache=True)
def _local_forward(cells, nbr, lo, hi, flags, phi, pp, diag, d_hat, inv_scale, floor, r,
                   W0, b0, Wh, bh, Wo, bo, scale, out, T, ni, nh):
    """out[c] = a ``local`` network's pressure at FLUID cell c (float64), its inputs
    (``features.local_cell``, into each block's feature-major buffer) and layers
    (``layers``) in one kernel: ``features._local_inputs_live``, then ``_forward``, then
    ``features.local_pressure``, the same numbers (no fastmath here: the inputs' arithmetic
    is ``_local_inputs_live``'s; the layers' is the intrinsic's either way), without the
    (n, 21) inputs written out and read back."""
    literally(ni)
    literally(nh)
    n = cells.shape[0]
    for c in prange(n):
        r[c] = local_residual(pp, nbr, diag, d_hat, inv_scale, c)
    ny, nz = flags.shape[1], flags.shape[2]
    ff, pf = flags.reshape(-1), phi.reshape(-1)
    nblk = (n + BLOCK - 1) // BLOCK
    for t in prange(T):
        A, H1, H2, h, ls, p0 = local_block_buffers(ni, nh)
        for blk in range((t * nblk) // T, ((t + 1) * nblk) // T):
            local_block(blk, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor,
                        W0, b0, Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni, nh)


@njit(inline="always", cache=True)
def local_block_buffers(ni, nh):
    """A thread's buffers for ``local_block``: ``_block_buffers``' and the block's scales
    and previous pressures."""
    A, H1, H2, h = _block_buffers(ni, nh)
    return A, H1, H2, h, np.empty(BLOCK, np.float32), np.empty(BLOCK, np.float32)


@njit(inline="always", cache=True)
def local_block(blk, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, pp, inv_scale, floor, W0, b0,
                Wh, bh, Wo, bo, scale, out, A, H1, H2, h, ls, p0, ni, nh):
    """Block blk (cells blk BLOCK ..) of ``_local_forward``: its inputs, layers and
    pressures into out (r: every cell's residual, done before; ff, pf: the flat flags and
    phi; the buffers ``local_block_buffers``'). The same numbers on any thread."""
    n = cells.shape[0]
    c0 = blk * BLOCK
    m = min(BLOCK, n - c0)
    for b in range(m):
        ls[b] = local_cell_raw(c0 + b, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, A, b, BLOCK)
        p0[b] = np.float32(pp[c0 + b]) * inv_scale
    # (local_cell's scale and divisions, as vector loops over the block's cells: the same
    # float32 operations, each rounded as IEEE rounds it)
    for b in range(m):
        ls[b] = local_scale(ls[b], floor)
    for d in range(7):
        for b in range(m):
            A[d * BLOCK + b] = A[d * BLOCK + b] / ls[b]
    layers(W0, b0, Wh, bh, Wo, bo, A, H1, H2, h, ni, nh)
    for b in range(m):
        out[c0 + b] = pressure_from_local(h[b], ls[b], p0[b], scale)


def supports(layers) -> bool:
    """Whether FoldedMLP layers [(W, Wt, b, act)] are this kernel's shape: a first layer
    and any number of equal hidden layers with ReLU, then one linear output."""
    if len(layers) < 2:
        return False
    nh = layers[0][0].shape[0]
    *hidden, last = layers
    return (all(act is torch.relu_ and W.shape[0] == nh for W, _, _, act in hidden)
            and all(W.shape[1] == nh for W, _, _, _ in hidden[1:])
            and last[3] is None and tuple(last[0].shape) == (1, nh))


class CpuMLP:
    """Callable: float32 (n, in) numpy inputs, float32 (n,) out -> out (the folded
    layers' output, as FoldedMLP.layers_out)."""

    def __init__(self, layers):
        if not supports(layers):
            raise ValueError("the numba forward takes equal-width ReLU layers and one "
                             "linear output")
        f32 = [(W.detach().float().cpu().numpy(), b.detach().float().cpu().numpy())
               for W, _, b, _ in layers]
        self.W0, self.b0 = (np.ascontiguousarray(a) for a in f32[0])
        self.ni, self.nh = int(self.W0.shape[1]), int(self.W0.shape[0])
        hidden = f32[1:-1]
        self.Wh = np.ascontiguousarray(np.stack([W for W, _ in hidden]) if hidden else
                                       np.zeros((0, self.nh, self.nh), np.float32))
        self.bh = np.ascontiguousarray(np.stack([b for _, b in hidden]) if hidden else
                                       np.zeros((0, self.nh), np.float32))
        self.Wo = np.ascontiguousarray(f32[-1][0].reshape(1, self.nh))
        self.bo = np.ascontiguousarray(f32[-1][1].reshape(1))
        self._entry = None  # the compiled kernels, once the first call has made them
        self._local_entry = None

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        if x.shape[1] != self.ni:
            raise ValueError(f"inputs of {x.shape[1]} columns for a network of {self.ni}")
        if not x.shape[0]:
            return out
        self._run(_forward, "_entry", (np.ascontiguousarray(x, np.float32), *self._weights(),
                                       out, int(numba.get_num_threads()), self.ni, self.nh))
        return out

    def _weights(self):
        return self.W0, self.b0, self.Wh, self.bh, self.Wo, self.bo

    def _run(self, kernel, slot, args):
        """kernel(*args) through its compiled entry point, kept in attribute ``slot`` once
        the first call has compiled (or loaded from the cache) it for these widths."""
        entry = getattr(self, slot, None)
        if entry is not None:
            entry(*args)
            return
        kernel(*args)
        setattr(self, slot, _literal_entry(kernel, self.ni, self.nh))

    def run(self, kernel, slot, args):
        """``kernel(*args, ni, nh)`` (a kernel whose last two arguments are this network's
        literal widths, as ``_local_forward``'s: ``learn/step_region.py``'s region),
        through its compiled entry point kept in attribute ``slot``."""
        self._run(kernel, slot, (*args, self.ni, self.nh))

    def local_pressure(self, cells, nbr, lo, hi, flags, phi, pp, diag, d_hat, inv_scale,
                       floor, r, scale, out):
        """A ``local`` network's pressure (float64 (n,) into out) from the system's grids,
        its inputs built inside the kernel (``_local_forward``; the arguments are
        ``features.LocalInputs``')."""
        if not cells.shape[0]:
            return out
        self._run(_local_forward, "_local_entry",
                  (cells, nbr, lo, hi, flags, phi, pp, diag, d_hat, inv_scale, floor, r,
                   *self._weights(), float(scale), out, int(numba.get_num_threads()),
                   self.ni, self.nh))
        return out


def _literal_entry(kernel, ni, nh):
    """The compiled ``kernel`` (whose last two arguments are the literal widths) for
    widths (ni, nh), called without the dispatcher: a literal argument sends every
    dispatcher call through type inference again (120 ms a call here, against 2 ms of
    work). None if numba keeps its overloads otherwise."""
    want = (types.literal(ni), types.literal(nh))
    for sig, cres in kernel.overloads.items():
        if tuple(sig[-2:]) == want:
            return cres.entry_point
    return None

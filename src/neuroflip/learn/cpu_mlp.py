"""The folded pressure MLP's forward pass as one numba kernel for the CPU, fp32.

torch's fp32 path runs each linear layer as an MKL GEMM and each ReLU as another pass:
on the shipped network's 27-wide layers those passes over the (cells, 27) activations,
not the FLOPs, bound it (17-26% of the GEMM rate on this 2-core machine). Here each
thread takes blocks of BLOCK cells and runs every layer on the block with its
activations transposed, (width, BLOCK), in a few kB that stay in L1: a hidden layer's
outputs are computed three at a time for the BLOCK cells, as vectors of LANES cells (8,
AVX2; 16 where the CPU has AVX-512), twelve independent multiply-add chains over the
layer's inputs (``sim.simd``'s intrinsic: LLVM's vectoriser made one or two chains of
the loop over one output, bound by the multiply-add's latency; 1.03-1.11 -> 0.65-0.68 ms
for 19.2 k cells of the shipped network, the same numbers; 16 lanes: 0.29 -> 0.19 ms on
an AVX-512 Zen 5, the same numbers again, since each lane does what it did in a vector
of 8), the bias and the ReLU applied in registers. The
widths are literal arguments, so a kernel is compiled, and cached, per network shape.
The same weights and order of the sums as a plain loop, one fused multiply-add a term,
so it agrees with torch's to float32 round-off (not bit for bit: MKL orders its sums its
own way).

It takes the networks this project trains (``PressureMLP``: equal hidden widths, ReLU
between them, one linear output); ``supports`` says whether a folded network is one.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from numba import literally, njit, prange, types

from neuroflip.sim.simd import dense_relu_rows, float32_lanes

LANES = float32_lanes()  # float32 lanes of the CPU's vectors: 16 with AVX-512F, else 8
BLOCK = 4 * LANES  # cells a block: 4 vectors a row (AVX2: 16 and 64 measured slower; AVX-512,
# Zen 5: 64 0.19 ms, 32 0.21, 48 0.19, against 0.29 with 8 lanes)


# a dense layer's outputs three (two, one) at a time, each as 4 vectors of LANES cells:
# 12 independent multiply-add chains for three rows (sim/simd.py)
_DENSE3 = dense_relu_rows(3, BLOCK, LANES)
_DENSE2 = dense_relu_rows(2, BLOCK, LANES)
_DENSE1 = dense_relu_rows(1, BLOCK, LANES)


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


@njit(parallel=True, fastmath=True, cache=True)
def _forward(x, W0, b0, Wh, bh, wo, bo, out, T, ni, nh):
    """out[c] = the MLP of x[c] (float32 (n, ni) -> (n,)): ni -> nh (ReLU), Wh.shape[0]
    layers nh -> nh (ReLU), nh -> 1; T threads, each a contiguous range of blocks."""
    literally(ni)
    literally(nh)
    n = x.shape[0]
    nblk = (n + BLOCK - 1) // BLOCK
    L = Wh.shape[0]
    for t in prange(T):
        A = np.zeros(ni * BLOCK, np.float32)
        H1 = np.empty(nh * BLOCK, np.float32)
        H2 = np.empty(nh * BLOCK, np.float32)
        for blk in range((t * nblk) // T, ((t + 1) * nblk) // T):
            c0 = blk * BLOCK
            m = min(BLOCK, n - c0)
            for b in range(m):  # (a last, short block's other columns: the last block's)
                for i in range(ni):
                    A[i * BLOCK + b] = x[c0 + b, i]
            _dense_relu(W0, b0, A, H1, ni, nh)
            for layer in range(L):
                if layer % 2 == 0:
                    _dense_relu(Wh[layer], bh[layer], H1, H2, nh, nh)
                else:
                    _dense_relu(Wh[layer], bh[layer], H2, H1, nh, nh)
            h = H2 if L % 2 == 1 else H1
            for b in range(m):
                s = bo
                for i in range(nh):
                    s += wo[i] * h[i * BLOCK + b]
                out[c0 + b] = s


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
        self.wo = np.ascontiguousarray(f32[-1][0][0])
        self.bo = np.float32(f32[-1][1][0])
        self._entry = None  # the compiled kernel, once the first call has made it

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        if x.shape[1] != self.ni:
            raise ValueError(f"inputs of {x.shape[1]} columns for a network of {self.ni}")
        if not x.shape[0]:
            return out
        args = (np.ascontiguousarray(x, np.float32), self.W0, self.b0, self.Wh, self.bh,
                self.wo, self.bo, out, int(numba.get_num_threads()), self.ni, self.nh)
        if self._entry is not None:
            self._entry(*args)
            return out
        _forward(*args)  # compiles (or loads from the cache) the kernel for these widths
        self._entry = _literal_entry(self.ni, self.nh)
        return out


def _literal_entry(ni, nh):
    """The compiled ``_forward`` for literal widths (ni, nh), called without the dispatcher:
    a literal argument sends every dispatcher call through type inference again (120 ms
    a call here, against 2 ms of work). None if numba keeps its overloads otherwise."""
    want = (types.literal(ni), types.literal(nh))
    for sig, cres in _forward.overloads.items():
        if tuple(sig[-2:]) == want:
            return cres.entry_point
    return None

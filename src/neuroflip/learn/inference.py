"""The pressure MLP for inference in the loop: one pass over the cells, fp32 or bf16.

``PressureMLP`` normalises its input and scales its output around the linear layers;
here both are folded into the first and last layer (W' = W / std, b' = b - W' mean;
the last layer times p_scale), so the forward pass is the linear layers and their
activations only, run in blocks of ``chunk`` cells (a block's activations stay in
cache) into one preallocated output. In bf16 the folded weights and each block's
input are cast once (the native bf16 matmul of AMX / AVX512-BF16 CPUs, and of GPUs);
the output is read back as fp32. On the CPU, a linear layer and its ReLU run as one
oneDNN matmul with the bias and the ReLU as post-ops (``mkldnn._linear_pointwise``,
the kernel torch.compile's CPU backend emits for the same pattern) where this torch
has it: in bf16 here that saves a third of the forward pass, the separate bias and
ReLU passes over the activations. ``engine="numba"`` runs the fp32 layers as one
blocked kernel instead (``learn/cpu_mlp.py``), which the solver picks on the CPU.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

PAD = 1024  # block rows are padded to a multiple of this (see FoldedMLP._block)
ENGINES = ("torch", "numba")

# activations applied in place (the rest call their module)
_IN_PLACE = {nn.ReLU: torch.relu_, nn.Identity: None}


def _fused_linear_available(dtype) -> bool:
    try:
        x = torch.zeros(2, 3, dtype=dtype)
        torch.ops.mkldnn._linear_pointwise(x, torch.zeros(4, 3, dtype=dtype),
                                           torch.zeros(4, dtype=dtype), "relu", [], "")
        return True
    except (AttributeError, RuntimeError, NotImplementedError):
        return False


def fold(mlp) -> list[tuple[torch.Tensor, torch.Tensor, object]]:
    """[(W, b, activation)] of a PressureMLP with its normalisation folded in (fp32)."""
    mods = list(mlp.net)
    lins = [m for m in mods if isinstance(m, nn.Linear)]
    acts = [mods[mods.index(m) + 1] if mods.index(m) + 1 < len(mods) else None for m in lins]
    with torch.no_grad():
        std, mean = mlp.feat_std.float(), mlp.feat_mean.float()
        layers = []
        for n, (lin, act) in enumerate(zip(lins, acts)):
            W, b = lin.weight.detach().float().clone(), lin.bias.detach().float().clone()
            if n == 0:
                W = W / std
                b = b - W @ mean
            if n == len(lins) - 1:
                W, b = W * mlp.p_scale, b * mlp.p_scale
            layers.append((W, b, act))
    return layers


class FoldedMLP:
    """Callable: float32 (n, dim) numpy features -> float64 (n,) p_hat."""

    def __init__(self, mlp, dtype=torch.float32, device="cpu", chunk=16384, fused=None,
                 engine="torch"):
        self.dtype, self.device, self.chunk = dtype, device, max(1, int(chunk))
        if fused is None:
            fused = device == "cpu" and dtype == torch.bfloat16 and _fused_linear_available(dtype)
        self.fused = bool(fused)
        self.layers = []
        for W, b, act in fold(mlp):
            fn = _IN_PLACE.get(type(act), act) if act is not None else None
            # (weight as F.linear takes it, as addmm takes it, bias, activation)
            W = W.to(device, dtype)
            self.layers.append((W.contiguous(), W.t().contiguous(), b.to(device, dtype), fn))
        self._out = torch.empty(0)
        # engine numba: the fp32 layers as one blocked CPU kernel (learn/cpu_mlp.py)
        if engine not in ENGINES:
            raise ValueError(f"engine {engine!r}: one of {ENGINES}")
        self.cpu = None
        if engine == "numba":
            from neuroflip.learn.cpu_mlp import CpuMLP

            if dtype != torch.float32 or device != "cpu":
                raise ValueError("the numba engine runs fp32 on the CPU")
            self.cpu = CpuMLP(self.layers)
        self.engine = engine
        # model.target=delta: the change of p_prev (feature column 0) is predicted; local:
        # that change over the residual's local scale, from local_inputs (learn/model.py)
        self.skip = bool(getattr(mlp, "skip", False))
        self.local = bool(getattr(mlp, "local", False))

    def _layer(self, h, W, Wt, b, act):
        if self.fused and act is torch.relu_:
            return torch.ops.mkldnn._linear_pointwise(h, W, b, "relu", [], "")
        if self.fused and act is None:
            return torch.ops.mkldnn._linear_pointwise(h, W, b, "none", [], "")
        h = torch.addmm(b, h, Wt)
        if act is torch.relu_:
            return h.relu_()
        return h if act is None else act(h)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        xt = torch.from_numpy(x)
        scale = None
        if self.local:
            from neuroflip.learn.model import local_inputs

            with torch.inference_mode():
                xt, scale = local_inputs(xt)
        p = self.layers_out(xt).astype(np.float64)
        if scale is not None:
            p *= scale.numpy()
        if self.skip:
            p += x[:, 0]
        return p

    def layers_out(self, x) -> np.ndarray:
        """float32 (n,) output of the folded layers alone on float32 (n, in) inputs (a
        tensor or an array; ``local`` and ``skip`` are the caller's), in one buffer that
        the next call reuses."""
        xt = torch.from_numpy(x) if isinstance(x, np.ndarray) else x
        n = xt.shape[0]
        if self._out.shape[0] < n:
            self._out = torch.empty(int(n * 1.25) + 1, dtype=torch.float32)
        out = self._out[:n]
        if self.cpu is not None:
            return self.cpu(xt.numpy() if isinstance(xt, torch.Tensor) else x, out.numpy())
        with torch.inference_mode():
            for i in range(0, n, self.chunk):
                m = min(self.chunk, n - i)
                h = self._block(xt[i:i + m])
                for W, Wt, b, act in self.layers:
                    h = self._layer(h, W, Wt, b, act)
                out[i:i + m] = h[:m].reshape(-1).float().to("cpu")
        return out.numpy()

    def _block(self, x):
        """One block in the network's dtype, its rows padded up to a multiple of PAD:
        oneDNN builds a kernel per matrix shape, and the FLUID cell count changes every
        step (unpadded, bf16 in the loop spent more time making kernels than running
        them: 10 against 4 ms per frame at R = 48)."""
        m = x.shape[0]
        rows = -(-m // PAD) * PAD
        if self.dtype == torch.float32 and self.device == "cpu":
            return x  # (MKL's fp32 GEMM has no per-shape set-up)
        buf = torch.zeros(rows, x.shape[1], dtype=self.dtype, device=self.device)
        buf[:m] = x
        return buf

"""The numba forward pass (learn/cpu_mlp.py) against torch's layers, and in the loop."""

import numpy as np
import pytest
import torch

from neuroflip.learn.cpu_mlp import CpuMLP, supports
from neuroflip.learn.inference import FoldedMLP
from neuroflip.learn.model import PressureMLP
from neuroflip.learn.nn_solver import NNSolver
from neuroflip.pipeline.config import build_simulation
from neuroflip.sim.errors import ConfigError


def _net(dim, width, layers, activation="relu", seed=0):
    torch.manual_seed(seed)
    net = PressureMLP(dim, layers=layers, width_mult=(width + 0.5) / dim, activation=activation)
    with torch.no_grad():  # a normalisation and a scale to fold, as a trained one has
        net.feat_mean.uniform_(-1, 1)
        net.feat_std.uniform_(0.5, 2)
        net.p_scale.fill_(3.0)
    return net.eval()


@pytest.mark.parametrize("dim,width,layers", [(21, 27, 4), (21, 27, 2), (21, 27, 1),
                                              (9, 16, 3), (21, 28, 2), (7, 11, 2)])
def test_numba_forward_is_torchs_to_float32_round_off(dim, width, layers):
    """Hidden widths that take the dense intrinsic three rows at a time (27), two (16, 28)
    and one (11)."""
    net = _net(dim, width, layers)
    torch_fwd = FoldedMLP(net)
    numba_fwd = FoldedMLP(net, engine="numba")
    assert supports(torch_fwd.layers)
    rng = np.random.default_rng(layers)
    for n in (0, 1, 31, 32, 33, 1000, 5001):  # whole and short blocks
        x = rng.standard_normal((n, dim)).astype(np.float32)
        want = torch_fwd.layers_out(x).copy()
        got = numba_fwd.layers_out(x)
        assert got.dtype == np.float32 and got.shape == (n,)
        assert n == 0 or numba_fwd.cpu._entry is not None  # (the dispatcher bypassed)
        tol = 1e-5 * max(1.0, float(np.abs(want).max())) if n else 0
        np.testing.assert_allclose(got, want, rtol=0, atol=tol)


def test_other_networks_keep_torch():
    tanh = FoldedMLP(_net(21, 27, 4, activation="tanh"))
    assert not supports(tanh.layers)
    with pytest.raises(ValueError):
        CpuMLP(tanh.layers)
    with pytest.raises(ValueError):
        FoldedMLP(_net(21, 27, 2), dtype=torch.bfloat16, engine="numba")


def test_the_solver_picks_numba_on_the_cpu_and_says_so():
    assert NNSolver().engine == "numba"
    assert NNSolver(engine="torch").engine == "torch"
    with pytest.raises(ConfigError):
        NNSolver(engine="fast")


def test_numba_engine_keeps_the_frames(compose_sim_cfg):
    """A 20-frame run with the network: the same iterations, volume and energy curves
    with either engine (their pressures differ by float32 round-off)."""
    cfg = compose_sim_cfg("scene=dam_obstacles", "resolution=16")
    rows = {}
    for engine in ("numba", "torch"):
        sim = build_simulation(cfg, solver=NNSolver(warmup_frames=2, engine=engine))
        rows[engine] = [sim.advance_frame() for _ in range(20)]
    for a, b in zip(rows["numba"], rows["torch"]):
        assert a["solver_iters"] == b["solver_iters"]
        assert abs(a["volume_ratio"] - b["volume_ratio"]) < 1e-6
        assert abs(a["kinetic_energy"] - b["kinetic_energy"]) <= 1e-5 * a["kinetic_energy"]


def test_dense_rows_give_the_same_bits_in_vectors_of_8_and_16():
    """``simd.dense_relu_rows`` at 8 lanes (AVX2) and 16 (AVX-512: cpu_mlp takes the
    wider where the CPU has it): each lane's sums are the same, so the same bits; and
    relu(W a + b) to float32 round-off."""
    from numba import njit

    from neuroflip.sim.simd import dense_relu_rows

    block = 64
    kernels = {lanes: dense_relu_rows(3, block, lanes) for lanes in (8, 16)}

    def harness(dense):
        @njit
        def run(W, bias, A, H, ni):
            for o in range(0, W.shape[0], 3):
                dense(W, bias, A, H, o, ni)
        return run

    rng = np.random.default_rng(3)
    ni, nh = 21, 27
    W = rng.standard_normal((nh, ni)).astype(np.float32)
    bias = rng.standard_normal(nh).astype(np.float32)
    A = rng.standard_normal((ni, block)).astype(np.float32)
    out = {}
    for lanes, dense in kernels.items():
        H = np.full(nh * block, np.nan, np.float32)
        harness(dense)(W, bias, A.reshape(-1), H, ni)
        out[lanes] = H.reshape(nh, block)
    assert np.array_equal(out[8], out[16])
    want = np.maximum(W.astype(np.float64) @ A + bias[:, None], 0.0)
    np.testing.assert_allclose(out[16], want, rtol=1e-5, atol=1e-5)

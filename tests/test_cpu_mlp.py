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

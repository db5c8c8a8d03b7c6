"""The network in the loop: one feature path, the shipped network, bad checkpoints."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from neuroflip.learn.data import collate_frames, frame_sample
from neuroflip.learn.features import VARIANTS
from neuroflip.learn.model import load_pressure_module
from neuroflip.learn.nn_solver import DEFAULT_CHECKPOINT, NNSolver
from neuroflip.learn.operator import frame_system
from neuroflip.pipeline.config import build_simulation
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.simulation import RECORD_FIELDS

EXE = shutil.which("neuroflip-simulate") or os.path.join(os.path.dirname(sys.executable),
                                                          "neuroflip-simulate")


def test_shipped_network_exists_and_loads():
    assert DEFAULT_CHECKPOINT.is_file()
    m = load_pressure_module(str(DEFAULT_CHECKPOINT))
    # issue 13's `local`: the residual's shape and the geometry in, a homogeneous step out
    assert m.hparams.features == "beta2r" and m.hparams.target == "local"
    assert m.hparams.units == "frame"


def test_in_the_loop_prediction_matches_the_lightning_module(compose_sim_cfg, tmp_path):
    """The solver's features come from the live system; the module's from the frame record
    the same step writes. One feature path: the predictions agree."""
    solver = NNSolver(warmup_frames=2)
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver,
                           capture=RECORD_FIELDS)
    for _ in range(4):
        row = sim.advance_frame()
    assert row["solver_iters"] >= 1 and sim.last_result.iterations == 1  # a forward pass
    p_loop = sim.last_result.p
    # the same frame through the training path: record -> sample -> module
    arrays, attrs = sim.frame_record()
    module = load_pressure_module(str(DEFAULT_CHECKPOINT))
    hp = module.hparams
    sample = frame_sample(hp.features, arrays, attrs, units=hp.get("units", "p_hat"))
    batch = collate_frames([dict(sample, name="f")])
    with torch.inference_mode():
        p_module = module(batch["x"]).double().numpy()
    # the record holds the loop's pressure; the sample has it in the network's units
    s = sim.last_system
    c = s.cells - s.lo.astype(s.cells.dtype)
    np.testing.assert_allclose(arrays["p"][c[:, 0], c[:, 1], c[:, 2]], p_loop, rtol=1e-12)
    want = batch["p"].double().numpy()
    # beta2r's residual columns come from the record's float32 d_hat in training
    # (test_live_features_equal_the_frame_record_features): agreement to ~1e-5 of the scale
    np.testing.assert_allclose(p_module, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())


def test_warmup_frames_use_pcg(compose_sim_cfg):
    solver = NNSolver(warmup_frames=3)
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver)
    rows = [sim.advance_frame() for _ in range(5)]
    assert all(r["solver_residual"] <= 1e-5 for r in rows[:3])
    assert all(r["solver_iters"] == r["substeps"] for r in rows[3:])  # one pass per step


@pytest.mark.parametrize("guard, named", [({"max_residual": 1e-9}, "max_residual"),
                                           ({"max_courant": 1e-12}, "max_courant")])
def test_blow_up_stops_with_the_frame_named_or_falls_back(compose_sim_cfg, guard, named):
    """A prediction beyond either bound (the residual's, or solver.max_courant's on the
    largest face-velocity change) stops the run naming the frame and the bound, or is
    PCG's with fallback=pcg."""
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"),
                           solver=NNSolver(warmup_frames=1, **guard))
    sim.advance_frame()
    with pytest.raises(SimulationError, match=f"frame 2.*{named}"):
        sim.advance_frame()
    solver = NNSolver(warmup_frames=1, fallback="pcg", **guard)
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver)
    rows = [sim.advance_frame() for _ in range(3)]
    assert rows[-1]["pcg_fallbacks"] >= 1 and rows[-1]["solver_residual"] <= 1e-5


def test_face_change_bound_is_exact_on_a_chain():
    """max_face_change: FLUID-FLUID faces change by |p_n - p_c|; a cell's AIR faces by at
    most |p_c| times its summed AIR coupling (diag minus its FLUID neighbours)."""
    from neuroflip.sim.poisson import max_face_change

    n = 5
    nbr = np.full((n, 6), -1, dtype=np.int32)
    nbr[1:, 0] = np.arange(n - 1)
    nbr[:-1, 1] = np.arange(1, n)
    diag = np.array([1.0, 2.0, 2.0, 2.0, 2.0])  # the last cell: 1 FLUID face, 1 AIR face
    p = np.array([0.0, 0.1, 0.3, 0.2, 0.1])
    assert max_face_change(p, nbr, diag) == pytest.approx(0.2)
    diag[-1] = 1.0 + 1.0 / 0.05  # the surface 5% of the way to the AIR centre
    assert max_face_change(p, nbr, diag) == pytest.approx(0.1 * 20.0)
    assert max_face_change(np.zeros(0), nbr[:0], diag[:0]) == 0.0


def test_courant_guard_checks_its_bound_and_leaves_steps_under_it_alone(compose_sim_cfg):
    with pytest.raises(ConfigError, match="solver.max_courant"):
        NNSolver(max_courant=0)
    solver = NNSolver(warmup_frames=1, max_courant=1e9)  # a bound nothing reaches: no change
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver)
    rows = [sim.advance_frame() for _ in range(3)]
    assert rows[-1]["pcg_fallbacks"] == 0 and rows[-1]["solver_iters"] == rows[-1]["substeps"]


def test_bad_checkpoints_fail_before_the_simulation(tmp_path):
    with pytest.raises(ConfigError, match="solver.checkpoint"):
        NNSolver(checkpoint=tmp_path / "missing.ckpt")
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="readable checkpoint"):
        NNSolver(checkpoint=bad)
    with pytest.raises(ConfigError, match="solver.features"):
        NNSolver(features="beta1")


def test_simulate_with_the_shipped_network_cli(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([EXE, "solver=nn", "resolution=16", "frames=12", "progress=false",
                        "output.render_every=0", f"hydra.run.dir={out}"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    p = subprocess.run([EXE, "solver=nn", f"solver.checkpoint={tmp_path}/nope.ckpt",
                        "resolution=16", "frames=2", f"hydra.run.dir={tmp_path / 'r2'}"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "solver.checkpoint" in p.stderr
    assert not (tmp_path / "r2" / "metrics.csv").exists()


def test_hybrid_meets_the_tolerance_from_the_network_guess(compose_sim_cfg):
    from neuroflip.learn.nn_solver import HybridSolver
    from neuroflip.sim.solvers import PCGSolver

    sim = build_simulation(compose_sim_cfg("scene=dam_obstacles", "resolution=24"),
                           solver=HybridSolver(warmup_frames=2), capture=RECORD_FIELDS)
    rows = [sim.advance_frame() for _ in range(6)]
    assert all(r["solver_residual"] <= 1e-5 for r in rows)
    s = sim.last_system
    cold = PCGSolver().solve(s)
    hybrid = sim.solver.solve(s)
    assert hybrid.residual <= 1e-5 and hybrid.iterations <= cold.iterations


def test_warm_pcg_is_pcg_from_the_previous_pressure(compose_sim_cfg):
    from neuroflip.pipeline.config import solver_from_config

    solver = solver_from_config({"name": "warm_pcg", "tol": 1e-5})
    assert solver.warm_start and solver.name == "warm_pcg"
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver)
    rows = [sim.advance_frame() for _ in range(4)]
    assert all(r["solver_residual"] <= 1e-5 for r in rows)


def test_guard_corrects_steps_above_the_bound_and_counts_them(compose_sim_cfg):
    cfg = compose_sim_cfg("scene=dam_obstacles", "resolution=24", "solver=nn_guarded",
                          "solver.warmup_frames=2", "solver.max_residual=0.05")
    assert cfg.solver.fallback == "correct"
    sim = build_simulation(cfg)
    sim.snapshot_live = True  # last_system keeps its grids, for the solve below
    rows = [sim.advance_frame() for _ in range(6)]
    assert all(r["solver_residual"] <= 0.05 for r in rows)
    later = rows[2:]
    # the shipped network's raw residual is ~0.5: every later step needed a correction
    assert all(r["nn_corrections"] == r["substeps"] for r in later)
    assert all(r["solver_iters"] > r["substeps"] for r in later)  # 1 forward + PCG iterations
    assert all(r["pcg_fallbacks"] == 0 for r in rows)
    # a loose bound corrects nothing: the step is the forward pass alone
    loose = NNSolver(warmup_frames=0, max_residual=50.0, fallback="correct")
    r = loose.solve(sim.last_system)
    assert r.iterations == 1 and not r.corrected


def test_guard_catches_inputs_far_outside_the_training_range(compose_sim_cfg):
    """u* a thousand times larger than anything trained on (for a network that reads the
    pressure's level; model.target=local reads the residual's shape, the same at any
    scale): the prediction's residual is far off, the guard corrects it to the bound; a
    p_prev of NaN the same; an unguarded run stops naming the frame."""
    sim = build_simulation(compose_sim_cfg("scene=dam_obstacles", "resolution=24"),
                           solver=NNSolver(warmup_frames=0, max_residual=0.1, fallback="correct"),
                           capture=RECORD_FIELDS)
    sim.advance_frame()
    s = sim.last_system
    if sim.solver.module.hparams.get("target", "p") != "local":
        s.extras["u_star"] = 1e3 * s.extras["u_star"]
    raw = s.relative_residual(sim.solver.predict(s))
    r = sim.solver.solve(s)
    assert raw > 0.1 and r.corrected and r.residual <= 0.1
    s.extras["p_prev"] = np.full_like(s.extras["p_prev"], np.nan)
    assert not np.all(np.isfinite(sim.solver.predict(s)))
    r = sim.solver.solve(s)
    assert np.all(np.isfinite(r.p)) and r.corrected and r.residual <= 0.1
    with pytest.raises(SimulationError, match="frame"):
        NNSolver(warmup_frames=0, max_residual=0.1).solve(s)


@pytest.mark.parametrize("opts,key", [({"fallback": "retry"}, "solver.fallback"),
                                      ({"max_residual": 0}, "solver.max_residual")])
def test_bad_guard_options_are_refused(opts, key):
    with pytest.raises(ConfigError, match=key):
        NNSolver(**opts)


@pytest.mark.parametrize("name", ["nn_guarded", "nn", "hybrid", "pcg", "jacobi"])
def test_solver_conf_composes_like_hydra(compose_sim_cfg, name):
    from omegaconf import OmegaConf

    from neuroflip.pipeline.config import solver_conf

    hydra = OmegaConf.to_container(compose_sim_cfg(f"solver={name}").solver, resolve=True)
    assert solver_conf(name) == hydra


def test_bf16_forward_where_the_cpu_has_it(compose_sim_cfg):
    """solver.precision=bf16 runs the linear layers in bf16 where the CPU has native bf16
    (else it stays fp32, and says so); its pressure stays within 2% of fp32's."""
    from neuroflip.learn.nn_solver import native_bf16

    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"),
                           capture=RECORD_FIELDS)
    for _ in range(3):
        sim.advance_frame()
    s = sim.last_system.detached()
    s.frame = 10 ** 6
    p32 = NNSolver(precision="fp32").predict(s)
    nn16 = NNSolver(precision="bf16")
    assert nn16.precision == ("bf16" if native_bf16() else "fp32")
    p16 = nn16.predict(s)
    assert np.abs(p16 - p32).max() <= 0.02 * np.abs(p32).max()
    with pytest.raises(ConfigError, match="solver.precision"):
        NNSolver(precision="fp8")


@pytest.mark.parametrize("variant", ["beta", "beta1", "beta2", "beta2r"])
def test_live_features_equal_the_frame_record_features(compose_sim_cfg, variant):
    """The in-the-loop features, read in one pass from the simulator's grids, are the
    training features of the frame record the same step writes, bit for bit, next to
    obstacles and open sides too."""
    from neuroflip.learn.features import build_features, build_features_live

    got = {}

    class Probe(NNSolver):
        def _solve(self, system, x0):
            got["live"] = build_features_live(variant, system).copy()
            return self.pcg._solve(system, x0)

    sim = build_simulation(compose_sim_cfg("scene=dam_obstacles", "resolution=16"),
                           solver=Probe(warmup_frames=0), capture=RECORD_FIELDS)
    for _ in range(6):
        sim.advance_frame()
    arrays, attrs = sim.frame_record()
    s = sim.last_system
    cells = s.cells - s.lo.astype(s.cells.dtype)
    want = build_features(variant, cells, arrays, (s.nbr, s.diag, s.d_hat))
    assert got["live"].shape == want.shape and len(want) > 100
    np.testing.assert_array_equal(got["live"], want)  # bit for bit
    if variant == "beta2r":  # training's operator is the record's own: its float32 d_hat
        rec = frame_system(arrays["flags"], arrays["div"], attrs["border"],
                           arrays.get("diag"))
        np.testing.assert_array_equal(rec[0], cells)
        x = build_features(variant, cells, arrays, rec[1:])
        np.testing.assert_array_equal(x[:, :28], want[:, :28])
        scale = np.abs(want[:, 28:35]).max()
        np.testing.assert_allclose(x[:, 28:], want[:, 28:], rtol=0, atol=1e-5 * scale)
    assert sim.last_system.live is None  # the grids are the step's own


def test_iterations_feed_each_pass_its_predecessor_as_p_prev(compose_sim_cfg):
    """solver.iterations=2: the second forward pass reads the first one's pressure as
    p_prev (in the loop, from the grids, and on a kept system, from its crops), nothing
    else changes."""
    from neuroflip.learn.features import build_features
    from neuroflip.learn.units import to_units, unit_scale

    one, two = NNSolver(warmup_frames=0), NNSolver(warmup_frames=0, iterations=2)
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=two,
                           capture=RECORD_FIELDS)
    for _ in range(3):
        sim.advance_frame()
    assert sim.last_result.iterations == 2
    s = sim.last_system
    assert s.live is None  # a kept system: the crops' path
    p1 = one.predict(s)
    fields = {**s.box_fields(), "p_prev": s.to_box(p1)}
    x = build_features(one.variant, s.cells - s.lo.astype(s.cells.dtype), fields,
                       (s.nbr, s.diag, s.d_hat))
    scale = unit_scale(one.units, s.dt, s.dx, s.gravity, s.d_hat)  # the network's units
    to_units(x, one.variant, scale)
    with torch.inference_mode():
        want = one.module(torch.from_numpy(x)).double().numpy() * scale
    tol = {"rtol": 1e-5, "atol": 1e-6 * np.abs(want).max()}
    np.testing.assert_allclose(sim.last_result.p, want, **tol)  # the loop's (grids)
    np.testing.assert_allclose(two.predict(s), want, **tol)  # the crops'
    assert np.abs(want - p1).max() > 1e-3 * np.abs(p1).max()  # the second pass moved it
    with pytest.raises(ConfigError, match="solver.iterations"):
        NNSolver(iterations=0)


def test_local_target_is_homogeneous_in_the_residual_and_folds():
    """model.target=local: the change is positively homogeneous of degree 1 in the
    residual columns (a residual 200x the training's is no extrapolation), p_prev is added
    back, the pressure's level is not read; the folded forward gives the module's."""
    from neuroflip.learn.inference import FoldedMLP
    from neuroflip.learn.model import LOCAL_DIM, PressureMLP

    torch.manual_seed(0)
    mlp = PressureMLP(36, feat_mean=torch.randn(LOCAL_DIM), feat_std=torch.rand(LOCAL_DIM) + 0.5,
                      p_scale=2.0, target="local").eval()
    x = torch.randn(3000, 36) * 3
    with torch.inference_mode():
        d = mlp(x) - x[:, 0]
        y = x.clone()
        y[:, 28:35] *= 200.0
        np.testing.assert_allclose((mlp(y) - y[:, 0]).numpy(), 200.0 * d.numpy(), rtol=1e-4,
                                   atol=1e-3 * float(d.abs().max()))
        z = x.clone()
        z[:, [0, 1, 2, 19, 27]] += 50.0  # the pressure's level and d_hat: not read
        np.testing.assert_allclose((mlp(z) - z[:, 0]).numpy(), d.numpy(), rtol=1e-5,
                                   atol=1e-5)
        want = mlp(x).double().numpy()
    got = FoldedMLP(mlp, chunk=700)(x.numpy())
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5 * np.abs(want).max())
    with pytest.raises(ValueError, match="beta2r"):
        PressureMLP(28, target="local")


@pytest.mark.parametrize("activation", ["relu", "linear", "tanh", "relu_delta"])
def test_folded_forward_equals_the_module(activation):
    """The normalisation folded into the first layer and p_scale into the last give the
    module's output (fp32, any block size), with model.target=delta's p_prev added back
    too; bf16 (fused oneDNN layers where the CPU has it) stays within 2%."""
    from neuroflip.learn.inference import FoldedMLP
    from neuroflip.learn.model import PressureMLP

    torch.manual_seed(0)
    dim = 28
    if activation == "relu":  # the shipped network, whatever its inputs
        shipped = load_pressure_module(str(DEFAULT_CHECKPOINT))
        mlp, dim = shipped.net, VARIANTS[shipped.hparams.features]
    else:
        act, _, target = activation.partition("_")
        mlp = PressureMLP(28, act, feat_mean=torch.randn(28), feat_std=torch.rand(28) + 0.5,
                          p_scale=3.0, target=target or "p").eval()
        assert mlp.skip == (target == "delta")
    x = torch.randn(5000, dim) * 2
    with torch.inference_mode():
        want = mlp(x).double().numpy()
    scale = np.abs(want).max()
    for chunk in (700, 32768):
        got = FoldedMLP(mlp, chunk=chunk)(x.numpy())
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5 * scale)
    got16 = FoldedMLP(mlp, torch.bfloat16, chunk=700)(x.numpy())
    assert np.abs(got16 - want).max() <= 0.02 * scale


def test_fused_local_inputs_give_the_feature_path_frames(compose_sim_cfg):
    """solver.fused_inputs (default): a ``local`` network reads its 21 inputs in one kernel
    from the system, not through the 36 beta2r features, to_units and local_inputs. Its
    inputs differ from those only in the rounding of the residual's rms (torch sums the
    seven squares in another order): the pressure of one system agrees to float32
    round-off, over one pass and two, and a 24-frame run keeps the same volume and
    energy curves."""
    from neuroflip.learn.features import LocalInputs, build_features_live
    from neuroflip.learn.model import LOCAL_FLOOR, local_inputs
    from neuroflip.learn.units import to_units, unit_scale

    cfg = compose_sim_cfg("scene=dam_obstacles", "resolution=16")
    rows, kept = {}, {}
    for fused in (True, False):
        solver = NNSolver(warmup_frames=2, fused_inputs=fused)
        assert solver.fast == fused
        sim = build_simulation(cfg, solver=solver)
        sim.snapshot_live = True
        rows[fused] = [sim.advance_frame() for _ in range(24)]
        kept[fused] = sim.last_system
    for a, b in zip(rows[True], rows[False]):
        assert a["solver_iters"] == b["solver_iters"]
        assert abs(a["volume_ratio"] - b["volume_ratio"]) < 1e-7
        assert abs(a["kinetic_energy"] - b["kinetic_energy"]) <= 1e-6 * a["kinetic_energy"]
    s = kept[False]
    s.frame = 10 ** 6
    assert s.live is not None and s.n > 100
    fused, old = NNSolver(), NNSolver(fused_inputs=False)
    for it in (1, 2):
        fused.iterations = old.iterations = it
        want = old.predict(s)
        np.testing.assert_allclose(fused.predict(s), want, rtol=0,
                                   atol=1e-6 * np.abs(want).max())
    # the inputs themselves: the same columns, value for value but the rms's last bit
    scale = unit_scale(old.units, s.dt, s.dx, s.gravity, s.d_hat)
    x36 = to_units(build_features_live("beta2r", s), "beta2r", scale)
    want, want_scale = (t.numpy() for t in local_inputs(torch.from_numpy(x36)))
    got, got_scale, p0 = LocalInputs(LOCAL_FLOOR)(s, scale)
    np.testing.assert_array_equal(got[:, 7:], want[:, 7:])  # geometry: bit for bit
    np.testing.assert_array_equal(p0, x36[:, 0])
    np.testing.assert_allclose(got_scale, want_scale, rtol=3e-7)
    np.testing.assert_allclose(got[:, :7], want[:, :7], rtol=3e-7, atol=1e-6)
    assert NNSolver(fused_inputs=True, checkpoint=None).fast  # the shipped network: local


def test_named_networks_the_package_carries(tmp_path, monkeypatch):
    """solver.checkpoint=local56 / narrow28: the networks shipped before (56 wide until
    2026-12-17; 27 wide with four hidden layers until that day's issue-12 switch to two),
    carried beside the shipped one; a file of that name wins over the asset."""
    from neuroflip.learn.nn_solver import ASSETS, carried_networks, resolve_checkpoint

    assert resolve_checkpoint(None) == DEFAULT_CHECKPOINT
    assert carried_networks() == ["local56", "narrow28"]
    assert resolve_checkpoint("local56") == ASSETS / "nn_local56.ckpt"
    wide, narrow, shipped = (NNSolver(checkpoint="local56"), NNSolver(checkpoint="narrow28"),
                             NNSolver())
    linears = [[m.out_features for m in s.module.net.net if isinstance(m, torch.nn.Linear)]
               for s in (wide, narrow, shipped)]
    assert linears == [[56] * 4 + [1], [27] * 4 + [1], [27] * 2 + [1]]  # (27: 1.3333 x 21)
    assert wide.fast and narrow.fast and shipped.fast and wide.name == "nn:nn_local56"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "local56").write_text("not a checkpoint")
    assert resolve_checkpoint("local56").resolve() == (tmp_path / "local56").resolve()
    with pytest.raises(ConfigError, match="solver.checkpoint"):
        NNSolver(checkpoint="local56")  # the file here, not the asset
    with pytest.raises(ConfigError, match="solver.checkpoint"):
        NNSolver(checkpoint="no_such_network")


def test_inputs_inside_the_forward_kernel_give_the_same_pressure(compose_sim_cfg):
    """solver.fused_forward (default, numba engine): the ``local`` inputs built block by
    block inside the forward kernel (cpu_mlp._local_forward) give the two kernels'
    pressure bit for bit, over one pass and two, and the same frames."""
    cfg = compose_sim_cfg("scene=dam_obstacles", "resolution=16")
    rows, kept = {}, {}
    for fused in (True, False):
        solver = NNSolver(warmup_frames=2, fused_forward=fused)
        assert solver.fused_forward == fused and solver.engine == "numba"
        sim = build_simulation(cfg, solver=solver)
        sim.snapshot_live = True
        rows[fused] = [sim.advance_frame() for _ in range(12)]
        kept[fused] = sim
        assert solver.last_timing["fused"] == fused
    np.testing.assert_array_equal(kept[True].pos, kept[False].pos)
    assert [r["kinetic_energy"] for r in rows[True]] == [r["kinetic_energy"] for r in rows[False]]
    s = kept[False].last_system
    s.frame = 10 ** 6
    fused, two = NNSolver(), NNSolver(fused_forward=False)
    for it in (1, 2):
        fused.iterations = two.iterations = it
        np.testing.assert_array_equal(fused.predict(s), two.predict(s))
    assert not NNSolver(engine="torch").fused_forward  # (the numba engine's kernel)

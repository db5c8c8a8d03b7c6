"""Issue 13's learning path: gravity units, the mass fix, all substeps kept, the tank
family, data from the network's own loop (DAgger), the learning-rate schedule."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir

from neuroflip.io.dataset import FrameReader, index_config, list_sims
from neuroflip.learn.data import collate_frames, frame_sample
from neuroflip.learn.features import VARIANTS, feature_names
from neuroflip.learn.model import PressureModule, load_pressure_module
from neuroflip.learn.nn_solver import DEFAULT_CHECKPOINT, NNSolver
from neuroflip.learn.units import pressure_columns, unit_scale
from neuroflip.pipeline.config import CONF_DIR, build_simulation
from neuroflip.pipeline.train import TrainConfigError, train
from neuroflip.sim.families import make_scene
from neuroflip.sim.scene import SceneSpec
from neuroflip.sim.simulation import RECORD_FIELDS

BIN = os.path.dirname(sys.executable)
GEN = shutil.which("neuroflip-generate") or os.path.join(BIN, "neuroflip-generate")
DATA = shutil.which("neuroflip-data") or os.path.join(BIN, "neuroflip-data")


def generate(tmp, name, *args):
    out = tmp / f"{name}.h5"
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", f"hydra.run.dir={tmp / name}",
                        "progress=false", *args], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def substeps_data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("substeps")
    return generate(tmp, "all", "preset.substeps=all"), generate(tmp, "last")


def test_pressure_columns_are_the_pressure_like_features():
    for variant in VARIANTS:
        names = feature_names(variant)
        got = {names[c] for c in pressure_columns(variant)}
        want = {n for n in names if n.startswith(("p_prev", "div", "d_speed2", "r_prev"))}
        assert got == want


def test_gravity_units_make_hydrostatic_pressure_a_depth_in_cells(compose_sim_cfg):
    """A resting tank's PCG pressure in gravity units is its depth in cells, whatever dt."""
    sim = build_simulation(compose_sim_cfg("scene=hydrostatic", "resolution=16"),
                           capture=RECORD_FIELDS)
    for _ in range(3):
        sim.advance_frame()
    arrays, attrs = sim.frame_record()
    s = unit_scale("gravity", attrs["dt"], attrs["dx"], attrs["gravity"])
    assert s == pytest.approx(9.81 * attrs["dt"] ** 2 / attrs["dx"])
    raw = frame_sample("beta2", arrays, attrs)
    g = frame_sample("beta2", arrays, attrs, units="gravity")
    np.testing.assert_allclose(g["p"], raw["p"] / s, rtol=1e-6)
    np.testing.assert_allclose(g["div"], raw["div"] / s, rtol=1e-6)
    cols = pressure_columns("beta2")
    other = np.setdiff1d(np.arange(raw["x"].shape[1]), cols)
    np.testing.assert_array_equal(g["x"][:, other], raw["x"][:, other])
    np.testing.assert_allclose(g["x"][:, cols], raw["x"][:, cols] / s, rtol=1e-6, atol=1e-12)
    # the bottom cell's pressure is its depth in cells: 0.5 m of water, its centre half a
    # cell above the floor
    want = 0.5 / attrs["dx"] - 0.5
    assert float(np.max(g["p"])) == pytest.approx(want, abs=0.1)


@pytest.mark.parametrize("units,features,target", [("gravity", "beta2", "p"),
                                                    ("frame", "beta2", "p"),
                                                    ("frame", "beta2r", "delta")])
def test_network_in_its_units_in_the_loop_matches_training_path(compose_sim_cfg, tmp_path,
                                                                units, features, target):
    """A checkpoint in gravity or frame units (and one with the residual features and
    the delta target): the loop divides its inputs and multiplies its output by the scale
    exactly as training's samples do."""
    torch.manual_seed(0)
    m = PressureModule(features=features, units=units, target=target)
    ckpt = tmp_path / "g.ckpt"
    torch.save({"hyper_parameters": dict(m.hparams), "state_dict": m.state_dict()}, ckpt)
    solver = NNSolver(checkpoint=str(ckpt), warmup_frames=2, max_residual=1e9)
    assert solver.units == units
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver,
                           capture=RECORD_FIELDS)
    for _ in range(3):
        sim.advance_frame()
    arrays, attrs = sim.frame_record()
    s = unit_scale(units, attrs["dt"], attrs["dx"], attrs["gravity"], sim.last_system.d_hat)
    assert s != 1.0
    sample = frame_sample(features, arrays, attrs, units=units)
    np.testing.assert_allclose(sample["div"] * s, sim.last_system.d_hat, rtol=1e-6)
    batch = collate_frames([dict(sample, name="f")])
    with torch.inference_mode():
        p_module = load_pressure_module(str(ckpt))(batch["x"]).double().numpy() * s
    np.testing.assert_allclose(sim.last_result.p, p_module, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("mode", ["shift", "surface"])
def test_mass_fix_zeroes_each_open_regions_net_flux(compose_sim_cfg, mode):
    sim = build_simulation(compose_sim_cfg("scene=two_balls", "resolution=16"),
                           capture=RECORD_FIELDS)
    sim.advance_frame()
    s = sim.last_system
    rng = np.random.default_rng(0)
    p = sim.last_result.p + 0.1 * rng.standard_normal(s.n) * np.abs(sim.last_result.p).max()
    q = p.copy()
    shift = s.conserve_volume(q, mode)
    r = s.d_hat - s.laplacian(q)
    air = s.diag - (s.nbr >= 0).sum(axis=1)  # each cell's AIR coupling
    for region in range(len(s.counts)):
        cells = s.label == region
        if s.singular[region]:
            assert abs(q[cells].mean()) < 1e-12
            continue
        assert abs(r[cells].sum()) <= 1e-10 * np.abs(s.d_hat).sum()
        if mode == "shift":
            np.testing.assert_allclose(q[cells] - p[cells], shift[region])  # one constant
        else:  # each surface cell passes the same flux change; the interior untouched
            surf = cells & (air > 0.5)
            np.testing.assert_allclose((q - p)[surf] * air[surf], shift[region])
            np.testing.assert_array_equal(q[cells & ~surf], p[cells & ~surf])
    before = s.d_hat - s.laplacian(p)
    assert abs(before.sum()) > 1e3 * abs(r.sum())


def test_mass_fix_modes_parse():
    from neuroflip.sim.errors import ConfigError
    from neuroflip.sim.poisson import mass_fix_mode

    assert [mass_fix_mode(v) for v in (False, None, "false", True, "true", "shift",
                                       "surface")] == [None, None, None, "shift", "shift",
                                                       "shift", "surface"]
    with pytest.raises(ConfigError, match="solver.mass_fix"):
        mass_fix_mode("bogus")


def test_mass_fix_in_the_loop(compose_sim_cfg):
    solver = NNSolver(warmup_frames=1, mass_fix=True)
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver)
    for _ in range(3):
        sim.advance_frame()
    s = sim.last_system
    r = s.d_hat - s.laplacian(sim.last_result.p)
    for region in np.flatnonzero(~s.singular):
        assert abs(r[s.label == region].sum()) <= 1e-9 * max(np.abs(s.d_hat).sum(), 1e-30)


def test_all_substeps_are_stored_and_meet_the_tolerance(substeps_data):
    every, last = substeps_data
    sims_all, sims_last = list_sims(every), list_sims(last)
    n_all = sum(len(s.frames) for s in sims_all)
    n_last = sum(len(s.frames) for s in sims_last)
    assert n_all > n_last  # the same simulations, several substeps per stored frame
    reader = FrameReader()
    for s_all, s_last in zip(sims_all, sims_last):
        assert all("_" in f for f in s_all.frames)
        # the last substep of each stored frame is the record the paper's setting keeps
        for f in s_last.frames:
            subs = sorted(x for x in s_all.frames if x.startswith(f + "_"))
            assert subs, (s_all.name, f)
            a, _ = reader.read(s_all, subs[-1], ("p",))
            b, _ = reader.read(s_last, f, ("p",))
            np.testing.assert_array_equal(a["p"], b["p"])
    c = subprocess.run([DATA, "check", str(every), "--no-progress"], capture_output=True,
                       text=True)
    assert c.returncode == 0, c.stdout + c.stderr


def test_tank_family_is_deterministic_and_valid():
    for seed in range(12):
        a = make_scene("tank", seed, 24, 10)
        assert a == make_scene("tank", seed, 24, 10)
        SceneSpec.from_dict(a)
    motions = [make_scene("tank", s, 24, 10)["motion"] for s in range(40)]
    assert any(m is None for m in motions) and any(m is not None for m in motions)


def test_dagger_data_holds_the_networks_states_with_pcg_targets(tmp_path):
    out = generate(tmp_path, "dagger", "driver.name=nn", f"driver.checkpoint={DEFAULT_CHECKPOINT}",
                   "driver.warmup_frames=2", "preset.frames=12",
                   "preset.families=[free_fall]", "driver.fallback=pcg")
    cfg = yaml.safe_load(index_config(out))
    assert cfg["driver"]["name"] == "nn" and cfg["driver"]["fallback"] == "pcg"
    sims = list_sims(out)
    assert sims and all(s.frames for s in sims)
    c = subprocess.run([DATA, "check", str(out), "--no-progress"], capture_output=True,
                       text=True)
    assert c.returncode == 0, c.stdout + c.stderr  # every target is PCG's, at tolerance
    # after the warm-up the states are the network's: p_prev is not PCG's previous solve
    reader = FrameReader()
    a, _ = reader.read(sims[0], sims[0].frames[-1], ("p", "p_prev", "flags"))
    fluid = a["flags"] == 1
    assert np.abs(a["p_prev"][fluid] - a["p"][fluid]).max() > 1e-4 * np.abs(a["p"]).max()
    # a dataset made by PCG is a different dataset: refused without overwrite
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", "preset.frames=12",
                        "preset.families=[free_fall]", f"hydra.run.dir={tmp_path / 'again'}",
                        "progress=false"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "driver" in p.stderr


def test_cosine_schedule_and_gravity_units_train(substeps_data, tmp_path):
    every, _ = substeps_data
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[
            f"data.path={every}", f"run_dir={tmp_path}", "data.num_workers=0",
            "trainer.max_epochs=3", "+trainer.limit_train_batches=3",
            "+trainer.limit_val_batches=2", "+trainer.limit_test_batches=2",
            "trainer.enable_progress_bar=false", "trainer.log_every_n_steps=1",
            "model.units=gravity", "model.lr_schedule=cosine", "data.p_prev_noise=0.05",
            "callbacks.model_checkpoint.monitor=val/rel_residual"])
    out = train(cfg, tmp_path)
    assert np.isfinite(out["metrics"]["test/rel_residual"])
    ck = torch.load(out["last_checkpoint"], weights_only=False)
    assert ck["hyper_parameters"]["units"] == "gravity"
    lr = ck["optimizer_states"][0]["param_groups"][0]["lr"]
    assert lr < 1e-3  # annealed from model.lr
    assert ck["lr_schedulers"]  # resumable: the schedule's state is in last.ckpt


@pytest.mark.parametrize("noise_of", ["p", "change"])
def test_p_prev_noise_is_a_share_of_p_or_of_the_change(substeps_data, noise_of):
    """data.p_prev_noise_of: the noise on p_prev is that share of the frame's rms p, or of
    its rms change p - p_prev (what a delta network predicts)."""
    from neuroflip.io.dataset import FrameReader, list_sims

    every, _ = substeps_data
    sim = next(s for s in list_sims(every) if s.split == "train")
    arrays, attrs = FrameReader().read(sim, sim.frames[len(sim.frames) // 2])
    clean = frame_sample("beta2", arrays, attrs)
    noisy = frame_sample("beta2", arrays, attrs, p_prev_noise=0.1,
                         rng=np.random.default_rng(0), noise_of=noise_of)
    added = noisy["x"][:, 0].astype(np.float64) - clean["x"][:, 0]
    p = clean["p"].astype(np.float64)
    ref = p if noise_of == "p" else p - clean["x"][:, 0]
    assert len(p) > 100
    assert np.std(added) == pytest.approx(0.1 * np.sqrt(np.mean(ref * ref)), rel=0.2)
    with pytest.raises(ValueError, match="p_prev_noise_of"):
        frame_sample("beta2", arrays, attrs, p_prev_noise=0.1, noise_of="bogus")


@pytest.mark.parametrize("target", ["delta", "local"])
def test_delta_target_with_residual_features_trains(substeps_data, tmp_path, target):
    """features=beta2r, model.target=delta (or local): it trains, the checkpoint keeps
    both, and the loaded network adds p_prev back (its layers' output is the change)."""
    every, _ = substeps_data
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[
            f"data.path={every}", f"run_dir={tmp_path}", "data.num_workers=0",
            "trainer.max_epochs=1", "+trainer.limit_train_batches=3",
            "+trainer.limit_val_batches=2", "+trainer.limit_test_batches=2",
            "trainer.enable_progress_bar=false", "features=beta2r", f"model.target={target}",
            "data.p_prev_noise=0.1", "data.p_prev_noise_of=change", "model.units=frame"])
    out = train(cfg, tmp_path)
    assert np.isfinite(out["metrics"]["test/rel_residual"])
    assert out["hparams"]["p_prev_noise_of"] == "change"
    m = load_pressure_module(out["last_checkpoint"])
    assert m.hparams.target == target and m.net.skip and m.net.local == (target == "local")
    x = torch.randn(10, 36)
    with torch.inference_mode():
        if target == "delta":
            assert m.net.feat_mean.numel() == 36
            base = m.net.net((x - m.net.feat_mean) / m.net.feat_std).squeeze(-1) * m.net.p_scale
            assert torch.allclose(m(x), base + x[:, 0])
        else:
            assert m.net.feat_mean.numel() == 21 and np.isfinite(float(m.net.p_scale))
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        bad = compose("train", overrides=[f"data.path={every}", "model.target=bogus"])
        bad2 = compose("train", overrides=[f"data.path={every}", "model.target=local"])
    with pytest.raises(TrainConfigError, match="model.target"):
        train(bad, tmp_path)
    with pytest.raises(TrainConfigError, match="beta2r"):
        train(bad2, tmp_path)


def test_train_sims_subset_takes_families_in_turn():
    """data.train_sims (the data-scale curve): the first N training simulations, one
    family after the other, the validation and test splits whole."""
    from pathlib import Path

    from neuroflip.io.dataset import SimInfo
    from neuroflip.learn.data import DatasetError, subset_train_sims

    sims = [SimInfo(Path(f"{f}_{i}.h5"), f"{f}_{i}", f, i, "train" if i < 3 else "val")
            for f in ("free_fall", "dam_break", "tank") for i in range(4)]
    keep = subset_train_sims(sims, 4)
    train = [s.name for s in keep if s.split == "train"]
    assert sorted(train) == ["dam_break_0", "dam_break_1", "free_fall_0", "tank_0"]
    assert sum(s.split == "val" for s in keep) == 3
    assert len(subset_train_sims(sims, 100)) == len(sims)
    with pytest.raises(DatasetError):
        subset_train_sims(sims, 0)


def test_frame_normalised_loss_weighs_frames_by_relative_error():
    """loss.normalize=frame: a frame scaled by any factor (target, d_hat and prediction
    alike) contributes the same L_p and L_d; the relative residual is L_d's frame mean."""
    from neuroflip.learn.model import frame_losses

    g = torch.Generator().manual_seed(0)
    n = 50
    nbr = torch.full((n, 6), -1, dtype=torch.int64)
    nbr[1:, 0] = torch.arange(n - 1)
    nbr[:-1, 1] = torch.arange(1, n)
    diag = torch.full((n,), 6.0)
    p, div, pred = (torch.randn(n, generator=g, dtype=torch.float64) for _ in range(3))

    def batch(c):
        return {"p": c * p, "div": c * div, "nbr": nbr, "diag": diag,
                "frame": torch.zeros(n, dtype=torch.int64)}

    a = frame_losses(pred, batch(1.0), "frame")
    b = frame_losses(1e3 * pred, batch(1e3), "frame")
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y)
    torch.testing.assert_close(a[1].mean().sqrt(), a[2][0])
    raw = frame_losses(1e3 * pred, batch(1e3))
    torch.testing.assert_close(raw[0], 1e6 * a[0] * (p ** 2).mean())
    with pytest.raises(ValueError):
        frame_losses(pred, batch(1.0), "cells")


def test_volume_term_is_the_net_flux_through_the_surface():
    """loss.w_v's term: a closed chain (Neumann ends) has zero summed residual for any
    prediction; with an AIR face at one end the summed residual is the flux the
    prediction passes through it, sum(d) + p_end, and the term is its square per cell."""
    from neuroflip.learn.model import frame_losses

    g = torch.Generator().manual_seed(1)
    n = 40
    nbr = torch.full((n, 6), -1, dtype=torch.int64)
    nbr[1:, 0] = torch.arange(n - 1)
    nbr[:-1, 1] = torch.arange(1, n)
    closed = torch.full((n,), 2.0, dtype=torch.float64)
    closed[0] = closed[-1] = 1.0
    div = torch.randn(n, generator=g, dtype=torch.float64)
    pred = torch.randn(n, generator=g, dtype=torch.float64)
    frame = torch.zeros(n, dtype=torch.int64)
    b = {"p": pred, "div": div - div.mean(), "nbr": nbr, "diag": closed, "frame": frame}
    assert float(frame_losses(pred, b)[3][0]) < 1e-20
    opened = closed.clone()
    opened[-1] += 1.0  # an AIR neighbour (p = 0) beyond the last cell
    b = {"p": pred, "div": div, "nbr": nbr, "diag": opened, "frame": frame}
    lv = frame_losses(pred, b)[3]
    torch.testing.assert_close(lv[0], (div.sum() + pred[-1]) ** 2 / n)


def test_volume_term_trains_and_is_kept_in_the_checkpoint(substeps_data, tmp_path):
    every, _ = substeps_data
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[
            f"data.path={every}", f"run_dir={tmp_path}", "data.num_workers=0",
            "trainer.max_epochs=1", "+trainer.limit_train_batches=3",
            "+trainer.limit_val_batches=2", "+trainer.limit_test_batches=2",
            "trainer.enable_progress_bar=false", "loss.w_v=0.5"])
    out = train(cfg, tmp_path)
    assert np.isfinite(out["metrics"]["val/L_v"]) and out["hparams"]["w_v"] == 0.5
    assert load_pressure_module(out["last_checkpoint"]).hparams.w_v == 0.5
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        bad = compose("train", overrides=[f"data.path={every}", f"run_dir={tmp_path}",
                                          "loss.w_v=-1"])
    with pytest.raises(TrainConfigError):
        train(bad, tmp_path)


def test_driver_courant_guard_is_part_of_the_datasets_identity_only_when_set():
    from omegaconf import OmegaConf

    from neuroflip.pipeline.generate import driver_config

    base = {"name": "nn", "checkpoint": str(DEFAULT_CHECKPOINT), "fallback": "pcg"}
    off = driver_config(OmegaConf.create({"driver": {**base, "max_courant": None}}))
    assert "max_courant" not in off  # datasets made before the key agree
    on = driver_config(OmegaConf.create({"driver": {**base, "max_courant": 2.0}}))
    assert on["max_courant"] == 2.0

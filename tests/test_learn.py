"""Learning: features, the operator behind L_d, the network, training runs and sweeps."""

import json
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from neuroflip.io.dataset import DatasetError, FrameReader, list_sims
from neuroflip.learn.data import FrameDataModule, collate_frames, frame_sample
from neuroflip.learn.features import VARIANTS, build_features, feature_names
from neuroflip.learn.model import PressureMLP, frame_losses, n_parameters
from neuroflip.learn.operator import apply_L, frame_system
from neuroflip.pipeline.config import CONF_DIR
from neuroflip.pipeline.train import TrainConfigError, train

BIN = os.path.dirname(sys.executable)
GEN = shutil.which("neuroflip-generate") or os.path.join(BIN, "neuroflip-generate")
TRAIN = shutil.which("neuroflip-train") or os.path.join(BIN, "neuroflip-train")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("learn")
    out = tmp / "tiny.h5"
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", f"hydra.run.dir={tmp / 'gen'}",
                        "progress=false"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return out


def _frame(tiny, k=0):
    sims = list_sims(tiny)
    sim = next(s for s in sims if s.split == "train")
    return FrameReader().read(sim, sim.frames[k])


def train_cfg(tmp_path, data, *overrides):
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return compose("train", overrides=[
            f"data.path={data}", f"run_dir={tmp_path}", "data.num_workers=0",
            "trainer.max_epochs=1", "+trainer.limit_train_batches=3",
            "+trainer.limit_val_batches=2", "+trainer.limit_test_batches=2",
            "trainer.enable_progress_bar=false", "trainer.log_every_n_steps=1", *overrides])


def test_a_loader_worker_gives_the_in_process_batches(tiny):
    """data.num_workers=0 is the default (faster on this 2-core machine); the worker path
    (spawned, numba and torch single-threaded) still yields the same frames, bit for bit."""
    def batches(workers):
        dm = FrameDataModule(str(tiny), "beta2r", num_workers=workers, shuffle=False)
        dm.setup()
        return [b for _, b in zip(range(3), dm.train_dataloader())]

    for a, b in zip(batches(0), batches(1), strict=True):
        assert a["names"] == b["names"]
        for k in ("x", "p", "div", "nbr", "diag", "frame"):
            assert torch.equal(a[k], b[k]), k


def test_feature_dimensions(tiny):
    arrays, attrs = _frame(tiny)
    cells, nbr, diag, d = frame_system(arrays["flags"], arrays["div"], attrs["border"])
    for v, dim in (("beta", 19), ("beta1", 30), ("beta2", 28), ("beta2r", 36)):
        x = build_features(v, cells, arrays, (nbr, diag, d))
        assert x.shape == (len(cells), dim) == (len(cells), VARIANTS[v])
        assert len(feature_names(v)) == dim and np.isfinite(x).all()


def test_residual_features_are_the_residual_of_p_prev(tiny):
    """beta2r's extra columns: d_hat - L p_prev at the cell and at each FLUID neighbour
    (0 elsewhere) and the diagonal; with p_prev replaced by the frame's own solution the
    residual columns vanish (to PCG's tolerance)."""
    arrays, attrs = _frame(tiny, 2)
    cells, nbr, diag, d = frame_system(arrays["flags"], arrays["div"], attrs["border"],
                                       arrays.get("diag"))
    x = build_features("beta2r", cells, arrays, (nbr, diag, d))
    np.testing.assert_array_equal(x[:, :28], build_features("beta2", cells, arrays))
    pp = arrays["p_prev"][cells[:, 0], cells[:, 1], cells[:, 2]].astype(np.float32)
    r = d - apply_L(torch.from_numpy(pp.astype(np.float64)), torch.from_numpy(nbr).long(),
                    torch.from_numpy(diag)).numpy()
    np.testing.assert_allclose(x[:, 28], r, rtol=1e-5, atol=1e-6 * np.abs(r).max())
    for q in range(6):
        has = nbr[:, q] >= 0
        np.testing.assert_array_equal(x[has, 29 + q], x[nbr[has, q], 28])
        assert (x[~has, 29 + q] == 0).all()
    np.testing.assert_array_equal(x[:, 35], diag.astype(np.float32))
    solved = {**arrays, "p_prev": arrays["p"]}
    y = build_features("beta2r", cells, solved, (nbr, diag, d))
    assert np.abs(y[:, 28]).max() < 1e-3 * np.abs(x[:, 28]).max()
    with pytest.raises(ValueError, match="operator"):
        build_features("beta2r", cells, arrays)


def test_features_read_the_right_cells(tiny):
    arrays, attrs = _frame(tiny, 2)
    cells, nbr, *_ = frame_system(arrays["flags"], arrays["div"], attrs["border"])
    x = build_features("beta2", cells, arrays)
    c = 17 % len(cells)
    i, j, k = cells[c]
    assert x[c, 0] == np.float32(arrays["p_prev"][i, j, k])
    assert x[c, 19] == np.float32(arrays["div"][i, j, k])
    if i + 1 < arrays["flags"].shape[0]:  # +i neighbour: slot 1 -> columns 4, 5, 6
        assert x[c, 4] == np.float32(arrays["p_prev"][i + 1, j, k])
        assert x[c, 6] == float(arrays["flags"][i + 1, j, k] == 2)
    us, up = arrays["u_star"][:, i, j, k], arrays["u_prev"][:, i, j, k]
    assert np.isclose(x[c, 27], (us ** 2).sum() - (up ** 2).sum(), rtol=1e-5, atol=1e-7)


def test_beta2_relu_has_11257_parameters():
    assert n_parameters(PressureMLP(28, "relu")) == 11257
    assert n_parameters(PressureMLP(28, "linear")) == 11257


def test_ld_of_pcg_target_is_at_tolerance_and_of_zero_is_mean_square_div(tiny):
    arrays, attrs = _frame(tiny, 3)
    s = frame_sample("beta2", arrays, attrs)
    cells, nbr, diag, d = frame_system(arrays["flags"], arrays["div"], attrs["border"],
                                       arrays.get("diag"))
    p = torch.from_numpy(arrays["p"][cells[:, 0], cells[:, 1], cells[:, 2]])
    nbr_t, diag_t, d_t = torch.from_numpy(nbr.astype(np.int64)), torch.from_numpy(diag), \
        torch.from_numpy(d)
    ld_target = ((d_t - apply_L(p, nbr_t, diag_t)) ** 2).mean()
    msd = (d_t ** 2).mean()
    assert ld_target <= (1e-5) ** 2 * msd  # relative residual <= 1e-5
    ld_zero = ((d_t - apply_L(torch.zeros_like(p), nbr_t, diag_t)) ** 2).mean()
    assert torch.isclose(ld_zero, msd, rtol=1e-12)
    # the training path (float32 batches) agrees
    batch = collate_frames([dict(s, name="f")])
    lp, ld, rel, _ = frame_losses(batch["p"], batch)
    assert float(lp.max()) == 0.0 and float(rel[0]) < 1e-4
    _, ld0, rel0, _ = frame_losses(torch.zeros_like(batch["p"]), batch)
    assert torch.isclose(ld0.mean(), (batch["div"] ** 2).mean()) and torch.isclose(
        rel0[0], torch.tensor(1.0))


@pytest.mark.parametrize("features", ["beta", "beta1", "beta2"])
@pytest.mark.parametrize("activation", ["relu", "linear"])
def test_every_variant_trains(tiny, tmp_path, features, activation):
    cfg = train_cfg(tmp_path, tiny, f"features={features}", f"model.activation={activation}")
    out = train(cfg, tmp_path)
    m = out["metrics"]
    assert np.isfinite(m["train/loss_epoch"]) and np.isfinite(m["val/loss"])
    assert os.path.isfile(tmp_path / "checkpoints" / "last.ckpt")
    ck = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)
    assert ck["hyper_parameters"]["features"] == features
    assert "net.feat_mean" in ck["state_dict"] and ck["state_dict"]["net.feat_mean"].shape[0] == \
        VARIANTS[features]


def test_same_config_trains_to_same_metrics(tiny, tmp_path):
    runs = []
    for k in range(2):
        d = tmp_path / f"r{k}"
        runs.append(train(train_cfg(d, tiny, "seed=3"), d)["metrics"])
    for key in ("train/loss_epoch", "val/loss", "val/rel_residual"):
        assert runs[0][key] == pytest.approx(runs[1][key], rel=1e-5), key


def test_last_checkpoint_is_every_epochs_even_without_improvement(tiny, tmp_path):
    """last.ckpt (what ckpt_path= resumes from) is the latest epoch's, also when that
    epoch did not improve the monitored metric (mode=max on a falling loss: only epoch
    0 is a best); the best checkpoint stays the best's."""
    cfg = train_cfg(tmp_path, tiny, "features=beta", "trainer.max_epochs=3",
                    "callbacks.model_checkpoint.mode=max")
    train(cfg, tmp_path)
    ck = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)
    assert ck["epoch"] == 2 and ck["lr_schedulers"] is not None
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "best-epoch000.ckpt", "last.ckpt"]


def test_checkpoint_of_another_variant_is_refused(tiny, tmp_path):
    d = tmp_path / "beta"
    train(train_cfg(d, tiny, "features=beta"), d)
    e = tmp_path / "resume"
    with pytest.raises(TrainConfigError, match="features=beta .*features=beta2"):
        train(train_cfg(e, tiny, "features=beta2", f"ckpt_path={d}/checkpoints/last.ckpt"), e)
    with pytest.raises(TrainConfigError, match="model.layers=4 in the checkpoint, 3 in"):
        train(train_cfg(e, tiny, "features=beta", "model.layers=3",
                        f"ckpt_path={d}/checkpoints/last.ckpt"), e)


def _copy_dataset(tiny, dst):
    shutil.copytree(tiny.parent, dst)
    return dst / tiny.name


def test_dataset_without_a_needed_field_is_refused(tiny, tmp_path):
    data = _copy_dataset(tiny, tmp_path / "d")
    for s in list_sims(data):
        with h5py.File(s.path, "a") as h:
            for fr in h["frames"].values():
                del fr["u_prev"]
    with pytest.raises(DatasetError, match="u_prev.*features=beta2"):
        train(train_cfg(tmp_path / "r", data, "features=beta2"), tmp_path / "r")
    train(train_cfg(tmp_path / "r1", data, "features=beta1"), tmp_path / "r1")  # needs no u_prev


def test_nan_loss_names_the_frame(tiny, tmp_path):
    data = _copy_dataset(tiny, tmp_path / "d")
    sim = next(s for s in list_sims(data) if s.split == "train")
    with h5py.File(sim.path, "a") as h:
        for fr in h["frames"].values():
            p = fr["p"][()]
            p[p != 0] = np.nan
            fr["p"][...] = p
    with pytest.raises(FloatingPointError, match=f"{sim.name}/"):
        train(train_cfg(tmp_path / "r", data), tmp_path / "r")


def test_multirun_sweep_makes_one_checkpoint_and_tensorboard_run_each(tiny, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    sweep = tmp_path / "sweep"
    p = subprocess.run([TRAIN, "-m", "features=beta,beta2", "loss.w=0,1", f"data.path={tiny}",
                        "data.num_workers=0", "trainer.max_epochs=1",
                        "+trainer.limit_train_batches=2", "+trainer.limit_val_batches=1",
                        "trainer.enable_progress_bar=false", "test=false",
                        f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = sorted(d for d in sweep.iterdir() if d.is_dir() and d.name[0].isdigit())
    assert len(runs) == 4
    combos = set()
    for r in runs:
        assert (r / "checkpoints" / "last.ckpt").is_file()
        hp = json.load(open(r / "metrics.json"))["hparams"]
        combos.add((hp["features"], hp["w"]))
        tags, hparams = set(), {}
        for ev in (r / "tb").glob("events.out.tfevents.*"):
            acc = EventAccumulator(str(ev))
            acc.Reload()
            tags.update(acc.Tags()["scalars"])
            try:
                content = acc.PluginTagToContent("hparams")
            except KeyError:
                continue
            if "_hparams_/session_start_info" in content:
                info = plugin_data_pb2.HParamsPluginData.FromString(
                    content["_hparams_/session_start_info"]).session_start_info
                hparams = {k: (v.string_value or v.number_value) for k, v in info.hparams.items()}
        assert {"val/loss", "train/loss_epoch", "hp/val_loss", "hp/val_rel_residual"} <= tags
        assert hparams["features"] == hp["features"] and hparams["w"] == hp["w"]
        assert hparams["activation"] == "relu"
    assert combos == {("beta", 0.0), ("beta", 1.0), ("beta2", 0.0), ("beta2", 1.0)}


def test_failed_run_in_a_sweep_does_not_stop_the_others(tiny, tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([TRAIN, "-m", f"data.path={tiny},/no/such/data.h5", "data.num_workers=0",
                        "trainer.max_epochs=1", "+trainer.limit_train_batches=1",
                        "+trainer.limit_val_batches=1", "trainer.enable_progress_bar=false",
                        "test=false", f"hydra.sweep.dir={sweep}"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = sorted(d for d in sweep.iterdir() if d.is_dir() and d.name[0].isdigit())
    assert len(runs) == 2
    assert (runs[0] / "checkpoints" / "last.ckpt").is_file()
    assert "no such dataset file" in (runs[1] / "FAILED").read_text()


def test_the_compiled_frame_scale_is_unit_scales_to_the_bit():
    """``units.frame_scale`` (the step region's unit scale, compiled) sums d_hat * d_hat in
    numpy's pairwise order: ``unit_scale("frame")``'s bits at every size, through the
    block of 128, the halvings at multiples of eight and the floor."""
    from neuroflip.learn.units import frame_scale, unit_scale

    rng = np.random.default_rng(0)
    sizes = list(range(0, 300)) + [1000, 4097, 8192, 8193, 18977, 65537, 100003]
    for n in sizes:
        for magnitude in (1e-7, 1e-3, 1.0):
            d = rng.standard_normal(n) * magnitude
            assert frame_scale(d, np.empty(n)) == unit_scale("frame", 0.01, 0.1, d_hat=d)
    assert frame_scale(np.zeros(50), np.empty(50)) == 1.0  # (below the floor)

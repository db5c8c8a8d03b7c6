"""Training data: generation, the frame record, safe writing, reading, checking."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from neuroflip.io.dataset import DatasetError, FrameReader, list_sims
from neuroflip.sim.families import make_scene

BIN = os.path.dirname(sys.executable)
GEN = shutil.which("neuroflip-generate") or os.path.join(BIN, "neuroflip-generate")
DATA = shutil.which("neuroflip-data") or os.path.join(BIN, "neuroflip-data")


def generate(tmp_path, *args, name="ds", run="run"):
    out = tmp_path / f"{name}.h5"
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", f"hydra.run.dir={tmp_path / run}",
                        "progress=false", *args], capture_output=True, text=True, timeout=600)
    return p, out


def sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tiny")
    p, out = generate(tmp)
    assert p.returncode == 0, p.stderr
    return tmp, out


def test_tiny_dataset_checks_and_describes(tiny):
    tmp, out = tiny
    c = subprocess.run([DATA, "check", str(out), "--no-progress"], capture_output=True, text=True)
    assert c.returncode == 0, c.stdout + c.stderr
    worst = float(c.stdout.split("worst relative residual ")[1].split()[0])
    assert worst <= 1e-5
    i = subprocess.run([DATA, "info", str(out)], capture_output=True, text=True)
    assert i.returncode == 0, i.stderr
    assert "6 simulations" in i.stdout and "bytes per FLUID-cell sample" in i.stdout
    for split in ("train", "val", "test"):
        assert f"{split}" in i.stdout
    summary = json.load(open(tmp / "run" / "summary.json"))
    assert summary["simulations_run"] == 6 and summary["write_fraction"] < 0.5


def test_frame_record_schema_and_splits_per_simulation(tiny):
    _, out = tiny
    sims = list_sims(out)
    assert sorted(s.split for s in sims) == ["test", "test", "train", "train", "val", "val"]
    assert {s.family for s in sims} == {"free_fall", "dam_break"}
    reader = FrameReader()
    arrays, attrs = reader.read(sims[0], sims[0].frames[0])
    assert arrays["flags"].dtype == np.uint8 and arrays["p"].dtype == np.float64
    shape = arrays["flags"].shape
    for f in ("p_prev", "p", "div", "phi"):
        assert arrays[f].shape == shape
    for f in ("u_star", "u_prev"):
        assert arrays[f].shape == (3, *shape)
    assert {"step", "time", "dt", "dx", "rho", "origin", "border"} <= set(attrs)
    with h5py.File(sims[0].path) as h:
        assert {"scene", "seed", "resolution", "solver", "tolerance", "version", "split"} <= set(
            h.attrs)
        assert h["frames"][sims[0].frames[0]]["p"].compression == "gzip"


def test_same_family_and_seed_give_the_same_frames(tmp_path):
    assert make_scene("dam_break", 7, 32, 10) == make_scene("dam_break", 7, 32, 10)
    assert make_scene("dam_break", 7, 32, 10) != make_scene("dam_break", 8, 32, 10)
    outs = []
    for k in range(2):
        p, out = generate(tmp_path, "preset.splits.val=0", "preset.splits.test=0",
                          name=f"same{k}", run=f"run{k}")
        assert p.returncode == 0, p.stderr
        outs.append(list_sims(out))
    reader = FrameReader()
    for a, b in zip(*outs):
        assert a.name == b.name and a.frames == b.frames
        for fr in a.frames:
            x, ax = reader.read(a, fr)
            y, ay = reader.read(b, fr)
            for f in x:
                np.testing.assert_array_equal(x[f], y[f])
            assert ax["time"] == ay["time"]


def test_killed_run_resumes_and_keeps_finished_simulations(tmp_path):
    out = tmp_path / "killed.h5"
    cmd = [GEN, "preset=tiny", "preset.frames=60", f"output={out}", "progress=false"]
    proc = subprocess.Popen(cmd + [f"hydra.run.dir={tmp_path / 'r1'}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    finished = []
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if out.exists():
            try:
                finished = [s.path for s in list_sims(out)]
            except (DatasetError, OSError):
                finished = []
            if 1 <= len(finished) < 6:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {p: sha(p) for p in finished}
    assert before
    # everything the killed run left reachable is readable
    assert len(list_sims(out)) >= len(before)
    p = subprocess.run(cmd + [f"hydra.run.dir={tmp_path / 'r2'}"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    sims = list_sims(out)
    names = [s.name for s in sims]
    assert len(names) == 6 and len(set(names)) == 6
    for path, digest in before.items():
        assert sha(path) == digest
    summary = json.load(open(tmp_path / "r2" / "summary.json"))
    assert summary["simulations_skipped"] >= len(before)
    assert not list((tmp_path / "killed.sims").glob("*.tmp"))


def test_other_config_is_refused_naming_keys_unless_overwrite(tiny, tmp_path):
    src_tmp, src = tiny
    shutil.copytree(src_tmp, tmp_path / "copy")
    out = tmp_path / "copy" / src.name
    p = subprocess.run([GEN, "preset=tiny", "preset.every=3", f"output={out}", "progress=false",
                        f"hydra.run.dir={tmp_path / 'rr'}"], capture_output=True, text=True)
    assert p.returncode == 2
    assert "preset.every" in p.stderr and "overwrite=true" in p.stderr
    p = subprocess.run([GEN, "preset=tiny", "preset.every=3", f"output={out}", "progress=false",
                        "overwrite=true", f"hydra.run.dir={tmp_path / 'rr2'}"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert all(int(f) % 3 == 0 for s in list_sims(out) for f in s.frames)


@pytest.mark.parametrize("damage", ["truncated", "garbage_header"])
def test_corrupted_shard_is_named_and_reported(tiny, tmp_path, damage):
    src_tmp, src = tiny
    shutil.copytree(src_tmp, tmp_path / "c")
    out = tmp_path / "c" / src.name
    victim = sorted((tmp_path / "c" / "ds.sims").glob("*.h5"))[0]
    data = victim.read_bytes()
    if damage == "truncated":
        victim.write_bytes(data[: len(data) // 3])
    else:  # the superblock overwritten: not an HDF5 file any more
        victim.write_bytes(b"\x5a" * 4096 + data[4096:])
    with pytest.raises(DatasetError, match=victim.stem):
        list_sims(out)
    c = subprocess.run([DATA, "check", str(out), "--no-progress"], capture_output=True, text=True)
    assert c.returncode == 1
    assert "ERROR" in c.stdout and victim.name in c.stdout and "Traceback" not in c.stderr


def test_unconverged_frames_are_counted_not_stored(tmp_path):
    p, out = generate(tmp_path, "max_iters=1", "preset.splits.val=0", "preset.splits.test=0")
    assert p.returncode == 0, p.stderr
    summary = json.load(open(tmp_path / "run" / "summary.json"))
    assert summary["unconverged_frames_not_stored"] > 0
    assert summary["frames_stored"] + summary["unconverged_frames_not_stored"] == 2 * 6


def test_joblib_multirun_shards_read_as_one_dataset(tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([GEN, "-m", "preset=tiny", "shard=0,1", "hydra/launcher=neuroflip_joblib",
                        "preset.splits.val=0", "preset.splits.test=0",
                        f"output={tmp_path}/multi_shard${{shard}}.h5", "progress=false",
                        f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    sims = list_sims(str(tmp_path / "multi_shard*.h5"))
    assert len(sims) == 4
    assert sorted({s.seed for s in sims}) == [0, 1000]


def test_stored_ghost_fluid_target_meets_its_tolerance_from_the_file_alone(tmp_path):
    """A record of the ghost-fluid system carries each FLUID row's diagonal: the operator
    rebuilt from flags, diag and border alone (no level set) reproduces the stored target's
    residual; without diag (k_c only) it would not."""
    from neuroflip.sim.grid import FLUID
    from neuroflip.sim.poisson import assemble_from_divergence

    p, out = generate(tmp_path, "sim.free_surface=ghost", "preset.splits.val=0",
                      "preset.splits.test=0")
    assert p.returncode == 0, p.stderr
    reader = FrameReader()
    ghost_rows = 0
    for sim in list_sims(out):
        for fr in sim.frames:
            arrays, attrs = reader.read(sim, fr)
            assert arrays["diag"].dtype == np.float64
            fluid = arrays["flags"] == FLUID
            assert np.all(arrays["diag"][fluid] >= 1) and np.all(arrays["diag"][~fluid] == 0)
            s = assemble_from_divergence(arrays["flags"], arrays["div"], attrs["border"],
                                         diag_grid=arrays["diag"])
            x = s.from_grid(np.asarray(arrays["p"], np.float64))
            assert s.relative_residual(x) <= 1e-5 * 1.0001
            k_c = assemble_from_divergence(arrays["flags"], arrays["div"], attrs["border"])
            ghost_rows += int(np.sum(s.diag > k_c.diag + 1e-9))
    assert ghost_rows > 0  # the ghost terms are there, and the file alone restores them
    # training's L_d sees the same operator: the stored target's residual there is ~0 too
    import torch

    from neuroflip.learn.data import collate_frames, frame_sample
    from neuroflip.learn.model import frame_losses

    batch = collate_frames([dict(frame_sample("beta2", arrays, attrs), name="f")])
    _, _, rel, _ = frame_losses(batch["p"].to(torch.float64), {
        k: (v.to(torch.float64) if k in ("div", "diag") else v) for k, v in batch.items()})
    assert float(rel[0]) < 1e-4
    c = subprocess.run([DATA, "check", str(out), "--no-progress"], capture_output=True, text=True)
    assert c.returncode == 0, c.stdout


def test_position_only_and_speed_keys_are_not_a_pcg_datasets_identity(tiny, tmp_path):
    """PCG's data are made in the velocity mode, where the position correction's keys
    (sim.volume_path, volume_tol, volume_warm_start, volume_every) and the speed keys
    (sim.kernels, sim.overlap) change nothing: an index written with other values of them
    resumes with today's defaults; a key of the velocity mode's system still does not."""
    import yaml

    from neuroflip.io.dataset import index_config

    src_tmp, src = tiny
    shutil.copytree(src_tmp, tmp_path / "old")
    out = tmp_path / "old" / src.name
    config = yaml.safe_load(index_config(out))
    assert config["sim"]["volume_mode"] == "velocity" and "volume_path" not in config["sim"]
    config["sim"].update(volume_path="rk2", volume_tol=0.01, volume_warm_start=False,
                         volume_every="frame", overlap="off")
    with h5py.File(out, "r+") as h:
        h.attrs["config"] = yaml.safe_dump(config, sort_keys=True)
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", "progress=false",
                        f"hydra.run.dir={tmp_path / 'again'}"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert json.load(open(tmp_path / "again" / "summary.json"))["simulations_skipped"] == 6
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", "progress=false",
                        "sim.volume_stiffness=0.5", f"hydra.run.dir={tmp_path / 'other'}"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "sim.volume_stiffness" in p.stderr


def test_an_index_made_before_the_new_sim_keys_still_resumes(tiny, tmp_path):
    """An index written before sim.free_surface, surface_fit, volume_correction,
    volume_stiffness, jitter and surface_band existed was made with the values that
    reproduce that code: a rerun with those values resumes it (skipping every finished
    simulation); a rerun with today's defaults (another system) asks for overwrite=true."""
    import yaml

    from neuroflip.io.dataset import index_config
    from neuroflip.pipeline.generate import SIM_KEYS_ADDED

    src_tmp, src = tiny
    shutil.copytree(src_tmp, tmp_path / "old")
    out = tmp_path / "old" / src.name
    config = yaml.safe_load(index_config(out))
    for key in SIM_KEYS_ADDED:
        config["sim"].pop(key, None)  # (the position-only ones are not stored any more)
    with h5py.File(out, "r+") as h:  # as the older code wrote it
        h.attrs["config"] = yaml.safe_dump(config, sort_keys=True)
    old_values = [f"sim.{k}={v}" for k, v in SIM_KEYS_ADDED.items()]
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", "progress=false", *old_values,
                        f"hydra.run.dir={tmp_path / 'again'}"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert json.load(open(tmp_path / "again" / "summary.json"))["simulations_skipped"] == 6
    p = subprocess.run([GEN, "preset=tiny", f"output={out}", "progress=false",
                        f"hydra.run.dir={tmp_path / 'other'}"], capture_output=True, text=True)
    assert p.returncode == 2 and "sim.free_surface" in p.stderr

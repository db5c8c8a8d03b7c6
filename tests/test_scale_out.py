"""The two ways past one process, run for real on this machine: Hydra's submitit launcher
with its local executor (the SLURM config's twin) for data shards, and Lightning DDP on
the CPU (two processes, gloo) for training."""

import math
import os
import shutil
import subprocess
import sys

import pytest
import torch

from neuroflip.io.dataset import list_sims

BIN = os.path.dirname(sys.executable)
GEN = shutil.which("neuroflip-generate") or os.path.join(BIN, "neuroflip-generate")
TRAIN = shutil.which("neuroflip-train") or os.path.join(BIN, "neuroflip-train")


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """preset=tiny, shards 0 and 1, through submitit's local executor."""
    tmp = tmp_path_factory.mktemp("scale_out")
    sweep = tmp / "sweep"
    p = subprocess.run([GEN, "-m", "preset=tiny", "shard=0,1",
                        "hydra/launcher=neuroflip_submitit_local", "preset.splits.test=0",
                        f"output={tmp}/shard${{shard}}.h5", "progress=false",
                        f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return tmp, sweep, p.stdout + p.stderr


def test_submitit_local_shards_read_as_one_dataset(shards):
    tmp, sweep, log = shards
    assert "Submitit 'local' sweep output dir" in log
    jobs = [d for d in (sweep / ".submitit").iterdir() if d.name.isdigit()]
    assert len(jobs) == 2  # one submitit job (its own process and log) per shard
    sims = list_sims(str(tmp / "shard*.h5"))
    assert len(sims) == 8  # 2 shards x 2 families x (train, val)
    assert sorted({s.seed // 1000 for s in sims}) == [0, 1]
    assert len({s.name for s in sims}) == 8
    assert {s.split for s in sims} == {"train", "val"}


def test_ddp_on_cpu_trains_with_two_processes(shards, tmp_path):
    data, _, _ = shards
    run = tmp_path / "ddp"
    p = subprocess.run([TRAIN, "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2",
                        f"data.path={data}/shard*.h5", "data.num_workers=0",
                        "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "test=false",
                        f"hydra.run.dir={run}"], capture_output=True, text=True, timeout=600)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    assert "distributed_backend=gloo" in out and "Starting with 2 processes" in out
    # Lightning reran the command for rank 1 inside the same Hydra run directory
    assert (run / "train_ddp_process_1.log").is_file()
    ckpts = list(run.rglob("last.ckpt"))
    assert ckpts == [run / "checkpoints" / "last.ckpt"]
    ckpt = torch.load(ckpts[0], map_location="cpu", weights_only=False)
    # one frame a batch, the training frames split over 2 ranks: half the steps of one
    # process (the distributed sampler pads an odd count), 2 epochs
    frames = sum(len(s.frames) for s in list_sims(str(data / "shard*.h5")) if s.split == "train")
    assert ckpt["global_step"] == 2 * math.ceil(frames / 2) and ckpt["epoch"] == 1
    events = [f for f in run.rglob("events.out.tfevents.*")]
    assert events and {f.parent for f in events} == {run / "tb"}  # one TensorBoard run
    assert len({f.name.split(".")[4] for f in events}) == 1  # written by one process (rank 0)
    assert (run / "metrics.json").is_file()

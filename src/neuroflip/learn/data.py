"""Frame-batched data: one batch is one whole frame (or a few), so that L_d sees the
network's prediction at every neighbour. Frames are read lazily from the HDF5
records (one open handle per file per worker process); only the index of
(simulation, frame) pairs lives in memory, so datasets larger than memory stream.
"""

from __future__ import annotations

import h5py
import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from neuroflip.io.dataset import DatasetError, FrameReader, list_sims
from neuroflip.learn.features import NEEDS, VARIANTS, build_features, check_variant
from neuroflip.learn.model import local_inputs
from neuroflip.learn.operator import frame_system
from neuroflip.learn.units import DEFAULT_GRAVITY, UNITS, to_units, unit_scale


def frame_scale(units, attrs, d_hat=None):
    """p_hat per network unit for a frame record (learn/units.py); ``d_hat``: its FLUID
    cells' d_hat (``units=frame``)."""
    return unit_scale(units, attrs["dt"], attrs["dx"], attrs.get("gravity", DEFAULT_GRAVITY),
                      d_hat)


NOISE_OF = ("p", "change")


def frame_sample(variant, arrays, attrs, units="p_hat", p_prev_noise=0.0, rng=None,
                 noise_of="p"):
    """Features, target and operator of one frame record (numpy arrays), in the
    network's ``units``. ``p_prev_noise`` > 0 adds Gaussian noise of that share of the
    frame's rms target (``noise_of="p"``) or of its rms change p - p_prev (``"change"``:
    the scale of what a delta network predicts, and so of its errors) to p_prev at FLUID
    cells before the features are built (training only: the loop's p_prev is the
    network's own, not PCG's)."""
    cells, nbr, diag, d_hat = frame_system(arrays["flags"], arrays["div"], attrs["border"],
                                           arrays.get("diag"))
    p = arrays["p"][cells[:, 0], cells[:, 1], cells[:, 2]]
    if p_prev_noise > 0 and len(p):
        rng = np.random.default_rng() if rng is None else rng
        pp = np.array(arrays["p_prev"], dtype=np.float32)
        if noise_of not in NOISE_OF:
            raise ValueError(f"data.p_prev_noise_of={noise_of!r}: one of {list(NOISE_OF)}")
        ref = p if noise_of == "p" else p - pp[cells[:, 0], cells[:, 1], cells[:, 2]]
        rms = float(np.sqrt(np.mean(ref * ref)))
        noise = rng.standard_normal(len(p)) * (p_prev_noise * rms)
        pp[cells[:, 0], cells[:, 1], cells[:, 2]] += noise.astype(np.float32)
        arrays = {**arrays, "p_prev": pp}
    x = build_features(variant, cells, arrays, (nbr, diag, d_hat))
    s = frame_scale(units, attrs, d_hat)
    to_units(x, variant, s)
    return {"x": x, "p": (p / s).astype(np.float32), "div": (d_hat / s).astype(np.float32),
            "nbr": nbr.astype(np.int64), "diag": diag.astype(np.float32)}


class FrameDataset(Dataset):
    """Frames of the given simulations; item = one frame's sample dict."""

    def __init__(self, sims, variant, units="p_hat", p_prev_noise=0.0, noise_of="p"):
        check_variant(variant)
        if units not in UNITS:
            raise ValueError(f"units={units!r}: one of {list(UNITS)}")
        if noise_of not in NOISE_OF:
            raise ValueError(f"data.p_prev_noise_of={noise_of!r}: one of {list(NOISE_OF)}")
        self.variant, self.units, self.p_prev_noise = variant, units, float(p_prev_noise)
        self.noise_of = noise_of
        self.sims = list(sims)
        self.items = [(s, f) for s in self.sims for f in s.frames]
        self.fields = tuple(dict.fromkeys(NEEDS[variant] + ("p", "diag")))
        self.reader = FrameReader()

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        sim, fr = self.items[i]
        arrays, attrs = self.reader.read(sim, fr, self.fields)
        rng = None
        if self.p_prev_noise > 0:  # torch's stream: seeded per worker and epoch (Lightning)
            rng = np.random.default_rng(int(torch.randint(0, 2 ** 62, ()).item()))
        out = frame_sample(self.variant, arrays, attrs, self.units, self.p_prev_noise, rng,
                           self.noise_of)
        out["name"] = f"{sim.name}/{fr}"
        return out


def collate_frames(samples):
    """Concatenate frames; neighbour indices are shifted, -1 stays -1."""
    offs = np.cumsum([0] + [len(s["p"]) for s in samples])
    nbr = []
    for s, o in zip(samples, offs):
        n = s["nbr"].copy()
        n[n >= 0] += o
        nbr.append(n)
    frame = np.concatenate([np.full(len(s["p"]), k, np.int64) for k, s in enumerate(samples)])
    return {
        "x": torch.from_numpy(np.concatenate([s["x"] for s in samples])),
        "p": torch.from_numpy(np.concatenate([s["p"] for s in samples])),
        "div": torch.from_numpy(np.concatenate([s["div"] for s in samples])),
        "nbr": torch.from_numpy(np.concatenate(nbr)),
        "diag": torch.from_numpy(np.concatenate([s["diag"] for s in samples])),
        "frame": torch.from_numpy(frame),
        "names": [s["name"] for s in samples],
    }


def feature_statistics(dataset, max_frames=200, target="p"):
    """Per-feature mean and std (and the target's std) over up to max_frames training
    frames spread evenly through the split; ``target="delta"``: the std of what the
    layers predict, the change p - p_prev; ``"local"``: the statistics of its inputs
    (learn/model.py:local_inputs) and rms(change) / rms(local scale) (a ratio of sums:
    the change over the scale of one cell is unbounded where its residual is ~0)."""
    n = len(dataset)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_frames)).astype(int)) if n else []
    s1 = s2 = None
    cnt = 0
    p2 = 0.0
    w2 = 0.0  # target=local: the squared local scales
    for i in idx:
        item = dataset[i]
        x = item["x"].astype(np.float64)
        p = item["p"].astype(np.float64)
        if target in ("delta", "local"):
            p = p - x[:, 0]
        if target == "local":
            inp, scale = local_inputs(torch.from_numpy(item["x"]))
            x = inp.double().numpy()
            w2 += float((scale.double() ** 2).sum())
        if not (np.isfinite(x).all() and np.isfinite(p).all()):
            raise FloatingPointError(f"non-finite features or target in training frame "
                                     f"{item['name']}")
        s1 = x.sum(0) if s1 is None else s1 + x.sum(0)
        s2 = (x * x).sum(0) if s2 is None else s2 + (x * x).sum(0)
        p2 += float((p * p).sum())
        cnt += len(x)
    if not cnt:
        raise DatasetError("the training split has no FLUID-cell samples")
    mean = s1 / cnt
    std = np.sqrt(np.maximum(s2 / cnt - mean * mean, 0.0))
    std[std < 1e-8] = 1.0  # constant features (e.g. no SOLID neighbour anywhere) pass through
    p_scale = np.sqrt(p2 / w2) if target == "local" and w2 > 0 else np.sqrt(p2 / cnt)
    return mean.astype(np.float32), std.astype(np.float32), float(p_scale) or 1.0


def subset_train_sims(sims, n):
    """The first ``n`` training simulations, taken from the families in turn (each
    family's in name order), so that a data-scale curve's smaller points hold every
    family; validation and test splits are kept whole."""
    if n < 1:
        raise DatasetError(f"data.train_sims={n}: at least 1")
    by_family = {}
    for s in sorted((s for s in sims if s.split == "train"), key=lambda s: (s.family, str(s.path))):
        by_family.setdefault(s.family, []).append(s)
    order = []
    while any(by_family.values()):
        for fam in sorted(by_family):
            if by_family[fam]:
                order.append(by_family[fam].pop(0))
    keep = {id(s) for s in order[:n]}
    return [s for s in sims if s.split != "train" or id(s) in keep]


def _single_threaded_worker(_):
    """Loader workers share the machine with the training process: one thread each."""
    import numba

    numba.set_num_threads(1)
    torch.set_num_threads(1)


class FrameDataModule(L.LightningDataModule):
    def __init__(self, path, variant, batch_frames=1, num_workers=0, stats_frames=200,
                 shuffle=True, units="p_hat", p_prev_noise=0.0, train_sims=None, target="p",
                 noise_of="p"):
        super().__init__()
        self.target, self.noise_of = target, noise_of
        self.train_sims = None if train_sims is None else int(train_sims)
        check_variant(variant)
        self.path, self.variant = path, variant
        self.units, self.p_prev_noise = units, float(p_prev_noise)
        self.batch_frames, self.num_workers = int(batch_frames), int(num_workers)
        self.stats_frames, self.shuffle = int(stats_frames), bool(shuffle)
        self.splits = None
        self.stats = None

    def setup(self, stage=None):
        if self.splits is not None:
            return
        sims = list_sims(self.path)
        if not sims:
            raise DatasetError(f"{self.path}: no simulations")
        self._check_fields(sims[0])
        if self.train_sims is not None:
            sims = subset_train_sims(sims, self.train_sims)
        # noise on the training split only: validation and test see PCG's p_prev
        self.splits = {k: FrameDataset([s for s in sims if s.split == k], self.variant,
                                       self.units, self.p_prev_noise if k == "train" else 0.0,
                                       self.noise_of)
                       for k in ("train", "val", "test")}
        if not len(self.splits["train"]):
            raise DatasetError(f"{self.path}: no training frames (splits are "
                               f"{sorted({s.split for s in sims})})")
        plain = FrameDataset(self.splits["train"].sims, self.variant, self.units)
        self.stats = feature_statistics(plain, self.stats_frames, self.target)

    def _check_fields(self, sim):
        need = set(NEEDS[self.variant]) | {"p"}
        with h5py.File(sim.path, "r") as h:  # list_sims has already opened it once
            have = set(h["frames"][sim.frames[0]].keys())
        missing = sorted(need - have)
        if missing:
            raise DatasetError(f"{sim.path} (simulation {sim.name}) lacks field(s) {missing} that "
                               f"features={self.variant} needs")

    def _loader(self, split, shuffle):
        ds = self.splits[split]
        # spawn, not fork: the numba kernels of the operator use OpenMP, which a forked
        # child may not touch (GNU OpenMP terminates it)
        ctx = "spawn" if self.num_workers > 0 else None
        return DataLoader(ds, batch_size=self.batch_frames, shuffle=shuffle and len(ds) > 1,
                          collate_fn=collate_frames, num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0, multiprocessing_context=ctx,
                          worker_init_fn=_single_threaded_worker if ctx else None)

    def train_dataloader(self):
        return self._loader("train", self.shuffle)

    def val_dataloader(self):
        return self._loader("val", False)

    def test_dataloader(self):
        return self._loader("test", False)

    @property
    def train_samples(self):
        """FLUID-cell samples in the training split (from the simulations' own counts)."""
        return sum(int(s.attrs.get("fluid_samples", 0)) for s in self.splits["train"].sims)

    @property
    def dim(self):
        return VARIANTS[self.variant]

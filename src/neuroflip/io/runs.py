"""Run outputs of DESIGN.md: metrics.csv (flushed per frame), summary.json, frames.h5."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import h5py
import numpy as np


class MetricsWriter:
    """metrics.csv, one row per frame, flushed so a crash keeps every finished row."""

    def __init__(self, path, columns):
        self.path = Path(path)
        self._f = open(self.path, "w", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=columns, extrasaction="ignore")
        self._w.writeheader()
        self._f.flush()

    def write(self, row):
        self._w.writerow({k: _fmt(v) for k, v in row.items()})
        self._f.flush()

    def close(self):
        self._f.close()


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.9g}"
    return v


def write_bytes_atomic(path, data: bytes):
    """``data`` to ``path`` through ``path.tmp`` and a rename: a reader never finds a
    half-written file."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    return path


def write_json_atomic(path, obj):
    write_bytes_atomic(path, json.dumps(obj, indent=2, default=_json_default).encode())


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class FramesWriter:
    """frames.h5: group frames/NNNNNN per saved frame with flags, phi, p, div, particles.

    Each frame is flushed when written, so an interrupted run keeps the frames before it.
    """

    def __init__(self, path, attrs=None):
        self.path = Path(path)
        self._h = h5py.File(self.path, "w")
        for k, v in (attrs or {}).items():
            self._h.attrs[k] = v
        self._frames = self._h.require_group("frames")

    def write(self, frame, fields, attrs):
        g = self._frames.create_group(f"{frame:06d}")
        for name, arr in fields.items():
            arr = np.asarray(arr)
            kw = {"compression": "gzip", "compression_opts": 4, "shuffle": True} \
                if arr.size > 1024 else {}
            g.create_dataset(name, data=arr, **kw)
        for k, v in attrs.items():
            g.attrs[k] = v
        self._h.flush()

    def close(self):
        self._h.close()


def write_tensorboard_figures(logdir, prefix, figs):
    """Matplotlib figures ({name: figure}) as TensorBoard images under ``prefix/name``."""
    from torch.utils.tensorboard import SummaryWriter

    w = SummaryWriter(str(logdir))
    for name, fig in figs.items():
        w.add_figure(f"{prefix}/{name}", fig, close=False)
    w.close()


def copy_outputs(run_dir, names, dst):
    """Copy the named files of a run directory (those that exist) into ``dst`` (e.g.
    docs/figures), making it; returns the names copied."""
    import shutil

    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    done = [n for n in names if (Path(run_dir) / n).exists()]
    for name in done:
        shutil.copy(Path(run_dir) / name, dst / name)
    return done

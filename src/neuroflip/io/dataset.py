"""HDF5 frame records: one file per simulation, an index file of external links.

Layout (schema 2; schema 1 had no ``diag``, read as the cell-centred k_c):

    INDEX.h5                      attrs: schema, config (YAML), created
      sims/<name> -> ExternalLink(<INDEX stem>.sims/<name>.h5, "/")
    <INDEX stem>.sims/<name>.h5   attrs: family, seed, split, scene (YAML), resolution,
                                  grid_shape, dx, fps, every, solver, tolerance, open_mask,
                                  version, schema, complete, n_frames, unconverged,
                                  driver (YAML), substeps, stopped
      frames/<NNNNNN>             attrs: frame, step, time, dt, dx, rho, gravity, origin,
                                  border, residual, iterations (NNNNNN_SS: substep SS of
                                  frame NNNNNN, where every substep is kept)
        flags uint8 (bx, by, bz)          the active box of the grid, from ``origin``
        p, div float64 (bx, by, bz)       target p_hat and d_hat (float64: float32
                                          rounding alone would cost ~1e-5 of residual)
        diag float64 (bx, by, bz)         each FLUID row's diagonal (ghost terms
                                          included; 0 elsewhere; schema 2 on)
        p_prev, phi float32 (bx, by, bz)
        u_star, u_prev float32 (3, bx, by, bz)

Frames are cropped to the simulation's active box: every FLUID cell lies inside
it with its six neighbours, except at the grid's own sides. ``border[d]`` says
what lies beyond crop side d (x-, x+, y-, y+, z-, z+) for the Poisson operator:
1 = AIR (an open side of the grid), 0 = SOLID (a wall; or inner box edges, where
no FLUID cell ever lies). Features treat everything beyond the crop as SOLID,
as DESIGN.md says for cells outside the grid.

A simulation file is written under ``.tmp`` and renamed when complete; the index
is rewritten atomically after each simulation. HDF5 is not crash-safe, so no
file is ever appended to after it is complete.
"""

from __future__ import annotations

import glob
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

SCHEMA = 2
FIELDS = ("flags", "p_prev", "p", "div", "diag", "phi", "u_star", "u_prev")
DTYPES = {"flags": np.uint8, "p": np.float64, "div": np.float64, "diag": np.float64,
          "p_prev": np.float32, "phi": np.float32, "u_star": np.float32, "u_prev": np.float32}
# fields a record of an older schema may lack: a read leaves them out
OPTIONAL = ("diag",)


class DatasetError(RuntimeError):
    """A dataset file that cannot be read, named with its simulation."""


def sims_dir(index_path) -> Path:
    p = Path(index_path)
    return p.with_name(p.stem + ".sims")


class SimWriter:
    """Writes one simulation file under a temporary name; ``finish`` renames it."""

    def __init__(self, path, attrs):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.tmp.parent.mkdir(parents=True, exist_ok=True)
        self.h = h5py.File(self.tmp, "w")
        for k, v in attrs.items():
            self.h.attrs[k] = v
        self.h.attrs["schema"] = SCHEMA
        self.h.attrs["complete"] = False
        self.frames = self.h.create_group("frames")
        self.n = 0
        self.bytes_raw = 0

    def add_frame(self, frame, arrays, attrs):
        """``frame``: the frame number (group NNNNNN) or the group's own name (a substep's
        NNNNNN_SS)."""
        g = self.frames.create_group(frame if isinstance(frame, str) else f"{frame:06d}")
        for name in FIELDS:
            a = np.ascontiguousarray(arrays[name], dtype=DTYPES[name])
            self.bytes_raw += a.nbytes
            chunks = a.shape if a.size <= 1 << 18 else True
            g.create_dataset(name, data=a, compression="gzip", compression_opts=3,
                             shuffle=True, chunks=chunks)
        for k, v in attrs.items():
            g.attrs[k] = v
        self.n += 1

    def finish(self, **attrs):
        for k, v in attrs.items():
            self.h.attrs[k] = v
        self.h.attrs["n_frames"] = self.n
        self.h.attrs["complete"] = True
        self.h.close()
        os.replace(self.tmp, self.path)

    def abort(self):
        try:
            self.h.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def sim_is_complete(path) -> bool:
    try:
        with h5py.File(path, "r") as h:
            return bool(h.attrs.get("complete", False))
    except OSError:
        return False


def write_index(index_path, sim_files, config_yaml):
    """Atomically (re)write the index: external links to every finished simulation."""
    index_path = Path(index_path)
    tmp = index_path.with_name(index_path.name + ".tmp")
    with h5py.File(tmp, "w") as h:
        h.attrs["schema"] = SCHEMA
        h.attrs["config"] = config_yaml
        h.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        g = h.create_group("sims")
        for f in sim_files:
            rel = os.path.relpath(f, index_path.parent)
            g[Path(f).stem] = h5py.ExternalLink(rel, "/")
    os.replace(tmp, index_path)


def index_config(index_path):
    with h5py.File(index_path, "r") as h:
        return str(h.attrs.get("config", ""))


@dataclass
class SimInfo:
    path: Path
    name: str
    family: str
    seed: int
    split: str
    frames: list = field(default_factory=list)  # frame group names
    attrs: dict = field(default_factory=dict)


def _sim_info(path, name):
    try:
        with h5py.File(path, "r") as h:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in h.attrs.items()}
            if not attrs.get("complete", False):
                raise DatasetError(f"{path} (simulation {name}): incomplete simulation file")
            frames = sorted(h["frames"].keys())
    except (OSError, KeyError) as e:
        raise DatasetError(f"{path} (simulation {name}): unreadable ({e})") from None
    return SimInfo(Path(path), name, str(attrs.get("family")), int(attrs.get("seed", -1)),
                   str(attrs.get("split")), frames, attrs)


def expand_paths(paths):
    out = []
    for p in [paths] if isinstance(paths, (str, os.PathLike)) else paths:
        hits = sorted(glob.glob(str(p)))
        if not hits:
            raise DatasetError(f"{p}: no such dataset file")
        out.extend(Path(h) for h in hits)
    return out


def list_sims(paths, errors=None):
    """Every simulation reachable from the given index (or simulation) files or globs.

    Several indexes read as one dataset; a simulation reached twice is kept once.
    With ``errors`` (a list), unreadable simulations are appended there instead of raising.
    """
    sims, seen = [], set()
    for index in expand_paths(paths):
        try:
            h = h5py.File(index, "r")
        except OSError as e:
            err = DatasetError(f"{index}: unreadable index ({e})")
            if errors is None:
                raise err from None
            errors.append(str(err))
            continue
        with h:
            if "sims" not in h:  # a simulation file given directly
                refs = [(index, index.stem)]
            else:
                refs = []
                for name in h["sims"]:
                    link = h["sims"].get(name, getlink=True)
                    refs.append((index.parent / link.filename, name))
        for path, name in refs:
            key = os.path.realpath(path)
            if key in seen:
                warnings.warn(f"simulation {name} is reached twice; kept once", stacklevel=2)
                continue
            seen.add(key)
            try:
                sims.append(_sim_info(path, name))
            except DatasetError as e:
                if errors is None:
                    raise
                errors.append(str(e))
    return sims


class FrameReader:
    """Lazy frame access: opens each simulation file once per process (so DataLoader
    workers, which fork, each get their own handle) and reads only the asked fields."""

    def __init__(self):
        self._handles = {}
        self._pid = os.getpid()

    def __getstate__(self):  # handles never travel to another process
        return {"_handles": {}, "_pid": None}

    def _file(self, path):
        if os.getpid() != self._pid:  # forked: never share HDF5 handles across processes
            self._handles = {}
            self._pid = os.getpid()
        h = self._handles.get(path)
        if h is None:
            try:
                h = h5py.File(path, "r")
            except OSError as e:
                raise DatasetError(f"{path}: unreadable ({e})") from None
            self._handles[path] = h
        return h

    def read(self, sim: SimInfo, frame: str, fields=FIELDS):
        try:
            g = self._file(str(sim.path))["frames"][frame]
            out = {f: g[f][()] for f in fields if not (f in OPTIONAL and f not in g)}
            attrs = dict(g.attrs)
        except (OSError, KeyError) as e:
            raise DatasetError(f"{sim.path} (simulation {sim.name}, frame {frame}): {e}") from None
        return out, attrs

    def close(self):
        for h in self._handles.values():
            h.close()
        self._handles = {}

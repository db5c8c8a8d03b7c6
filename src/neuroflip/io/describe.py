"""Describe and verify frame-record datasets (``neuroflip-data info|check``).

``check_datasets`` recomputes every stored target's relative residual
||div - L p|| / ||div|| from the stored flags, div and diag (DESIGN.md's system) and
reports the worst frame; unreadable files are reported, not fatal.
"""

from __future__ import annotations

import sys
from collections import defaultdict

import numpy as np
from tqdm import tqdm

from neuroflip.io.dataset import FIELDS, DatasetError, FrameReader, list_sims
from neuroflip.sim.grid import FLUID
from neuroflip.sim.poisson import assemble_from_divergence


def frame_residual(arrays, attrs):
    s = assemble_from_divergence(arrays["flags"], arrays["div"], attrs["border"],
                                 diag_grid=arrays.get("diag"))
    return s.relative_residual(s.from_grid(np.asarray(arrays["p"], np.float64))), s.n


def check_datasets(paths, tol, progress=True):
    """Recompute every stored target's relative residual; print the count above ``tol`` and
    the worst frame; returns the exit status (1 if a frame fails or a file is unreadable)."""
    errors = []
    sims = list_sims(paths, errors=errors)
    reader = FrameReader()
    worst = (-1.0, None, None)
    failed = 0
    total = sum(len(s.frames) for s in sims)
    bar = tqdm(total=total, unit="frame", disable=not progress, file=sys.stderr, desc="check")
    for sim in sims:
        for fr in sim.frames:
            try:
                arrays, attrs = reader.read(sim, fr, ("flags", "p", "div", "diag"))
                res, _ = frame_residual(arrays, attrs)
            except DatasetError as e:
                errors.append(str(e))
                bar.update()
                continue
            if not res <= tol:
                failed += 1
            if res > worst[0]:
                worst = (res, sim.name, fr)
            bar.update()
    bar.close()
    reader.close()
    print(f"checked {total} frames in {len(sims)} simulations: {failed} above tolerance {tol:g}")
    if worst[1] is not None:
        print(f"worst relative residual {worst[0]:.3e} (simulation {worst[1]}, frame {worst[2]})")
    for e in errors:
        print(f"ERROR {e}")
    return 1 if failed or errors else 0


def describe_datasets(paths, max_frames=None):
    """Print simulations, frames, samples per split, families, field ranges and size;
    returns the exit status (1 if a file is unreadable)."""
    errors = []
    sims = list_sims(paths, errors=errors)
    reader = FrameReader()
    by_split = defaultdict(lambda: [0, 0, 0])
    stats = {f: [np.inf, 0.0, -np.inf, 0] for f in FIELDS if f != "flags"}
    nbytes = 0
    samples_total = 0
    for sim in sims:
        nbytes += sim.path.stat().st_size
        n_samples = 0
        for k, fr in enumerate(sim.frames):
            full = max_frames is None or k < max_frames  # field statistics on these
            try:
                arrays, _ = reader.read(sim, fr, FIELDS if full else ("flags",))
            except DatasetError as e:
                errors.append(str(e))
                continue
            fluid = arrays["flags"] == FLUID
            n_samples += int(fluid.sum())
            if not full:
                continue
            for f, st in stats.items():
                a = arrays.get(f)  # optional fields (diag) are absent from older records
                if a is None:
                    continue
                v = a[:, fluid] if a.ndim == 4 else a[fluid]
                if v.size:
                    st[0] = min(st[0], float(v.min()))
                    st[2] = max(st[2], float(v.max()))
                    st[1] += float(v.sum())
                    st[3] += v.size
        by_split[sim.split][0] += 1
        by_split[sim.split][1] += len(sim.frames)
        by_split[sim.split][2] += n_samples
        samples_total += n_samples
    reader.close()
    print(f"{len(sims)} simulations, {sum(len(s.frames) for s in sims)} frames, "
          f"{samples_total} FLUID-cell samples")
    for split in sorted(by_split):
        s, f, n = by_split[split]
        print(f"  {split:5s}: {s} simulations, {f} frames, {n} FLUID-cell samples")
    fams = defaultdict(int)
    for s in sims:
        fams[s.family] += 1
    print("  families: " + ", ".join(f"{k} {v}" for k, v in sorted(fams.items())))
    print("  field       min          mean         max   (over FLUID cells)")
    for f, (lo, sm, hi, n) in stats.items():
        if n:
            print(f"  {f:8s} {lo:12.4e} {sm / n:12.4e} {hi:12.4e}")
    if samples_total:
        print(f"  size {nbytes / 2**20:.2f} MiB, {nbytes / samples_total:.1f} bytes per FLUID-cell "
              f"sample")
    for e in errors:
        print(f"ERROR {e}")
    return 1 if errors else 0

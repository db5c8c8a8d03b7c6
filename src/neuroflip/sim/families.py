"""The two randomized scene families of the paper's training data (Sec. 5.1).

Each scene is a pure function of (family, seed): the same pair always gives
the same scene dict (the user's scene format), whatever else runs before it.

- ``free_fall``: one to three balls of random radius and position falling into
  a pool of random depth.
- ``dam_break``: a dam of random position, width and height hitting one to
  three obstacles of random shape (box, cylinder, sphere, mesh), size and
  position.
- ``tank`` (ours, not the paper's): a rectangular tank of random proportions and
  fill depth, shaken sinusoidally along x or z (random amplitude and period) or
  left at rest, with a ball dropped in one time in three: the resting and sloshing
  states of the paper's Fig. 13, which neither family above holds for long.
"""

from __future__ import annotations

import numpy as np

FAMILIES = ("free_fall", "dam_break", "tank")
MESH_FILE = "boulder.obj"


def _rng(family, seed):
    # a stable stream per (family, seed), independent of Python's hash randomisation
    return np.random.default_rng([FAMILIES.index(family), int(seed)])


def _r(x):
    return round(float(x), 4)


def free_fall(seed, resolution, frames, fps=60):
    rng = _rng("free_fall", seed)
    size = [1.0, 1.0, 1.0]
    depth = rng.uniform(0.12, 0.4)
    liquid = [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [1.0, _r(depth), 1.0]}]
    for _ in range(int(rng.integers(1, 4))):
        r = rng.uniform(0.07, 0.16)
        c = [rng.uniform(0.15 + r, 0.85 - r), rng.uniform(depth + r + 0.08, 0.95 - r),
             rng.uniform(0.15 + r, 0.85 - r)]
        liquid.append({"shape": "sphere", "center": [_r(x) for x in c], "radius": _r(r)})
    return {"name": f"free_fall_{seed}", "size": size, "resolution": int(resolution),
            "fps": fps, "frames": int(frames), "liquid": liquid, "obstacles": [],
            "open_sides": [], "motion": None}


def _obstacle(rng, kind, x_lo):
    x = rng.uniform(x_lo, 1.75)
    z = rng.uniform(0.2, 0.8)
    if kind == "box":
        hx, hz = rng.uniform(0.04, 0.12, size=2)
        h = rng.uniform(0.15, 0.45)
        return {"shape": "box", "min": [_r(x - hx), 0.0, _r(z - hz)],
                "max": [_r(x + hx), _r(h), _r(z + hz)]}
    if kind == "cylinder":
        return {"shape": "cylinder", "center": [_r(x), 0.0, _r(z)],
                "radius": _r(rng.uniform(0.04, 0.1)), "height": _r(rng.uniform(0.2, 0.5)),
                "axis": "y"}
    if kind == "sphere":
        r = rng.uniform(0.06, 0.14)
        return {"shape": "sphere", "center": [_r(x), _r(rng.uniform(0.0, r)), _r(z)],
                "radius": _r(r)}
    s = rng.uniform(0.2, 0.4)
    return {"shape": "mesh", "file": MESH_FILE, "center": [_r(x), _r(0.3 * s), _r(z)],
            "size": _r(s)}


def dam_break(seed, resolution, frames, fps=60):
    rng = _rng("dam_break", seed)
    size = [2.0, 1.0, 1.0]
    width = rng.uniform(0.3, 0.6)
    height = rng.uniform(0.35, 0.8)
    z0 = rng.uniform(0.0, 0.3)
    z1 = rng.uniform(0.7, 1.0)
    liquid = [{"shape": "box", "min": [0.0, 0.0, _r(z0)], "max": [_r(width), _r(height), _r(z1)]}]
    kinds = ("box", "cylinder", "sphere", "mesh")
    obstacles = [_obstacle(rng, kinds[int(rng.integers(0, 4))], width + 0.25)
                 for _ in range(int(rng.integers(1, 4)))]
    return {"name": f"dam_break_{seed}", "size": size, "resolution": int(resolution),
            "fps": fps, "frames": int(frames), "liquid": liquid, "obstacles": obstacles,
            "open_sides": [], "motion": None}


def tank(seed, resolution, frames, fps=60):
    rng = _rng("tank", seed)
    size = [1.0, _r(rng.uniform(0.5, 0.8)), _r(rng.uniform(0.3, 1.0))]
    depth = rng.uniform(0.2, 0.6) * size[1]
    liquid = [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [1.0, _r(depth), size[2]]}]
    if rng.uniform() < 1 / 3:
        r = rng.uniform(0.05, min(0.12, 0.3 * size[2]))
        x = rng.uniform(0.1 + r, 0.9 - r)
        y_lo, y_hi = depth + r + 0.05, size[1] - r
        if y_lo < y_hi:  # room for the ball above the surface
            c = [x, rng.uniform(y_lo, y_hi), rng.uniform(r, size[2] - r)]
            liquid.append({"shape": "sphere", "center": [_r(v) for v in c], "radius": _r(r)})
    motion = None
    if rng.uniform() < 0.75:
        motion = {"axis": "x" if rng.uniform() < 0.7 else "z",
                  "amplitude": _r(rng.uniform(0.01, 0.06)), "period": _r(rng.uniform(0.8, 2.5))}
    return {"name": f"tank_{seed}", "size": size, "resolution": int(resolution),
            "fps": fps, "frames": int(frames), "liquid": liquid, "obstacles": [],
            "open_sides": [], "motion": motion}


def make_scene(family, seed, resolution, frames, fps=60):
    """The scene dict of one member of a family."""
    if family == "free_fall":
        return free_fall(seed, resolution, frames, fps)
    if family == "dam_break":
        return dam_break(seed, resolution, frames, fps)
    if family == "tank":
        return tank(seed, resolution, frames, fps)
    from neuroflip.sim.errors import ConfigError

    raise ConfigError("families", family, f"names from {list(FAMILIES)}")

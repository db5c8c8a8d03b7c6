"""Scene specs (the user's format of DESIGN.md) and the initial state they build."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from neuroflip.sim.errors import ConfigError
from neuroflip.sim.grid import SIDES, Grid
from neuroflip.sim.levelset import SURFACE_FITS
from neuroflip.sim.shapes import LIQUID_SHAPES, OBSTACLE_SHAPES, inside, parse_shape, voxelise


def _no_loader(path, key):
    raise ConfigError(key, path, "a readable file (no file loader was given to the simulator)")


@dataclass
class SceneSpec:
    size: tuple
    resolution: int
    fps: float
    frames: int
    liquid: list = field(default_factory=list)
    obstacles: list = field(default_factory=list)
    open_sides: tuple = ()
    motion: dict | None = None
    name: str = "scene"
    # the renders' camera (output only): azimuth and elevation in degrees, distance in
    # domain diagonals, about the domain's centre; None = (35, 28, 1.25)
    camera: dict | None = None

    @classmethod
    def from_dict(cls, d, prefix="scene"):
        d = dict(d)

        def num(key, cast=float, low=None, strict=True):
            if key not in d or d[key] is None:
                raise ConfigError(f"{prefix}.{key}", None, "required")
            try:
                x = cast(d[key])
                if cast is int and float(d[key]) != x:
                    raise ValueError
            except (TypeError, ValueError):
                raise ConfigError(f"{prefix}.{key}", d[key], f"a {cast.__name__}") from None
            if low is not None and (x <= low if strict else x < low) or not np.isfinite(x):
                rel = ">" if strict else ">="
                raise ConfigError(f"{prefix}.{key}", d[key], f"a {cast.__name__} {rel} {low}")
            return x

        size = d.get("size")
        try:
            size = tuple(float(s) for s in size)
            assert len(size) == 3 and all(s > 0 and np.isfinite(s) for s in size)
        except (TypeError, ValueError, AssertionError):
            raise ConfigError(f"{prefix}.size", d.get("size"),
                              "three lengths > 0 in metres") from None
        res = num("resolution", int, 8, strict=False)
        grid_shape = Grid(size, res).shape
        if min(grid_shape) < 2:
            raise ConfigError(f"{prefix}.resolution", res, f"large enough for >= 2 cells on every "
                              f"axis (this size gives {grid_shape})")
        fps = num("fps", float, 0.0)
        frames = num("frames", int, 0, strict=False)
        sides = tuple(d.get("open_sides") or ())
        for s in sides:
            if s not in SIDES:
                raise ConfigError(f"{prefix}.open_sides", list(sides), f"a subset of {list(SIDES)}")
        motion = d.get("motion")
        if motion is not None:
            motion = dict(motion)
            if motion.get("axis") not in ("x", "y", "z"):
                raise ConfigError(f"{prefix}.motion.axis", motion.get("axis"), "one of x, y, z")
            for key in ("amplitude", "period"):
                try:
                    ok = float(motion.get(key)) > 0
                except (TypeError, ValueError):
                    ok = False
                if not ok:
                    raise ConfigError(f"{prefix}.motion.{key}", motion.get(key), "a number > 0")
        camera = d.get("camera")
        if camera is not None:
            camera = dict(camera)
            for key in camera:
                try:
                    ok = key in CAMERA_KEYS and np.isfinite(float(camera[key])) and \
                        (key != "distance" or float(camera[key]) > 0)
                except (TypeError, ValueError):
                    ok = False
                if not ok:
                    raise ConfigError(f"{prefix}.camera.{key}", camera[key],
                                      f"numbers for {list(CAMERA_KEYS)} (distance > 0)")
            camera = {k: float(v) for k, v in camera.items()}
        return cls(size, res, fps, frames, list(d.get("liquid") or []),
                   list(d.get("obstacles") or []), sides, motion, str(d.get("name", "scene")),
                   camera)


CAMERA_KEYS = ("azimuth", "elevation", "distance")
_LENGTHS = ("min", "max", "center", "radius", "height", "base", "depth", "amplitude", "size")


def scale_scene(d: dict, k: float) -> dict:
    """The same scene k times larger: the domain and every shape length scaled by k
    (for the paper's fixed-dx scale expansion, run it at k times the resolution)."""
    if k == 1:
        return d
    out = dict(d)
    out["size"] = [float(x) * k for x in d["size"]]

    def scale_shape(sh):
        sh = dict(sh)
        for key in _LENGTHS:
            if key in sh and sh[key] is not None:
                v = sh[key]
                sh[key] = [float(x) * k for x in v] if isinstance(v, (list, tuple)) else \
                    float(v) * k
        if "heights" in sh:
            sh["heights"] = [[float(x) * k for x in row] for row in sh["heights"]]
        return sh

    out["liquid"] = [scale_shape(s) for s in d.get("liquid") or []]
    out["obstacles"] = [scale_shape(s) for s in d.get("obstacles") or []]
    if d.get("motion"):
        out["motion"] = dict(d["motion"], amplitude=float(d["motion"]["amplitude"]) * k)
    return out


@dataclass
class SimParams:
    """Numerical settings (validated); see conf/simulate.yaml for their meaning."""

    cfl: float = 1.0
    flip_ratio: float = 0.95
    max_substeps: int = 32
    band: float = 5.0
    gravity: float = 9.81
    rho: float = 1000.0
    seed: int = 0
    active_region: bool = True
    fluid_only: bool = True
    free_surface: str = "ghost"  # ghost | cell (see sim/poisson.py)
    surface_fit: str = "splat"  # splat | linear: phi from f (see sim/levelset.py)
    thin_sheets: bool = True  # cells with 0 < f < 1/2 keep their distance (sim/levelset.py)
    volume_correction: bool = True  # the rest-density correction (sim/poisson.py)
    volume_stiffness: float = 1.0  # the share of a cell's volume error corrected per step
    volume_mode: str = "auto"  # auto | position | velocity: what the correction changes
    volume_tol: float = 0.1  # position: the relative residual of its displacement solve
    volume_warm_start: bool = True  # position: that solve starts from the last step's answer
    volume_path: str = "mid"  # position: where a particle reads its displacement: mid|start|rk2
    volume_every: str = "step"  # position: correct every substep, or on a frame's last (frame)
    overlap: str = "auto"  # the inside sweep beside the position solve: auto (2 threads) | on | off
    jitter: float = 0.05  # seeding: particles anywhere in their sub-cell (1) .. at its centre (0)
    surface_band: float = 2.0  # seeding: cells below the surface seeded unjittered
    kernels: str = "fast"  # fast | reference: the step's kernels (debug: the previous ones)

    @classmethod
    def from_dict(cls, d, prefix="sim"):
        p = cls(**{k: v for k, v in dict(d).items() if k in cls.__dataclass_fields__})
        checks = [("cfl", p.cfl > 0, "a number > 0"),
                  ("flip_ratio", 0 <= p.flip_ratio <= 1, "a number in [0, 1]"),
                  ("max_substeps", int(p.max_substeps) >= 1, "an integer >= 1"),
                  ("band", p.band >= 2, "a number >= 2 (cells)"),
                  ("rho", p.rho > 0, "a number > 0 (kg/m^3)"),
                  ("free_surface", p.free_surface in FREE_SURFACES,
                   f"one of {list(FREE_SURFACES)}"),
                  ("surface_fit", p.surface_fit in SURFACE_FITS, f"one of {list(SURFACE_FITS)}"),
                  ("volume_stiffness", 0 <= p.volume_stiffness <= 1, "a number in [0, 1]"),
                  ("volume_mode", p.volume_mode in VOLUME_MODES, f"one of {list(VOLUME_MODES)}"),
                  ("volume_tol", 0 < p.volume_tol < 1, "a number in (0, 1)"),
                  ("volume_path", p.volume_path in VOLUME_PATHS, f"one of {list(VOLUME_PATHS)}"),
                  ("volume_every", p.volume_every in VOLUME_EVERY, f"one of {list(VOLUME_EVERY)}"),
                  ("overlap", p.overlap in OVERLAP, f"one of {list(OVERLAP)}"),
                  ("jitter", 0 <= p.jitter <= 1, "a number in [0, 1]"),
                  ("surface_band", p.surface_band >= 0, "a number >= 0 (cells)"),
                  ("kernels", p.kernels in KERNELS, f"one of {list(KERNELS)}")]
        for key, ok, what in checks:
            if not ok:
                raise ConfigError(f"{prefix}.{key}", getattr(p, key), what)
        p.max_substeps = int(p.max_substeps)
        if not p.volume_correction and p.jitter < LOW_JITTER:
            warnings.warn(f"{prefix}.volume_correction=false with {prefix}.jitter={p.jitter}: "
                          "near-regular seeding clusters under compression without the "
                          "correction (the default dam break loses a fifth of its volume); "
                          f"set {prefix}.jitter=1 with the correction off", stacklevel=2)
        return p


FREE_SURFACES = ("cell", "ghost")
VOLUME_MODES = ("auto", "velocity", "position")
# position mode: start = the displacement at the particle's position when the step measured
# its density (one sample, with G2P's weights); rk2 = an RK2 path through it from the
# particle's advected position (two samples; the path before 2026-12-17 evening)
VOLUME_PATHS = ("start", "mid", "rk2")
OVERLAP = ("auto", "on", "off")
# position mode: the second solve every substep, or once a frame, on its last substep (the
# excess of the frame's substeps taken out at once)
VOLUME_EVERY = ("step", "frame")
KERNELS = ("fast", "reference")
LOW_JITTER = 0.5  # below this, the seeding is regular enough to need the volume correction


def resolve_volume_mode(mode: str, exact_solver: bool) -> str:
    """sim.volume_mode=auto: ``velocity`` (the source in d_hat) for a solver that
    iterates to a tolerance (``PressureSolver.exact``), ``position`` (a second solve moves
    the particles) for any other: an inexact solve of a velocity-carried correction
    compounds (README, "Volume correction")."""
    if mode != "auto":
        return mode
    return "velocity" if exact_solver else "position"


@dataclass
class InitialState:
    grid: Grid
    solid: np.ndarray  # uint8 (nx, ny, nz)
    positions: np.ndarray  # (n, 3) metres
    velocities: np.ndarray  # (n, 3) m/s
    obstacles: list
    liquid: list
    removed_in_solids: int


def build_initial_state(spec: SceneSpec, seed: int = 0, mesh_loader=None, array_loader=None,
                        jitter: float = 1.0, surface_band: float = 0.0):
    """Voxelise the obstacles and seed the liquid; a pure function of (spec, seed, jitter,
    surface_band)."""
    grid = Grid(tuple(spec.size), spec.resolution, tuple(spec.open_sides))
    extent = grid.extent
    loaders = {"mesh": mesh_loader or _no_loader, "array": array_loader or _no_loader}
    obstacles = [parse_shape(s, f"scene.obstacles[{i}]", extent, OBSTACLE_SHAPES, loaders)
                 for i, s in enumerate(spec.obstacles)]
    liquid = [parse_shape(s, f"scene.liquid[{i}]", extent, LIQUID_SHAPES, loaders)
              for i, s in enumerate(spec.liquid)]
    solid = np.zeros(grid.shape, np.uint8)
    for ob in obstacles:
        solid |= voxelise(ob, grid)

    def in_liquid(pts):
        m = np.zeros(len(pts), bool)
        for sh in liquid:
            m |= inside(sh, pts, extent)
        return m

    from neuroflip.sim.particles import seed_particles

    rng = np.random.default_rng(seed)
    pos, dropped = seed_particles(in_liquid, solid, grid.dx, rng, jitter, surface_band)
    vel = np.zeros_like(pos)
    for sh in liquid:  # initial velocities, last shape wins where shapes overlap
        if "velocity" in sh:
            vel[inside(sh, pos, extent)] = sh["velocity"]
    if dropped:
        warnings.warn(f"{dropped} liquid particles overlapped obstacles and were removed",
                      stacklevel=2)
    return InitialState(grid, solid, pos, vel, obstacles, liquid, dropped)

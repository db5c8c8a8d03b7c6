"""What every app does with a config: build the scene, the solver, the simulation."""

from __future__ import annotations

import logging
import sys
import warnings

from omegaconf import DictConfig, OmegaConf

from neuroflip.io.loaders import load_array, load_mesh
from neuroflip.sim.errors import ConfigError
from neuroflip.sim.scene import SceneSpec, SimParams, scale_scene
from neuroflip.sim.simulation import Simulation
from neuroflip.sim.solvers import make_solver

log = logging.getLogger("neuroflip")


def scene_spec(cfg: DictConfig) -> SceneSpec:
    scene = OmegaConf.to_container(cfg.scene, resolve=True)
    if cfg.get("resolution") is not None:
        scene["resolution"] = cfg.resolution
    if cfg.get("frames") is not None:
        scene["frames"] = cfg.frames
    k = cfg.get("scale") or 1.0
    if float(k) <= 0:
        raise ConfigError("scale", k, "a number > 0")
    return SceneSpec.from_dict(scale_scene(scene, float(k)))


def solver_from_config(solver_cfg) -> object:
    opts = OmegaConf.to_container(solver_cfg, resolve=True) if not isinstance(solver_cfg, dict) \
        else dict(solver_cfg)
    name = opts.pop("name", None)
    try:
        if name in ("nn", "hybrid"):
            from neuroflip.learn.nn_solver import HybridSolver, NNSolver

            return (NNSolver if name == "nn" else HybridSolver)(**opts)
        return make_solver(name, **opts)
    except TypeError as e:
        raise ConfigError("solver", opts, f"options of solver '{name}' ({e})") from None


def solver_conf(name: str) -> dict:
    """conf/solver/<name>.yaml as a dict, with the group defaults it names merged under it
    (nn_guarded.yaml is nn.yaml with its own keys on top), as Hydra composes it."""
    from pathlib import Path

    path = Path(CONF_DIR) / "solver" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError("solver", name, "names of files in conf/solver/")
    conf = OmegaConf.load(path)
    merged = OmegaConf.create()
    for entry in conf.get("defaults", []):
        merged = OmegaConf.merge(merged, {} if entry == "_self_" else solver_conf(str(entry)))
    merged = OmegaConf.merge(merged, {k: v for k, v in conf.items() if k != "defaults"})
    return OmegaConf.to_container(merged, resolve=True)


def build_simulation(cfg: DictConfig, capture=frozenset(), solver=None) -> Simulation:
    """Validate the config and set up the simulation; raises ConfigError on bad input."""
    if cfg.get("threads") is not None:
        import numba

        t = int(cfg.threads)
        if not 1 <= t <= numba.config.NUMBA_NUM_THREADS:
            raise ConfigError("threads", cfg.threads,
                              f"an integer in [1, {numba.config.NUMBA_NUM_THREADS}]")
        numba.set_num_threads(t)
    spec = scene_spec(cfg)
    params = SimParams.from_dict(OmegaConf.to_container(cfg.sim, resolve=True))
    solver = solver if solver is not None else solver_from_config(cfg.solver)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sim = Simulation(spec, params, solver, mesh_loader=load_mesh, array_loader=load_array,
                         capture=capture)
    for w in caught:
        log.warning(str(w.message))
    return sim


def exit_bad_config(e: ConfigError):
    """The contract for bad values: one line on stderr, exit status 2."""
    print(f"neuroflip: error: {e}", file=sys.stderr)
    log.error(str(e))
    sys.exit(2)


# Absolute path of the config tree (conf/ at the project root, linked into the package).
CONF_DIR = str((__import__("pathlib").Path(__file__).resolve().parent.parent / "conf").resolve())

"""What every command does with a config: build the scene, the solver, the simulation.

Configs are OmegaConf nodes as Hydra composes them from ``conf/``; ``compose`` gives the
same from Python (a notebook, a test) through Hydra's compose API.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from neuroflip.io.loaders import load_array, load_mesh
from neuroflip.sim.errors import ConfigError
from neuroflip.sim.scene import SceneSpec, SimParams, scale_scene
from neuroflip.sim.simulation import Simulation
from neuroflip.sim.solvers import make_solver

log = logging.getLogger("neuroflip")

# Absolute path of the config tree (conf/ at the project root, linked into the package).
CONF_DIR = str((Path(__file__).resolve().parent.parent / "conf").resolve())

# the solvers conf/solver/ defines that need no network
CLASSICAL = ("pcg", "warm_pcg", "jacobi", "gauss_seidel")


def compose(config_name: str, overrides=()) -> DictConfig:
    """conf/<config_name>.yaml with command-line style overrides, as the command composes
    it (``compose("bench", ["task=pareto", "pareto.loop=false"])``)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return hydra_compose(config_name, overrides=list(overrides))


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


def with_scene(cfg: DictConfig, scene: str, key: str) -> DictConfig:
    """A copy of cfg with conf/scene/<scene>.yaml as its scene; ``key`` names the config
    key the scene name came from, for the error message."""
    path = Path(CONF_DIR) / "scene" / f"{scene}.yaml"
    if not path.is_file():
        raise ConfigError(key, scene, "names of files in conf/scene/")
    c = cfg.copy()
    OmegaConf.update(c, "scene", OmegaConf.load(path), merge=False)
    return c


def with_sim(cfg: DictConfig, sim_keys: dict) -> DictConfig:
    """A copy of cfg with the given sim.* keys set (name -> value)."""
    c = cfg.copy()
    for key, value in sim_keys.items():
        OmegaConf.update(c, f"sim.{key}", value)
    return c


def solver_from_config(solver_cfg) -> object:
    """A solver from its config ({name: ..., options}): a DictConfig or a dict."""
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
    path = Path(CONF_DIR) / "solver" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError("solver", name, "names of files in conf/solver/")
    conf = OmegaConf.load(path)
    merged = OmegaConf.create()
    for entry in conf.get("defaults", []):
        merged = OmegaConf.merge(merged, {} if entry == "_self_" else solver_conf(str(entry)))
    merged = OmegaConf.merge(merged, {k: v for k, v in conf.items() if k != "defaults"})
    return OmegaConf.to_container(merged, resolve=True)


def parse_solver(entry: str, nn_opts: dict):
    """A solver entry of evaluate and bench ('LABEL:SPEC' or 'SPEC', SPEC one of the
    classical solvers, nn, guarded[@PATH], hybrid[@PATH] or PATH.ckpt) and the options of
    every network -> (label, solver config dict)."""
    entry = str(entry)
    label, spec = entry.split(":", 1) if ":" in entry and not entry.startswith("/") else (
        None, entry)
    if spec in CLASSICAL:
        return label or spec, solver_conf(spec)
    net = {k: v for k, v in nn_opts.items() if k != "guard_bound"}  # every network's options
    ckpt = spec.split("@", 1)[1] if "@" in spec else None
    if spec.startswith("hybrid"):  # hybrid (shipped network) or hybrid@PATH.ckpt
        return label or "hybrid", {"name": "hybrid", "checkpoint": ckpt,
                                   **{k: v for k, v in net.items()
                                      if k not in ("max_residual", "fallback")}}
    if spec.startswith("guarded"):  # guarded (shipped network) or guarded@PATH.ckpt
        guard = solver_conf("nn_guarded")
        bound = nn_opts.get("guard_bound")
        return label or "guarded", {**net, "name": "nn", "checkpoint": ckpt,
                                    "fallback": guard["fallback"],
                                    "max_residual": guard["max_residual"] if bound is None
                                    else bound}
    if spec == "nn" or spec.endswith(".ckpt"):
        ckpt = None if spec == "nn" else spec
        name = label or ("nn" if ckpt is None else Path(spec).parent.parent.name or Path(spec).stem)
        return name, {"name": "nn", "checkpoint": ckpt, **net}
    from neuroflip.learn.nn_solver import carried_networks

    if spec in carried_networks():  # another network the package carries (local56)
        return label or spec, {"name": "nn", "checkpoint": spec, **net}
    raise ConfigError("solvers", entry, f"one of {list(CLASSICAL)}, nn, guarded[@PATH], "
                      f"hybrid[@PATH], a path to a .ckpt or a carried network "
                      f"({', '.join(carried_networks())}) (optionally LABEL:SPEC)")


def solver_entry(entry: str, cfg: DictConfig):
    """``parse_solver`` with the options of the config's ``nn`` section (evaluate, bench)."""
    return parse_solver(entry, OmegaConf.to_container(cfg.nn, resolve=True))


def check_threads(threads, key="threads", value=None):
    """Raise ConfigError unless ``threads`` is an integer in [1, cores]; ``value`` is what
    the message shows (default: threads)."""
    import numba

    if not 1 <= int(threads) <= numba.config.NUMBA_NUM_THREADS:
        what = "an integer" if value is None else "integers"
        raise ConfigError(key, threads if value is None else value,
                          f"{what} in [1, {numba.config.NUMBA_NUM_THREADS}]")


def set_threads(threads, key="threads"):
    """numba's thread count (None: leave it); raises ConfigError outside [1, cores]."""
    if threads is None:
        return
    import numba

    check_threads(threads, key)
    numba.set_num_threads(int(threads))


def build_simulation(cfg: DictConfig, capture=frozenset(), solver=None) -> Simulation:
    """Validate the config (scene, sim, solver, threads) and set up the simulation; raises
    ConfigError on bad input. ``solver`` replaces the config's own."""
    set_threads(cfg.get("threads"))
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

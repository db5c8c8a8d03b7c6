"""Datasets: randomized scenes solved by PCG, stored as HDF5 frame records.

Each simulation goes into its own file (written under a temporary name, renamed
when complete); the index file ``output`` links every finished one and is
replaced atomically after each. Rerunning skips finished simulations, so an
interrupted run loses at most the simulation in progress.
"""

from __future__ import annotations

import logging
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

import neuroflip
from neuroflip.io.dataset import SimWriter, index_config, sim_is_complete, sims_dir, write_index
from neuroflip.io.loaders import load_array, load_mesh
from neuroflip.io.runs import write_json_atomic
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.families import FAMILIES, make_scene
from neuroflip.sim.scene import SceneSpec, SimParams, resolve_volume_mode
from neuroflip.sim.simulation import RECORD_FIELDS, Simulation
from neuroflip.sim.solvers import PCGSolver

log = logging.getLogger("neuroflip.generate")

SPLITS = ("train", "val", "test")

# sim.* keys added after the first datasets were made, each with the value that does what
# the code did before the key existed: an index written before then has these values
SIM_KEYS_ADDED = {"free_surface": "cell", "volume_correction": False, "volume_stiffness": 0.5,
                  "jitter": 1.0, "surface_fit": "linear", "surface_band": 0.0,
                  "thin_sheets": False, "volume_mode": "velocity", "volume_tol": 0.01,
                  "volume_warm_start": False, "volume_path": "rk2", "volume_every": "step"}


# keys of the preset and the top level added later, with the values of the code before
PRESET_KEYS_ADDED = {"substeps": "last"}
PCG_DRIVER = {"name": "pcg"}
SUBSTEPS = ("last", "all")


def driver_config(cfg) -> dict:
    """What advances the simulations: ``pcg`` (the targets' own solver; the paper) or
    ``nn`` (a network in the loop, its states stored with PCG's solution of the same
    system as the target: DAgger / solver-in-the-loop data)."""
    d = OmegaConf.to_container(cfg.driver, resolve=True) if cfg.get("driver") else PCG_DRIVER
    if d.get("name", "pcg") == "pcg":
        return dict(PCG_DRIVER)
    if d.get("name") != "nn":
        raise ConfigError("driver.name", d.get("name"), "pcg or nn")
    if not d.get("checkpoint"):
        raise ConfigError("driver.checkpoint", d.get("checkpoint"),
                          "the network that drives the simulations (a .ckpt path)")
    if d.get("fallback", "error") not in ("error", "pcg"):
        raise ConfigError("driver.fallback", d.get("fallback"), "error or pcg")
    keys = ("name", "checkpoint", "warmup_frames", "max_residual", "mass_fix", "fallback",
            "max_courant")
    out = {k: d[k] for k in keys if k in d}
    if out.get("max_courant") is None:  # the default: datasets made before agree
        out.pop("max_courant", None)
    if out.get("fallback", "error") == "error":  # the default: datasets made before agree
        out.pop("fallback", None)
    return out


# sim.* keys that change how fast frames are made, not what they hold (the kernels give
# the same frames within round-off): not part of a dataset's identity
SIM_SPEED_KEYS = ("kernels", "overlap")
# sim.* keys read by the position correction alone (sim.volume_mode=position): a dataset
# made in the velocity mode (PCG's) holds the same frames whatever they are, so they are
# not part of its identity either (their defaults changed on 2026-12-17 and 12-18, and an
# index written before then would otherwise not resume)
POSITION_KEYS = ("volume_tol", "volume_warm_start", "volume_path", "volume_every")


def identity_sim(sim: dict) -> dict:
    """The sim.* keys of a dataset's identity: all but the speed keys and, in the velocity
    mode, the position correction's."""
    drop = SIM_SPEED_KEYS + (POSITION_KEYS if sim.get("volume_mode") == "velocity" else ())
    return {k: v for k, v in sim.items() if k not in drop}


def data_config(cfg) -> dict:
    """The keys that define a dataset's contents (compared when an index already exists)."""
    sim = OmegaConf.to_container(cfg.sim, resolve=True)
    driver = driver_config(cfg)
    if "volume_mode" in sim:  # auto as the driver resolves it (PCG: velocity; a network:
        # position): an index made before the key, by PCG, holds the velocity mode's systems
        sim["volume_mode"] = resolve_volume_mode(sim["volume_mode"], driver["name"] == "pcg")
    return {"preset": {**PRESET_KEYS_ADDED, **OmegaConf.to_container(cfg.preset, resolve=True)},
            "sim": identity_sim(sim),
            "shard": int(cfg.shard), "seed_base": int(cfg.seed_base),
            "tolerance": float(cfg.tolerance), "max_iters": int(cfg.max_iters),
            "driver": driver}


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differing_keys(a: dict, b: dict):
    fa, fb = _flatten(a), _flatten(b)
    return sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))


def plan(cfg):
    """(family, seed, split) of every simulation of this shard, in order."""
    pre = cfg.preset
    for fam in pre.families:
        if fam not in FAMILIES:
            raise ConfigError("preset.families", list(pre.families), f"names from {list(FAMILIES)}")
    for key in ("resolution", "frames", "every"):
        if int(pre[key]) < (8 if key == "resolution" else 1):
            raise ConfigError(f"preset.{key}", pre[key], "an integer >= 8" if key == "resolution"
                              else "an integer >= 1")
    if pre.get("substeps", "last") not in SUBSTEPS:
        raise ConfigError("preset.substeps", pre.get("substeps"), f"one of {list(SUBSTEPS)}")
    if not 0 < float(cfg.tolerance) < 1:
        raise ConfigError("tolerance", cfg.tolerance, "a relative residual in (0, 1)")
    out = []
    for fam in pre.families:
        i = 0
        for split in SPLITS:
            n = int(pre.splits.get(split, 0))
            if n < 0:
                raise ConfigError(f"preset.splits.{split}", n, "an integer >= 0")
            for _ in range(n):
                out.append((fam, int(cfg.seed_base) + 1000 * int(cfg.shard) + i, split))
                i += 1
    return out


def simulate_one(cfg, family, seed, split, path, bar):
    """Run one simulation and write its file; returns its statistics."""
    pre = cfg.preset
    scene = make_scene(family, seed, pre.resolution, pre.frames, pre.fps)
    spec = SceneSpec.from_dict(scene)
    params = SimParams.from_dict({**OmegaConf.to_container(cfg.sim, resolve=True), "seed": seed})
    pcg = PCGSolver(tol=float(cfg.tolerance), max_iters=int(cfg.max_iters))
    driver = driver_config(cfg)
    if driver["name"] == "nn":
        from neuroflip.learn.nn_solver import NNSolver

        solver = NNSolver(**{k: v for k, v in driver.items() if k != "name"})
    else:
        solver = pcg
    sim = Simulation(spec, params, solver, mesh_loader=load_mesh, array_loader=load_array,
                     capture=RECORD_FIELDS)
    attrs = {"family": family, "seed": seed, "split": split, "scene": yaml.safe_dump(scene),
             "resolution": int(pre.resolution), "grid_shape": np.array(sim.grid.shape),
             "dx": sim.dx, "fps": float(pre.fps), "every": int(pre.every), "solver": "pcg",
             "tolerance": float(cfg.tolerance), "open_mask": sim.open_mask,
             "version": neuroflip.__version__, "driver": yaml.safe_dump(driver),
             "substeps": str(pre.get("substeps", "last"))}
    writer = SimWriter(path, attrs)
    every, tol = int(pre.every), float(cfg.tolerance)
    all_substeps = pre.get("substeps", "last") == "all"
    count = {"write_s": 0.0, "unconverged": 0, "samples": 0}

    def store(system, result, name, frame):
        if driver["name"] == "nn":  # the target: PCG's solution of the loop's own system
            result = pcg.solve(system)
        if result.residual > tol:
            count["unconverged"] += 1  # not a target: counted, not stored
            return
        tw = time.perf_counter()
        arrays, fattrs = sim.frame_record(system, result, frame)
        writer.add_frame(name, arrays, fattrs)
        count["samples"] += system.n
        count["write_s"] += time.perf_counter() - tw

    def on_step(system, result, k):
        frame = sim.frame + 1
        if frame % every == 0:
            store(system, result, f"{frame:06d}_{k:02d}", frame)

    stopped = ""
    t0 = time.perf_counter()
    try:
        for _ in range(spec.frames):
            try:
                sim.advance_frame(on_step if all_substeps else None)
            except SimulationError as e:
                if driver["name"] != "nn":
                    raise
                # the network left the rails: its states so far are the data; say where
                stopped = str(e)
                log.warning("%s: the driving network stopped the simulation: %s", path.stem, e)
                bar.update(spec.frames - sim.frame)
                break
            bar.update()
            if not all_substeps and sim.frame % every == 0:
                store(sim.last_system, sim.last_result, sim.frame, sim.frame)
        tw = time.perf_counter()
        writer.finish(unconverged=count["unconverged"], fluid_samples=count["samples"],
                      stopped=stopped)
    except BaseException:
        writer.abort()
        raise
    write_s = count["write_s"] + time.perf_counter() - tw
    return {"name": path.stem, "frames_stored": writer.n, "unconverged": count["unconverged"],
            "fluid_samples": count["samples"], "wall_s": time.perf_counter() - t0,
            "write_s": write_s, "stopped": stopped,
            "bytes": path.stat().st_size}


def generate(cfg: DictConfig, run_dir: Path) -> dict:
    jobs = plan(cfg)
    index = Path(cfg.output)
    folder = sims_dir(index)
    want = data_config(cfg)
    want_yaml = yaml.safe_dump(want, sort_keys=True)
    if index.exists():
        have = yaml.safe_load(index_config(index)) or {}
        if isinstance(have.get("sim"), dict):  # an older index resumes where nothing changed
            have["sim"] = identity_sim({**SIM_KEYS_ADDED, **have["sim"]})
        if isinstance(have.get("preset"), dict):
            have["preset"] = {**PRESET_KEYS_ADDED, **have["preset"]}
        if have:
            have.setdefault("driver", dict(PCG_DRIVER))
        diff = differing_keys(have, want)
        if diff and not cfg.overwrite:
            raise ConfigError("output", str(index), "a dataset made with the same config, or "
                              f"overwrite=true (differing keys: {', '.join(diff)})")
        if diff:
            index.unlink()
            shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("*.tmp"):  # what a killed run left half-written
        stale.unlink()
    paths = [folder / f"{fam}_{seed:05d}.h5" for fam, seed, _ in jobs]
    done = [p for p in paths if p.exists() and sim_is_complete(p)]
    write_index(index, done, want_yaml)
    todo = [(j, p) for j, p in zip(jobs, paths) if p not in done]
    log.info("%s: %d simulations planned, %d finished before, %d to run", index, len(jobs),
             len(done), len(todo))
    stats = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(todo) * int(cfg.preset.frames), unit="frame", file=sys.stderr,
               disable=not cfg.progress, desc=f"{cfg.preset.name}")
    try:
        for n, ((fam, seed, split), path) in enumerate(todo):
            bar.set_postfix_str(f"sim {n + 1}/{len(todo)} {path.stem}")
            stats.append(simulate_one(cfg, fam, seed, split, path, bar))
            done.append(path)
            write_index(index, [p for p in paths if p in done], want_yaml)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    write_s = sum(s["write_s"] for s in stats)
    summary = {
        "index": str(index), "simulations_planned": len(jobs),
        "simulations_skipped": len(jobs) - len(todo), "simulations_run": len(stats),
        "frames_stored": sum(s["frames_stored"] for s in stats),
        "unconverged_frames_not_stored": sum(s["unconverged"] for s in stats),
        "fluid_samples": sum(s["fluid_samples"] for s in stats),
        "wall_s": wall, "write_s": write_s,
        "write_fraction": write_s / wall if wall > 0 else 0.0,
        "bytes": sum(s["bytes"] for s in stats),
        "simulations": stats, "config": want,
    }
    if summary["fluid_samples"]:
        summary["bytes_per_fluid_sample"] = summary["bytes"] / summary["fluid_samples"]
    write_json_atomic(run_dir / "summary.json", summary)
    log.info("%d simulations in %.1f s (writing %.1f%% of it), %d frames, %d FLUID samples, "
             "%d unconverged frames skipped -> %s", len(stats), wall,
             100 * summary["write_fraction"], summary["frames_stored"], summary["fluid_samples"],
             summary["unconverged_frames_not_stored"], index)
    return summary

"""Bad input at every command line: a bad value exits 2 with one line naming the key, the
value and what is accepted; an unknown choice gets Hydra's list of the valid ones. (The
simulator's own cases are in test_cli.py, the dataset's in test_data.py, training's and
the network's in test_learn.py and test_nn_solver.py.)"""

import os
import shutil
import subprocess
import sys

import pytest


def exe(name):
    return shutil.which(name) or os.path.join(os.path.dirname(sys.executable), name)


def run(tmp_path, app, *args):
    out = tmp_path / "run"
    p = subprocess.run([exe(app), f"hydra.run.dir={out}", *args], capture_output=True,
                       text=True, timeout=600)
    return p, out


@pytest.mark.parametrize("app,args,key", [
    ("neuroflip-simulate", ["solver=nn_guarded", "solver.max_residual=0"],
     "solver.max_residual=0"),
    ("neuroflip-simulate", ["solver=nn", "solver.fallback=retry"], "solver.fallback='retry'"),
    ("neuroflip-simulate", ["solver=nn_guarded", "solver.max_residual=abc"],
     "solver.max_residual='abc'"),
    ("neuroflip-simulate", ["solver=jacobi", "solver.tol=null", "solver.max_iters=null"],
     "solver.max_iters"),
    ("neuroflip-simulate", ["solver=nn", "solver.checkpoint=/no/such.ckpt"],
     "solver.checkpoint='/no/such.ckpt'"),
    ("neuroflip-simulate", ["sim.free_surface=smooth"], "sim.free_surface='smooth'"),
    ("neuroflip-simulate", ["solver=nn", "solver.mass_fix=bogus"], "solver.mass_fix='bogus'"),
    ("neuroflip-simulate", ["sim.volume_stiffness=2"], "sim.volume_stiffness=2"),
    ("neuroflip-evaluate", ["solvers=[/no/such.ckpt]", "progress=false"],
     "solver.checkpoint='/no/such.ckpt'"),
    ("neuroflip-evaluate", ["solvers=[multigrid]"], "solvers='multigrid'"),
    ("neuroflip-evaluate", ["solvers=[pcg,pcg]"], "solvers=["),
    ("neuroflip-generate", ["preset.families=[nope]"], "preset.families=['nope']"),
    ("neuroflip-generate", ["driver.name=nn", "driver.checkpoint=x.ckpt",
                            "driver.fallback=correct"], "driver.fallback='correct'"),
    ("neuroflip-train", ["data.path=/no/such.h5"], "/no/such.h5"),
    ("neuroflip-train", ["model.activation=softplus"], "model.activation='softplus'"),
    ("neuroflip-train", ["loss.normalize=cells"], "loss.normalize='cells'"),
    ("neuroflip-train", ["data.train_sims=0"], "data.train_sims=0"),
    ("neuroflip-bench", ["task=nope"], "task='nope'"),
    ("neuroflip-bench", ["task=pareto", "pareto.networks=[x:/no/such.ckpt]"],
     "pareto.networks='x:/no/such.ckpt'"),
    ("neuroflip-bench", ["task=pareto", "pareto.scene=nowhere"], "pareto.scene='nowhere'"),
    ("neuroflip-bench", ["task=stress", "stress.cases=[nope]"], "stress.cases=['nope']"),
    ("neuroflip-bench", ["task=table1", "table1.scenes=[nowhere]"], "table1.scenes='nowhere'"),
    ("neuroflip-bench", ["thread_counts=[0]"], "thread_counts=[0]"),
])
def test_bad_value_exits_2_with_one_line(tmp_path, app, args, key):
    p, _ = run(tmp_path, app, *args)
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    lines = [line for line in p.stderr.splitlines()
             if line.strip() and not line.startswith("Seed set")]
    assert len(lines) == 1 and lines[0].startswith("neuroflip: error: " + key), p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize("app,override,group,valid", [
    ("neuroflip-train", "features=gamma", "features", "beta2"),
    ("neuroflip-train", "loss=huber", "loss", "default"),
    ("neuroflip-generate", "preset=huge", "preset", "small"),
    ("neuroflip-evaluate", "scene=nowhere", "scene", "dam_break"),
    ("neuroflip-bench", "solver=multigrid", "solver", "nn_guarded"),
])
def test_unknown_choice_lists_the_valid_ones(tmp_path, app, override, group, valid):
    p, _ = run(tmp_path, app, override)
    assert p.returncode != 0
    assert f"Available options in '{group}'" in p.stderr and valid in p.stderr


def test_correction_off_with_regular_seeding_warns():
    import warnings

    from neuroflip.sim.scene import SimParams

    with pytest.warns(UserWarning, match="jitter=1 with the correction off"):
        SimParams.from_dict({"volume_correction": False})  # default jitter 0.05
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SimParams.from_dict({"volume_correction": False, "jitter": 1.0})
        SimParams.from_dict({})

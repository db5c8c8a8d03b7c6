"""The command-line contract: outputs, bad input (exit 2, one line), numerical failure."""

import csv
import json
import os
import shutil
import subprocess
import sys

import h5py
import pytest

EXE = shutil.which("neuroflip-simulate") or os.path.join(os.path.dirname(sys.executable),
                                                          "neuroflip-simulate")


def run(tmp_path, *args):
    out = tmp_path / "run"
    p = subprocess.run([EXE, f"hydra.run.dir={out}", "progress=false", *args],
                       capture_output=True, text=True, timeout=600)
    return p, out


def test_simulate_writes_metrics_summary_renders_and_frames(tmp_path):
    p, out = run(tmp_path, "scene=dam_obstacles", "resolution=16", "frames=4",
                 "output.render_every=2", "output.frames_every=2")
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3, 4]
    assert list(rows[0]) == ["frame", "time", "substeps", "dt", "fluid_cells", "particles",
                             "solver", "solver_iters", "solver_residual", "solve_ms", "step_ms",
                             "div_mean_abs", "div_max_abs", "volume", "volume_ratio",
                             "kinetic_energy", "pcg_fallbacks", "nn_corrections"]
    assert all(float(r["solver_residual"]) <= 1e-5 for r in rows)
    summary = json.load(open(out / "summary.json"))
    assert summary["status"] == "ok" and summary["frames"] == 4
    # every output at frames K, 2K, ... (the state at the end of each), like frames.h5
    assert sorted(os.listdir(out / "renders")) == ["frame_000002.png", "frame_000004.png"]
    with h5py.File(out / "frames.h5") as h:
        assert sorted(h["frames"]) == ["000002", "000004"]
        g = h["frames/000004"]
        assert {"flags", "phi", "p", "div", "particles"} <= set(g)
        assert g["particles"].shape[1] == 3
        assert {"time", "dt", "dx", "rho"} <= set(g.attrs)


@pytest.mark.parametrize("override,key", [
    ("resolution=4", "scene.resolution"),
    ("scene.fps=0", "scene.fps"),
    ("sim.cfl=0", "sim.cfl"),
    ("sim.cfl=-1", "sim.cfl"),
    ("scene.liquid=[{shape:sphere,center:[5,5,5],radius:0.1}]", "scene.liquid[0]"),
    ("scene=dam_mesh", "scene.obstacles[0].file"),
])
def test_bad_values_exit_2_with_one_line(tmp_path, override, key):
    extra = ["scene.obstacles.0.file=no_such_mesh.obj"] if override == "scene=dam_mesh" else []
    p, out = run(tmp_path, override, *extra)
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("neuroflip: error: " + key), p.stderr
    assert not (out / "metrics.csv").exists() and not (out / "summary.json").exists()


def test_unreadable_mesh_is_a_bad_value(tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("this is not a mesh\n")
    p, _ = run(tmp_path, "scene=dam_mesh", f"scene.obstacles.0.file={bad}")
    assert p.returncode == 2
    assert "scene.obstacles[0].file" in p.stderr


@pytest.mark.parametrize("override,group", [("scene=nowhere", "scene"),
                                            ("solver=multigrid", "solver")])
def test_unknown_choice_lists_valid_ones(tmp_path, override, group):
    p, _ = run(tmp_path, override)
    assert p.returncode != 0
    assert f"Available options in '{group}'" in p.stderr
    assert ("dam_break" if group == "scene" else "gauss_seidel") in p.stderr


def test_cfl_not_met_stops_cleanly_and_keeps_files(tmp_path):
    p, out = run(tmp_path, "scene=drop", "resolution=16", "frames=5", "sim.max_substeps=1",
                 "scene.liquid=[{shape:sphere,center:[0.5,0.5,0.5],radius:0.2,"
                 "velocity:[0,-30,0]}]")
    assert p.returncode == 1
    assert "frame 1, stage 'cfl'" in p.stderr
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 1  # frame 0 was written before the failure and survives
    assert json.load(open(out / "summary.json"))["status"].startswith("failed: frame 1")

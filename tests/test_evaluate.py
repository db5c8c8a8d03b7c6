"""neuroflip-evaluate end to end: several solvers on one scene, every output file."""

import csv
import json
import os
import shutil
import subprocess
import sys

EXE = shutil.which("neuroflip-evaluate") or os.path.join(os.path.dirname(sys.executable),
                                                          "neuroflip-evaluate")


def test_evaluate_compares_solvers_and_writes_every_output(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([EXE, f"hydra.run.dir={out}", "progress=false", "scene=dam_obstacles",
                        "resolution=20", "frames=12", "render_frames=[6]", "render_width=96",
                        "render_height=64", "solvers=[pcg,warm_pcg,guarded,hybrid,raw:nn]"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = {r["solver"]: r for r in csv.DictReader(open(out / "comparison.csv"))}
    assert list(rows) == ["pcg", "warm_pcg", "guarded", "hybrid", "raw"]
    assert all(r["status"] == "ok" and int(r["frames"]) == 12 for r in rows.values())
    # after the 8 PCG warm-up frames the guard corrects the network's steps; the raw one not
    assert int(rows["guarded"]["nn_corrections"]) > 0 and int(rows["raw"]["nn_corrections"]) == 0
    for label in rows:
        m = list(csv.DictReader(open(out / label / "metrics.csv")))
        assert len(m) == 13
    g = list(csv.DictReader(open(out / "guarded" / "metrics.csv")))
    assert all(float(r["solver_residual"]) <= 0.1 for r in g[1:])
    for name in ("divergence", "volume", "kinetic_energy", "solve_ms", "renders"):
        assert (out / f"{name}.png").stat().st_size > 5_000
    assert json.load(open(out / "summary.json"))["scene"] == "dam_obstacles"
    assert any(f.name.startswith("events") for f in (out / "tb").rglob("*"))

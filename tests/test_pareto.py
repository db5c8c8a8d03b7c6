"""neuroflip-bench task=pareto on a small scene: every measure, every output file."""

import csv
import json
import math
import os
import shutil
import subprocess
import sys

import pytest

from neuroflip.bench.pareto_report import pareto_front

BENCH = shutil.which("neuroflip-bench") or os.path.join(os.path.dirname(sys.executable),
                                                         "neuroflip-bench")


def test_pareto_front_keeps_only_undominated_points():
    xs = [1.0, 2.0, 3.0, 1.5, 4.0, math.nan]
    ys = [0.5, 0.1, 0.2, 0.6, 0.01, 0.0]
    assert pareto_front(xs, ys) == [0, 1, 4]


@pytest.fixture(scope="module")
def pareto_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pareto") / "run"
    p = subprocess.run([BENCH, "task=pareto", f"hydra.run.dir={out}", "progress=false",
                        "pareto.resolution=20", "pareto.systems=2", "pareto.every=2",
                        "pareto.warmup_frames=9", "pareto.repeats=1", "pareto.loop_frames=12",
                        "pareto.pcg_tols=[1e-2,1e-5,1e-7]", "pareto.jacobi_iters=[10,100]",
                        "pareto.gs_iters=[10]", "pareto.guard_bounds=[0.2]",
                        "pareto.hybrid_iters=[2]", "pareto.peer_tols=[1e-5]",
                        f"pareto.figures_dir={out}/figs"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return out, p.stdout


def test_every_setting_has_every_measure(pareto_run):
    out, stdout = pareto_run
    rows = list(csv.DictReader(open(out / "pareto.csv")))
    fams = {r["family"] for r in rows}
    assert {"pcg", "warm_pcg", "jacobi", "gauss_seidel", "nn", "guarded", "hybrid",
            "scipy_cg", "pyamg"} <= fams
    for r in rows:
        for k in ("ms_systems", "residual", "div_mean_abs", "pressure_error", "ms_loop",
                  "volume_drift", "volume_error"):
            assert math.isfinite(float(r[k])), (r["label"], k)
    # the default guard bound is always among the settings
    assert any(r["family"] == "guarded" and r["setting"] == "bound=0.1" for r in rows)
    for r in rows:
        if r["family"] in ("pcg", "warm_pcg", "scipy_cg", "pyamg") or r["setting"] == "tol=1e-05":
            tol = float(r["setting"].split("=")[1])
            assert float(r["residual"]) <= tol * 1.001, r["label"]
    pcg = [float(r["pressure_error"]) for r in rows if r["family"] == "pcg"]
    assert pcg == sorted(pcg, reverse=True)  # tighter tolerance, smaller error
    jac = [float(r["residual"]) for r in rows if r["family"] == "jacobi"]
    assert jac[1] < jac[0]
    assert "target: hybrid_vs_warm_pcg_systems = " in stdout
    assert "target: guarded_0.1_drift_over_pcg = " in stdout


def test_outputs_plots_json_and_tensorboard(pareto_run):
    out, _ = pareto_run
    for name in ("residual", "div_mean_abs", "volume_drift", "volume_error",
                 "pressure_error"):
        assert (out / f"pareto_{name}.png").stat().st_size > 10_000
        assert (out / "figs" / f"pareto_{name}.png").exists()
    data = json.load(open(out / "pareto.json"))
    assert {"hybrid_vs_warm_pcg", "guarded_vs_pcg"} <= set(data["targets"])
    assert len(data["reference_volume_ratios"]) == 12
    assert any(p.name.startswith("events") for p in (out / "tb").rglob("*"))


def test_a_network_beyond_its_bound_is_a_gap_not_a_crash(compose_sim_cfg):
    from neuroflip.bench.pareto import Setting, measure_systems
    from neuroflip.learn.nn_solver import NNSolver
    from neuroflip.pipeline.config import build_simulation
    from neuroflip.sim.simulation import RECORD_FIELDS

    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), capture=RECORD_FIELDS)
    sim.advance_frame()
    s = sim.last_system
    s.frame = 10 ** 6
    st = Setting("nn", "", lambda: NNSolver(max_residual=1e-9))
    out = measure_systems(st, [(s, s.d_hat * 0)], [s.d_hat * 0], 1)
    assert math.isnan(out["residual"]) and math.isnan(out["ms_per_solve"])


def test_replot_redraws_a_finished_run_without_measuring(pareto_run, tmp_path):
    out, _ = pareto_run
    again = tmp_path / "again"
    p = subprocess.run([BENCH, "task=pareto", f"hydra.run.dir={again}",
                        f"pareto.replot={out}/pareto.json", "pareto.tensorboard=false"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (again / "pareto.csv").read_text() == (out / "pareto.csv").read_text()
    assert (again / "pareto_residual.png").exists()

"""neuroflip-bench's measuring tasks end to end at toy sizes (the Pareto bench and the
stress suite have their own files): each runs, prints its figures and writes its JSON
with the fields the README's tables come from."""

import json
import os
import re
import shutil
import subprocess
import sys

import pytest

BENCH = shutil.which("neuroflip-bench") or os.path.join(os.path.dirname(sys.executable),
                                                        "neuroflip-bench")


TARGET = re.compile(r"^target: [A-Za-z0-9_.]+ = \S+ \((<=|<|>=|>) \S+\) (met|not met)$")


def bench(tmp_path, *args, targets=True):
    """Run a task; every target line it prints has the one format (and there is one)."""
    out = tmp_path / "run"
    p = subprocess.run([BENCH, f"hydra.run.dir={out}", *args], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = [line for line in p.stdout.splitlines() if line.startswith("target")]
    assert all(TARGET.match(line) for line in lines), lines
    assert bool(lines) == targets, lines
    return out, p.stdout


def test_sim_task_times_every_stage_and_the_peers(tmp_path):
    out, text = bench(tmp_path, "task=sim", "resolutions=[16]", "warmup_frames=2", "frames=2",
                      "peer_systems=1", "peer_repeats=1", "rounds=2")
    e = json.load(open(out / "bench_sim.json"))["resolutions"]["16"]
    # each frame its fastest of the rounds; the first round's ratio printed beside it
    assert e["rounds"] == 2 and e["non_pressure_over_solve_one_round"] > 0
    assert "each frame its fastest of 2 rounds" in text
    # the fast kernels (the default) move the particles in one fused G2P + advection stage
    assert {"p2g", "g2p_advect", "level_set", "solve", "project"} <= set(e["stage_ms"])
    assert e["non_pressure_over_solve"] > 0 and set(e["threads"]) == {"1", "2"}
    assert e["peers"] and e["peers"][0]["scipy_cg_residual"] <= 1e-5 * 1.0001
    assert e["speedup_vs_scipy_cg"] > 0 and "MIC(0)-PCG speedup" in text
    assert "target: non_pressure_over_solve_R16 = " in text and "target: pcg_vs_pyamg_R16" in text


def test_table1_task_writes_the_table(tmp_path):
    out, _ = bench(tmp_path, "task=table1", "table1.scenes=[drop]", "table1.resolutions=[16]",
                   "table1.solvers=[pcg,nn]", "table1.warmup_frames=9", "table1.frames=1",
                   targets=False)  # Table 1 reports; it has no target
    rows = json.load(open(out / "table1.json"))["rows"]
    assert [r["solver"] for r in rows] == ["pcg", "nn"]
    assert rows[0]["residual_max"] <= 1e-5 and rows[1]["iters_per_frame"] == 1
    md = (out / "table1.md").read_text()
    assert "| drop | 16 |" in md and (out / "table1.csv").is_file()


def test_nn_speed_task_compares_the_network_with_pcg(tmp_path):
    out, text = bench(tmp_path, "task=nn_speed", "nn_speed.resolutions=[16]",
                      "nn_speed.warmup_frames=9", "nn_speed.systems=1", "peer_repeats=1",
                      "nn_speed.step_resolutions=[16]", "nn_speed.step_frames=2",
                      "nn_speed.step_rounds=2")
    r = json.load(open(out / "nn_speed.json"))
    e = r["resolutions"]["16"]
    from torch import nn

    from neuroflip.learn.model import load_pressure_module
    from neuroflip.learn.nn_solver import DEFAULT_CHECKPOINT

    net = load_pressure_module(str(DEFAULT_CHECKPOINT)).net.net
    lin = [m for m in net if isinstance(m, nn.Linear)]
    assert r["flops_per_cell"] == 2 * sum(m.in_features * m.out_features for m in lin)
    assert r["fused_inputs"] and r["cpu"] and isinstance(r["native_bf16"], bool)
    assert e["ceiling_speedup"] > 0 and "the layers alone would be" in text
    assert r["peak_gflops"] > 0
    assert r["bf16_peak_gflops"] > 0 and r["precision"] in ("fp32", "bf16")
    assert e["speedup"] > 0 and e["features_ns_per_cell"] > 0 and 0 < e[
        "forward_fraction_of_peak"] < 1.5 and e["forward_fraction_of_bf16_peak"] > 0
    assert "of the fp32 rate" in text and "of the bf16 rate" in text
    st = r["steps"]["16"]
    assert st["pcg_step_ms"] > 0 and st["nn_step_ms"] > 0 and st["ratio"] > 0
    # each frame's fastest of the two rounds: no round's total is below the best frames'
    assert st["rounds"] == 2 and len(st["round_ratios"]) == 2
    assert min(st["nn_round_ms"]) >= st["nn_step_ms"] - 1e-9
    assert min(st["pcg_round_ms"]) >= st["pcg_step_ms"] - 1e-9
    assert "target: nn_step_over_pcg_step_R16 = " in text


@pytest.mark.parametrize("scene", ["flood_city"])  # sparse: a target line
def test_restrictions_task_measures_on_and_off(tmp_path, scene):
    out, text = bench(tmp_path, "task=restrictions", f"restrictions.scenes=[{scene}]",
                      "restrictions.resolution=16", "restrictions.warmup_frames=1",
                      "restrictions.frames=1")
    e = json.load(open(out / "restrictions.json"))[scene]
    assert set(e) >= {"on", "grid_off", "off", "speedup", "speedup_solve", "fluid_cells"}
    assert e["on"]["step_ms"] > 0 and e["fluid_cells"] <= e["grid_cells"]
    assert f"target: restrictions_step_speedup_{scene} = " in text


def test_free_surface_task_measures_waves_and_rest(tmp_path):
    out, text = bench(tmp_path, "task=free_surface", "~free_surface.conditions",
                      "+free_surface.conditions={cell:{free_surface:cell},ghost:{}}",
                      "free_surface.resolutions=[16]", "free_surface.frames=20",
                      "free_surface.small_wave.resolution=16", "free_surface.small_wave.frames=20",
                      "free_surface.rest_frames=3")
    r = json.load(open(out / "free_surface.json"))
    assert set(r["conditions"]) == {"cell", "ghost"}
    for e in r["conditions"].values():
        assert {"speed_max", "pressure_error_median"} <= set(e["rest"])
        assert {"period", "damping", "theory", "crossings"} <= set(e["sloshing"]["16"])
    assert len(r["targets"]) == 6 and (out / "free_surface.png").stat().st_size > 5_000
    assert "target: rest_speed_max_ghost = " in text


def test_volume_task_compares_the_settings(tmp_path):
    out, text = bench(tmp_path, "task=volume",
                      "volume.scenes=[{scene: dam_break, resolution: 16, frames: 5}]",
                      targets=False)  # its targets are the R = 64 dam break's
    r = json.load(open(out / "volume.json"))["scenes"]["dam_break_R16"]
    assert set(r) == {"before", "uncorrected", "uncorrected_jitter1", "corrected_k05",
                      "corrected_position", "corrected"}
    assert len(r["corrected"]["volume_ratio"]) == 6 and r["corrected"]["front"][0] > 0
    assert (out / "volume.png").is_file()


def test_loop_task_measures_each_network_once_per_run_dir(tmp_path):
    """task=loop on a toy scene: PCG and the shipped network, a table, a target per
    acceptance item it ran, and a second call into the same run directory keeps every
    run it already measured (the ablation's table grows one network at a time)."""
    scene = ("loop.scenes=[{name: dam_obstacles_off, scene: dam_obstacles, resolution: 16, "
             "frames: 3, sim: {volume_correction: false, jitter: 1.0}}]")
    jac = ("+loop.solvers={jacobi1: {name: jacobi, tol: null, max_iters: 1, warm_start: true, "
           "warmup_frames: 1}}")
    nets = "+loop.networks={shipped: null, shipped_it2: {checkpoint: null, iterations: 2}}"
    out, text = bench(tmp_path, "task=loop", scene, jac, nets, "nn.warmup_frames=1")
    res = json.loads((out / "loop.json").read_text())
    assert [(r["network"], r["scene"]) for r in res["runs"]] == [
        ("pcg", "dam_obstacles_off"), ("jacobi1", "dam_obstacles_off"),
        ("shipped", "dam_obstacles_off"), ("shipped_it2", "dam_obstacles_off")]
    assert res["runs"][1]["residual_median"] > 1e-3  # one sweep a step, not PCG
    assert res["runs"][2]["volume_ratio"] != res["runs"][3]["volume_ratio"]  # two passes
    assert all(r["status"] == "ok" and len(r["volume_ratio"]) == 4 for r in res["runs"])
    assert "shipped_dam_obstacles_off_drift_minus_pcg" in text
    assert "shipped_it2_dam_obstacles_off_drift_minus_pcg" in text
    assert (out / "loop.md").exists() and (out / "loop_volume.png").exists()
    assert "kept from an earlier call" not in text
    _, again = bench(tmp_path, "task=loop", scene, jac, nets, "nn.warmup_frames=1")
    assert again.count("kept from an earlier call") == 4
    res2 = json.loads((out / "loop.json").read_text())
    assert [r["volume_ratio"] for r in res2["runs"]] == [r["volume_ratio"] for r in res["runs"]]


def test_loop_targets_a_stopped_run_meets_no_volume_bound():
    from neuroflip.bench.loop import scene_targets

    ok = {"status": "ok", "volume_min": 0.99, "volume_max": 1.01, "volume_final": 1.0,
          "drift": 0.01}
    stopped = {**ok, "status": "failed at frame 41 (cfl)", "drift": float("inf"),
               "volume_final": float("nan")}
    met = {t["name"]: t["met"] for t in scene_targets("x", {"ball_on": ok, "tank_off": ok}, {})}
    assert all(met.values()) and len(met) == 4
    met = {t["name"]: t["met"] for t in scene_targets(
        "x", {"ball_on": stopped, "tank_off": stopped, "ball_off": stopped}, {})}
    assert not any(met.values()) and len(met) == 5


def test_outputs_task_prices_every_output(tmp_path):
    out, text = bench(tmp_path, "task=outputs", "outputs.resolution=16", "outputs.frames=3",
                      "outputs.repeats=1", "outputs.output.render_width=64",
                      "outputs.output.render_height=36")
    r = json.load(open(out / "outputs.json"))
    assert set(r["step_ms"]) == {"off", "renders", "meshes", "both"}
    assert set(r["write_ms"]) == {"render", "mesh"} and all(v > 0 for v in r["write_ms"].values())
    assert set(r["video_ms_per_frame"]) == {"renders", "meshes"}
    assert "target: step_ms_meshes_on_over_off = " in text
    assert len(list((out / "meshes_0" / "meshes").glob("frame_*.ply"))) == 3


def test_interleaved_runs_measure_the_frames_of_separate_runs():
    """measure_runs_interleaved alternates the runs' frames; each run's frames are its own
    (the same particles, substeps and iterations as the run measured alone), and a run
    that fails gives None without stopping the others."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from neuroflip.bench.timing import measure_run, measure_runs_interleaved
    from neuroflip.pipeline.config import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        a = compose("bench", ["scene=dam_break"])
        b = compose("bench", ["scene=dam_break", "solver=jacobi"])
    bad = a.copy()
    OmegaConf.update(bad, "sim.cfl", 0.01)  # a frame needs more substeps than allowed: fails
    runs = measure_runs_interleaved([a, b, bad], 16, 1, 2, 3)
    assert runs[2] is None
    for cfg, got in zip((a, b), runs):
        alone, _ = measure_run(cfg, 16, 1, 2, 3)
        for k in ("particles", "fluid_cells", "pcg_iters_per_frame", "substeps_per_frame"):
            assert got[k] == alone[k]
    assert runs[0]["pcg_iters_per_frame"] != runs[1]["pcg_iters_per_frame"]
    # rounds: the same frames, each counting its fastest round (no slower than the first's)
    best, _ = measure_run(a, 16, 1, 2, 3, rounds=2)
    first, _ = measure_run(a, 16, 1, 2, 3)
    assert best["substeps"] == first["substeps"] and best["particles"] == first["particles"]
    assert best["step_ms_mean"] <= best["one_round"]["step_ms_mean"]

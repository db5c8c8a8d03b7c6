"""Surfaces out (issue 14): meshes of the level set, renders, videos, Blender stills."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from neuroflip.pipeline.config import build_simulation
from neuroflip.viz import mesh as meshmod
from neuroflip.viz.blender import have_bpy
from neuroflip.viz.mesh import level_set_mesh, simulation_meshes, write_mesh
from neuroflip.viz.render import render_meshes, render_simulation


def exe(name):
    return shutil.which(name) or os.path.join(os.path.dirname(sys.executable), name)


def advanced(compose_sim_cfg, scene, res, frames, *extra):
    sim = build_simulation(compose_sim_cfg(f"scene={scene}", f"resolution={res}", *extra))
    for _ in range(frames):
        sim.advance_frame()
    return sim


@pytest.mark.parametrize("smoothing", [0.0, 1.0])
def test_resting_tank_mesh_encloses_the_level_sets_volume(compose_sim_cfg, smoothing):
    sim = advanced(compose_sim_cfg, "hydrostatic", 20, 3)
    liquid, _ = simulation_meshes(sim, smoothing)
    assert liquid.is_watertight and liquid.is_winding_consistent
    assert liquid.volume == pytest.approx(sim.volume(), rel=0.01)
    # metres from the domain's min corner, inside the domain
    assert np.all(liquid.bounds[0] >= -1e-9) and np.all(liquid.bounds[1] <= sim.extent + 1e-9)


def test_a_flat_level_set_meshes_at_its_height_and_the_walls():
    """The surface at its height, the caps on the walls; marching cubes chamfers the
    box's edges (half a sample each way), a volume that shrinks with the sampling."""
    n, h = 12, 4.3  # a surface 4.3 cells up, the liquid against every side below it
    y = np.arange(n)[None, :, None] + 0.5
    phi = np.broadcast_to(y - h, (n, n, n)).copy()
    exact = n * n * h * 0.1 ** 3
    errors = []
    for k in (1, 2):
        m = level_set_mesh(phi, 0.1, 0.0, k)
        assert m.is_watertight
        np.testing.assert_allclose(m.bounds, [[0, 0, 0], [1.2, h * 0.1, 1.2]], atol=1e-6)
        errors.append(1 - m.volume / exact)
    assert 0 < errors[1] < errors[0] / 4 and errors[0] < 0.03


def test_dam_break_mesh_is_watertight_and_obstacles_are_meshed(compose_sim_cfg, tmp_path):
    sim = advanced(compose_sim_cfg, "dam_obstacles", 24, 12)
    liquid, obstacles = simulation_meshes(sim, 1.0, 2)
    assert liquid.is_watertight and obstacles.is_watertight
    assert liquid.volume == pytest.approx(sim.volume(), rel=0.1)
    for fmt in ("ply", "obj"):
        p = write_mesh(liquid, tmp_path / f"f.{fmt}", fmt)
        assert p.exists() and not list(tmp_path.glob("*.tmp"))
        import trimesh

        back = trimesh.load(p, force="mesh")
        assert len(back.faces) == len(liquid.faces)


def test_mesh_render_agrees_with_the_level_set_render(compose_sim_cfg):
    """The mesh rasteriser and the ray caster share the camera: the liquid covers the
    same pixels."""
    sim = advanced(compose_sim_cfg, "dam_obstacles", 24, 12)
    a = render_simulation(sim, 160, 90)
    liquid, obstacles = simulation_meshes(sim, 0.0, 1)
    b = render_meshes([(liquid, "liquid"), (obstacles, "obstacle")], sim.extent, 160, 90)

    def water(img):  # blue well above red: the liquid's shading
        return img[..., 2] > img[..., 0] + 0.2

    wa, wb = water(a), water(b)
    assert wa.sum() > 200
    assert (wa & wb).sum() / (wa | wb).sum() > 0.85


def run_sim(tmp_path, *args):
    out = tmp_path / "run"
    p = subprocess.run([exe("neuroflip-simulate"), f"hydra.run.dir={out}", "progress=false",
                        *args], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return out


def test_render_makes_an_mp4_of_every_frame_from_renders_or_meshes(tmp_path):
    import imageio.v3 as iio

    run = run_sim(tmp_path, "scene=dam_obstacles", "resolution=16", "frames=60",
                  "output.render_every=1", "output.render_width=96", "output.render_height=54",
                  "output.meshes_every=1", "output.mesh_format=obj")
    assert len(list((run / "renders").glob("frame_*.png"))) == 60
    assert len(list((run / "meshes").glob("frame_*.obj"))) == 60
    assert (run / "meshes" / "obstacles.obj").exists()
    assert not list((run / "meshes").glob("*.tmp"))
    for source, name in (("renders", "video.mp4"), ("meshes", "m.mp4")):
        p = subprocess.run([exe("neuroflip-render"), str(run), "--source", source, "--output",
                            str(run / name), "--width", "96", "--height", "54",
                            "--no-progress"], capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr
        frames = iio.imread(run / name)
        assert frames.shape == (60, 54, 96, 3)
        assert frames.mean() > 50  # not black


def test_render_without_renders_or_meshes_exits_2_with_one_line(tmp_path):
    run = run_sim(tmp_path, "scene=drop", "resolution=12", "frames=2", "output.render_every=0")
    p = subprocess.run([exe("neuroflip-render"), str(run)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "no renders or meshes" in p.stderr
    assert not (run / "video.mp4").exists()
    p = subprocess.run([exe("neuroflip-render"), str(tmp_path / "nope")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1


def test_meshes_off_means_no_mesh_work(compose_sim_cfg, tmp_path, monkeypatch):
    """output.meshes_every=0: the mesher is never called (the step's timings cannot
    change; neuroflip-bench task=outputs measures them)."""
    from neuroflip.pipeline.simulate import run

    def boom(*a, **k):
        raise AssertionError("meshed with meshes_every=0")

    monkeypatch.setattr(meshmod, "level_set_mesh", boom)
    cfg = compose_sim_cfg("scene=drop", "resolution=12", "frames=3", "output.render_every=0",
                          "output.meshes_every=0", "progress=false")
    summary = run(cfg, tmp_path)
    assert summary["status"] == "ok" and not (tmp_path / "meshes").exists()
    assert summary["output_ms_per_write"] == {}


def test_the_scene_files_camera_moves_the_renders(compose_sim_cfg):
    a = render_simulation(advanced(compose_sim_cfg, "drop", 12, 1), 64, 36)
    sim = advanced(compose_sim_cfg, "drop", 12, 1,
                   "scene.camera={azimuth: -60, elevation: 50, distance: 1.5}")
    assert sim.spec.camera == {"azimuth": -60.0, "elevation": 50.0, "distance": 1.5}
    b = render_simulation(sim, 64, 36)
    assert np.abs(a - b).mean() > 0.01


@pytest.mark.parametrize("key,value", [("scene.camera", "{distance: 0}"),
                                       ("output.meshes_every", -1),
                                       ("output.mesh_format", "stl"),
                                       ("output.mesh_smoothing", -0.5),
                                       ("output.render_width", 0)])
def test_bad_output_keys_exit_2(tmp_path, key, value):
    p = subprocess.run([exe("neuroflip-simulate"), f"hydra.run.dir={tmp_path}/r",
                        "scene=drop", "resolution=12", "frames=1", f"{key}={value}"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and key.split("=")[0] in p.stderr


@pytest.mark.skipif(not have_bpy(), reason="bpy (the optional '.[blender]' extra) not installed")
def test_blender_stills(tmp_path):
    run = run_sim(tmp_path, "scene=dam_obstacles", "resolution=16", "frames=4",
                  "output.render_every=0", "output.meshes_every=2")
    p = subprocess.run([exe("neuroflip-render"), str(run), "--no-video", "--stills", "4",
                        "--engine", "cycles", "--samples", "4", "--width", "160",
                        "--height", "90"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    assert (run / "stills" / "still_000004.png").exists()


@pytest.mark.skipif(have_bpy(), reason="bpy is installed")
def test_stills_without_bpy_exit_2_with_one_line(tmp_path):
    run = run_sim(tmp_path, "scene=drop", "resolution=12", "frames=2", "output.render_every=0",
                  "output.meshes_every=2")
    p = subprocess.run([exe("neuroflip-render"), str(run), "--no-video", "--stills", "2"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "bpy" in p.stderr

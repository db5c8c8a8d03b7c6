import glob
import os

import numpy as np
import pytest

from neuroflip.pipeline.config import CONF_DIR, build_simulation

SCENES = sorted(os.path.basename(p)[:-5]
                for p in glob.glob(os.path.join(CONF_DIR, "scene", "*.yaml")))
REQUIRED = {"dam_break", "dam_obstacles", "drop", "ball_hits_surface", "two_balls", "three_boards",
            "dam_mesh", "pour_steps", "flood_city", "reciprocating_tank", "hydrostatic", "sloshing"}


def test_every_required_scene_ships():
    assert REQUIRED <= set(SCENES)


@pytest.mark.parametrize("scene", SCENES)
def test_scene_runs_at_r24_for_10_frames(scene, compose_sim_cfg):
    sim = build_simulation(compose_sim_cfg(f"scene={scene}", "resolution=24", "frames=10"))
    assert sim.pos.shape[0] > 0
    for _ in range(10):
        row = sim.advance_frame()
        assert np.isfinite(row["volume"]) and np.isfinite(row["kinetic_energy"])
        assert row["solver_residual"] <= 1e-5
    assert sim.frame == 10
    if scene != "flood_city":  # the only scene with open sides loses liquid on purpose
        assert 0.85 < row["volume_ratio"] < 1.1, row


def test_obstacles_become_solid_and_hold_no_particles(compose_sim_cfg):
    sim = build_simulation(compose_sim_cfg("scene=dam_mesh", "resolution=32", "frames=1"))
    assert sim.solid.sum() > 0
    for _ in range(20):
        sim.advance_frame()
    cells = np.minimum((sim.pos / sim.dx).astype(int), np.array(sim.grid.shape) - 1)
    inside = sim.solid[cells[:, 0], cells[:, 1], cells[:, 2]]
    assert inside.mean() < 0.002  # FLIP particles may graze a voxel corner, never sink in


def test_same_seed_same_run(compose_sim_cfg):
    rows = []
    for _ in range(2):
        sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16", "frames=5"))
        for _ in range(5):
            r = sim.advance_frame()
        rows.append((r["volume"], r["kinetic_energy"], sim.pos.copy()))
    assert rows[0][0] == rows[1][0]
    np.testing.assert_allclose(rows[0][2], rows[1][2], rtol=0, atol=1e-12)

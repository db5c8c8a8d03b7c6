"""Skipping what a scene does not need changes nothing: the active box, and solving over
FLUID cells only, give the same run as the whole grid."""

import numpy as np
import pytest

from neuroflip.pipeline.config import build_simulation


def _runs(compose_sim_cfg, scene, variants, frames=8):
    """Particles and metrics of the same scene under each list of overrides."""
    out = []
    for overrides in variants:
        sim = build_simulation(compose_sim_cfg(f"scene={scene}", "resolution=24", *overrides))
        rows = [sim.advance_frame() for _ in range(frames)]
        out.append((sim.pos.copy(), sim.vel.copy(), rows))
    return out


@pytest.mark.parametrize("scene", ["two_balls", "dam_obstacles", "flood_city"])
def test_active_region_off_gives_the_same_frames(compose_sim_cfg, scene):
    (p0, v0, r0), (p1, v1, r1) = _runs(compose_sim_cfg, scene, [["sim.active_region=true"],
                                                                ["sim.active_region=false"]])
    np.testing.assert_allclose(p0, p1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v0, v1, rtol=0, atol=1e-10)
    for a, b in zip(r0, r1):
        assert a["fluid_cells"] == b["fluid_cells"]
        assert a["volume"] == pytest.approx(b["volume"], rel=1e-12)


@pytest.mark.parametrize("solver", ["pcg", "warm_pcg", "gauss_seidel"])
def test_fluid_only_off_gives_the_same_frames(compose_sim_cfg, solver):
    (p0, v0, r0), (p1, v1, r1) = _runs(compose_sim_cfg, "dam_break", [
        [f"solver={solver}"],
        [f"solver={solver}", "sim.active_region=false", "sim.fluid_only=false"]])
    # the same arithmetic but for the order of the parallel sums over longer vectors
    # (~1e-15 measured); a warm start that left last step's pressure on the identity rows
    # moved particles by 7e-10 and velocities by 2e-8 here
    np.testing.assert_allclose(p0, p1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v0, v1, rtol=0, atol=1e-11)
    for a, b in zip(r0, r1):
        assert a["fluid_cells"] == b["fluid_cells"]
        assert a["solver_iters"] == b["solver_iters"]
        assert a["volume"] == pytest.approx(b["volume"], rel=1e-12)


def test_a_kept_system_is_not_changed_by_later_frames(compose_sim_cfg):
    from neuroflip.sim.simulation import RECORD_FIELDS

    sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24"),
                           capture=RECORD_FIELDS)
    for _ in range(3):
        sim.advance_frame()
    kept = sim.last_system.detached()
    flags, phi = kept.flags.copy(), kept.extras["phi"].copy()
    for _ in range(4):
        sim.advance_frame()
    assert np.array_equal(kept.flags, flags) and np.array_equal(kept.extras["phi"], phi)
    assert not np.array_equal(sim.last_system.flags, flags)  # the live grids did move on

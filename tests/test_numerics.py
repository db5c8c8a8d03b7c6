import warnings

import numpy as np
import pytest

from neuroflip.pipeline.config import build_simulation
from neuroflip.sim.errors import SimulationError
from neuroflip.sim.scene import SceneSpec, build_initial_state
from neuroflip.sim.solvers import PCGSolver


class NaNSolver(PCGSolver):
    name = "nan_after_2"

    def __init__(self):
        super().__init__()
        self.calls = 0

    def _solve(self, system, x0):
        p, it, res, ok = super()._solve(system, x0)
        self.calls += 1
        if self.calls > 2:
            p[len(p) // 2] = np.nan
        return p, it, res, ok


def test_nan_stops_with_frame_and_stage(compose_sim_cfg):
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=NaNSolver())
    with pytest.raises(SimulationError) as e:
        for _ in range(10):
            sim.advance_frame()
    assert e.value.stage == "pressure solve" and e.value.frame == 3
    assert "frame 3" in str(e.value)


def test_nan_velocity_is_caught_before_the_step(compose_sim_cfg):
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"))
    sim.advance_frame()
    sim.vel[5, 1] = np.inf
    with pytest.raises(SimulationError) as e:
        sim.advance_frame()
    assert e.value.stage == "particle velocities" and e.value.frame == 2


def _spec(**kw):
    d = dict(size=[1, 1, 1], resolution=16, fps=30, frames=1,
             liquid=[{"shape": "box", "min": [0, 0, 0], "max": [1, 0.5, 1]}])
    d.update(kw)
    return SceneSpec.from_dict(d)


def test_liquid_overlapping_an_obstacle_is_removed_with_a_warning():
    spec = _spec(obstacles=[{"shape": "sphere", "center": [0.5, 0.25, 0.5], "radius": 0.2}])
    with pytest.warns(UserWarning, match="overlapped obstacles"):
        st = build_initial_state(spec)
    cells = (st.positions / st.grid.dx).astype(int)
    assert not st.solid[cells[:, 0], cells[:, 1], cells[:, 2]].any()
    assert st.removed_in_solids > 0


def test_shape_partly_outside_is_clipped():
    spec = _spec(liquid=[{"shape": "box", "min": [-1, 0, 0], "max": [0.5, 0.5, 2.0]}])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        st = build_initial_state(spec)
    assert st.positions.min() >= 0 and st.positions[:, 0].max() <= 0.5
    # 0.5 x 0.5 x 1 m^3 at 8 particles per (1/16 m)^3 cell
    assert abs(len(st.positions) - 0.25 * 16 ** 3 * 8) <= 8 * 16 * 16


import numpy as np
import pytest

from neuroflip.bench.free_surface import (
    end_difference,
    linear_period,
    rest_measures,
    zero_crossings,
)
from neuroflip.pipeline.config import build_simulation


@pytest.mark.parametrize("condition", ["ghost", "cell"])
def test_hydrostatic_pressure_and_rest(compose_sim_cfg, condition):
    sim = build_simulation(compose_sim_cfg("scene=hydrostatic", "frames=60",
                                           f"sim.free_surface={condition}"))
    for _ in range(60):
        sim.advance_frame()
    r = rest_measures(sim)  # p against rho g h below the top layer, h from the condition's surface
    assert r["cells"] > 1000
    assert r["pressure_error_max"] < 0.01
    assert r["speed_max"] < 1e-3  # m/s after one second: at rest
    assert abs(r["volume_ratio"] - 1) < 1e-3


def test_dam_break_keeps_volume(compose_sim_cfg):
    sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=48", "frames=150"))
    ratios = [sim.advance_frame()["volume_ratio"] for _ in range(150)]
    assert 0.97 <= min(ratios) and max(ratios) <= 1.03, (min(ratios), max(ratios))


@pytest.mark.slow
def test_sloshing_period_matches_linear_theory(compose_sim_cfg):
    """The first mode's period from the zero crossings of the end-to-end surface difference."""
    cfg = compose_sim_cfg("scene=sloshing", "sim.flip_ratio=0.99")
    sim = build_simulation(cfg)
    t, h = [], []
    for _ in range(cfg.scene.frames):
        sim.advance_frame()
        t.append(sim.time)
        h.append(end_difference(sim))
    tc = zero_crossings(t, h)
    assert len(tc) >= 5, tc  # at least two and a half periods survive the damping
    period = 2 * np.mean(np.diff(tc))  # crossings are half a period apart
    theory = linear_period(sim.extent[0], cfg.scene.liquid[0].depth, sim.params.gravity)
    print(f"sloshing period {period:.4f} s, linear theory {theory:.4f} s, "
          f"error {100 * (period - theory) / theory:+.1f}%")
    assert abs(period - theory) / theory < 0.05, (period, theory)


def test_divergence_metric_is_the_projections_error(compose_sim_cfg):
    """With the volume correction in the velocity (sim.volume_mode=velocity; auto's for
    PCG), dt div u = k (f - 1) after an exact projection: the div_* metrics take that
    target out, so PCG's stay at its tolerance while |div u| itself does not. In position
    mode (auto's for an inexact solver) the pressure solve is the velocity's alone: div u
    itself is the projection's error."""
    from neuroflip.sim import poisson

    sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24", "frames=10"))
    assert sim.params.volume_correction and sim.params.volume_mode == "auto"
    assert sim.volume_mode == "velocity"
    for _ in range(10):
        row = sim.advance_frame()
    raw = np.abs(poisson.divergence(sim.last_system, *sim.u)).mean()
    assert sim.last_system.source.shape[0] == sim.last_system.n
    assert row["div_mean_abs"] < 1e-3 < raw

    sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24", "frames=10",
                                           "sim.volume_mode=position"))
    assert sim.volume_mode == "position"
    for _ in range(10):
        row = sim.advance_frame()
    raw = np.abs(poisson.divergence(sim.last_system, *sim.u)).mean()
    assert sim.last_system.source.shape[0] == 0
    assert sim.last_system.position_source.shape[0] == sim.last_system.n
    assert np.isclose(row["div_mean_abs"], raw) and raw < 1e-3


def test_position_correction_moves_particles_not_velocities(compose_sim_cfg):
    """sim.volume_mode=position: from the same compressed state (ten frames of a dam
    break without the correction), one step with the correction leaves every particle's
    velocity as the uncorrected step does, moves the particles, and leaves fewer
    overfull cells' excess volume than the uncorrected step."""
    import copy

    sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24",
                                           "sim.volume_correction=false", "sim.jitter=1.0"))
    for _ in range(10):
        sim.advance_frame()
    dt = sim.cfl_dt()
    off, on = sim, copy.deepcopy(sim)
    on.params.volume_correction = True
    on.volume_mode = "position"
    off.step(dt)
    s, _ = on.step(dt)
    assert s.position_source.shape[0] == s.n and s.position_source.max() > 0.05
    np.testing.assert_array_equal(off.vel, on.vel)
    moved = np.linalg.norm(off.pos - on.pos, axis=1) / sim.dx
    assert 0 < moved.max() < 1.0  # a share of a cell: at most the cell's excess
    excess = []
    for x in (off, on):
        x._transfer_to_grid()
        excess.append(float(np.maximum(x.density - 1.0, 0.0).sum()))
    assert excess[1] < 0.8 * excess[0], excess


def test_auto_volume_mode_follows_the_solver(compose_sim_cfg):
    """sim.volume_mode=auto: the velocity mode for solvers that meet a tolerance (PCG,
    hybrid with tol), the position mode for the rest (a fixed count of sweeps, the
    network); an explicit mode is kept whatever the solver."""
    from neuroflip.sim.solvers import JacobiSolver, PCGSolver

    cfg = compose_sim_cfg("scene=drop", "resolution=16")
    assert build_simulation(cfg, solver=PCGSolver()).volume_mode == "velocity"
    sweeps = JacobiSolver(tol=None, max_iters=4, warm_start=True)
    assert build_simulation(cfg, solver=sweeps).volume_mode == "position"
    cfg = compose_sim_cfg("scene=drop", "resolution=16", "sim.volume_mode=velocity")
    assert build_simulation(cfg, solver=sweeps).volume_mode == "velocity"


def test_displacement_paths_keep_the_same_volume(compose_sim_cfg):
    """sim.volume_path: each particle moves by the displacement where the velocity's RK2
    midpoint sample lies, the sample reading u + d / dt (mid, default: no sample more than
    without the correction), where it stood when the step measured the density (start,
    one sample more with G2P's weights), or along an RK2 path through it after the
    velocity's move (rk2, two more samples). All three correct the volume alike: a
    network's dam break keeps the same volume curve within 0.3%."""
    from neuroflip.learn.nn_solver import NNSolver

    rows = {}
    for path in ("mid", "start", "rk2"):
        sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24",
                                               f"sim.volume_path={path}"),
                               solver=NNSolver(warmup_frames=2))
        assert sim.volume_mode == "position"
        rows[path] = np.array([sim.advance_frame()["volume_ratio"] for _ in range(16)])
    for a, b in (("mid", "start"), ("mid", "rk2"), ("start", "rk2")):
        assert not np.array_equal(rows[a], rows[b])
        assert np.abs(rows[a] - rows[b]).max() < 3e-3, (a, b, np.abs(rows[a] - rows[b]).max())


def test_volume_correction_once_a_frame(compose_sim_cfg):
    """sim.volume_every=frame: the position correction's solve runs on each frame's last
    substep only, and still holds the volume (the frames' volume within 2% of the
    every-substep run's); a step called on its own corrects; other values are refused."""
    from neuroflip.learn.nn_solver import NNSolver
    from neuroflip.sim.errors import ConfigError
    from neuroflip.sim.solvers import PCGSolver

    rows, calls = {}, {}
    for every in ("step", "frame"):
        # (sim.overlap off: with it a step's solve runs beside the level set's sweep, not
        # through PCGSolver.solve, which this counts)
        sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24",
                                               f"sim.volume_every={every}", "sim.overlap=off"),
                               solver=NNSolver(warmup_frames=2))
        n = []
        solve = PCGSolver.solve

        def counted(self, system, x0=None, n=n, solve=solve):
            n.append(1)
            return solve(self, system, x0)

        rows[every] = [sim.advance_frame() for _ in range(2)]
        sim._volume_solver.solve = counted.__get__(sim._volume_solver)
        rows[every] += [sim.advance_frame() for _ in range(12)]
        calls[every] = (len(n), sum(r["substeps"] for r in rows[every][2:]))
        if every == "frame":
            before = len(n)
            sim.step(sim.cfl_dt())
            assert len(n) == before + 1
    assert calls["step"][0] == calls["step"][1]  # every substep
    assert calls["frame"][0] == 12 < calls["frame"][1]  # once a frame
    a = np.array([r["volume_ratio"] for r in rows["frame"]])
    b = np.array([r["volume_ratio"] for r in rows["step"]])
    assert np.abs(a - b).max() < 0.02, np.abs(a - b).max()
    with pytest.raises(ConfigError, match="sim.volume_every"):
        build_simulation(compose_sim_cfg("scene=dam_break", "resolution=16",
                                         "sim.volume_every=sometimes"))


def test_warm_started_position_solve_keeps_the_volume(compose_sim_cfg):
    """sim.volume_warm_start (default): the position correction's solve (the network's
    volume correction) starts from the last step's potential. With the network it meets
    the same bound in fewer iterations over a run (R = 80, at the 1e-2 of then: 108
    against 150 over 5 frames), and the run's volume curve stays within 0.5% of the
    cold-started one's."""
    from neuroflip.learn.nn_solver import NNSolver
    from neuroflip.sim.solvers import PCGSolver

    rows, iters = {}, {}
    for warm in (True, False):
        sim = build_simulation(compose_sim_cfg("scene=dam_break", "resolution=24",
                                               f"sim.volume_warm_start={str(warm).lower()}",
                                               "sim.overlap=off"),  # (solve calls counted)
                               solver=NNSolver(warmup_frames=2))
        assert sim.volume_mode == "position"
        calls = []
        rows[warm] = [sim.advance_frame() for _ in range(2)]
        solve = PCGSolver.solve

        def counted(self, system, x0=None, calls=calls, solve=solve):
            r = solve(self, system, x0)
            calls.append(r.iterations)
            return r

        sim._volume_solver.solve = counted.__get__(sim._volume_solver)
        rows[warm] += [sim.advance_frame() for _ in range(10)]
        iters[warm] = sum(calls)
        assert calls and (np.any(sim._q_prev) == warm)
    assert iters[True] < iters[False]
    for a, b in zip(rows[True], rows[False]):
        assert abs(a["volume_ratio"] - b["volume_ratio"]) < 5e-3

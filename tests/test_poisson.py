import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from conftest import random_system

from neuroflip.sim.poisson import apply_pressure_gradient, divergence
from neuroflip.sim.solvers import GaussSeidelSolver, JacobiSolver, PCGSolver


def _csr(s):
    data, idx, ptr = s.matrix_csr()
    return sp.csr_matrix((data, idx, ptr), shape=(s.n, s.n))


@pytest.mark.parametrize("ghost", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_matrix_is_spd_on_random_masks(seed, ghost):
    s, _, _ = random_system(seed=seed, p_fluid=0.55 + 0.05 * seed, ghost=ghost)
    A = _csr(s).toarray()
    assert s.n > 20
    np.testing.assert_array_equal(A, A.T)
    # regions without air would be singular; random masks have air everywhere here
    if not s.has_singular:
        assert np.linalg.eigvalsh(A).min() > 1e-10
    # A = -L
    x = np.random.default_rng(seed).standard_normal(s.n)
    np.testing.assert_allclose(A @ x, -s.laplacian(x), atol=1e-12)


@pytest.mark.parametrize("ghost", [False, True])
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("open_sides", [None, [0, 1, 0, 1, 0, 0]])
def test_solvers_agree_with_direct_solve(seed, open_sides, ghost):
    s, _, _ = random_system(seed=10 + seed, p_fluid=0.75, p_solid=0.05, open_mask=open_sides,
                            ghost=ghost)
    if s.has_singular:  # keep the comparison to uniquely solvable systems
        keep = ~s.singular[s.label]
        assert keep.any()
    A = _csr(s)
    ref = np.zeros(s.n)
    rows = ~s.singular[s.label]
    ref[rows] = spla.spsolve(A[rows][:, rows].tocsc(), -s.d_hat[rows])
    for solver in (PCGSolver(tol=1e-10), JacobiSolver(tol=1e-9, max_iters=200000),
                   GaussSeidelSolver(tol=1e-9, max_iters=200000)):
        r = solver.solve(s)
        assert r.residual <= solver.tol, solver.name
        np.testing.assert_allclose(r.p[rows], ref[rows], rtol=1e-6,
                                   atol=1e-7 * np.abs(ref).max(), err_msg=solver.name)


def test_closed_full_tank_solves():
    """No AIR anywhere: singular; d_hat is made zero-mean and p_hat fixed to mean zero."""
    s, _, _ = random_system(shape=(6, 5, 4), all_fluid=True, seed=4)
    assert s.has_singular and s.singular.size == 1
    assert abs(s.d_hat.mean()) < 1e-12
    # plain Jacobi (omega = 1) stalls here: a pure-Neumann grid is bipartite, so the
    # checkerboard mode sits at an eigenvalue near -1; damping fixes it
    for solver in (PCGSolver(), JacobiSolver(tol=1e-6, max_iters=100000, omega=0.8),
                   GaussSeidelSolver(tol=1e-6, max_iters=100000)):
        r = solver.solve(s)
        assert np.all(np.isfinite(r.p))
        assert r.residual <= solver.tol, solver.name
        assert abs(r.p.mean()) < 1e-10


@pytest.mark.parametrize("ghost", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_projection_leaves_residual_within_tolerance(seed, ghost):
    """dt * div of the projected velocity equals the solver's residual (one operator: with
    the ghost-fluid surface the face gradients use the rows' ghost values)."""
    s, (u, v, w), om = random_system(seed=20 + seed, p_fluid=0.7, ghost=ghost)
    r = PCGSolver(tol=1e-5).solve(s)
    assert r.residual <= 1e-5
    apply_pressure_gradient(s, r.p, u, v, w, om)
    d_after = divergence(s, u, v, w) * s.dt
    if s.has_singular:
        from neuroflip.sim.poisson import project_out_mean

        project_out_mean(d_after, s.label, s.singular, s.counts)
    rel = np.linalg.norm(d_after) / np.linalg.norm(s.d_hat)
    assert rel <= 1e-5 * 1.0001
    assert np.isclose(rel, r.residual, rtol=1e-6)


def test_fixed_iteration_count():
    s, _, _ = random_system(seed=3)
    r = JacobiSolver(tol=None, max_iters=37).solve(s)
    assert r.iterations == 37
    r = GaussSeidelSolver(tol=None, max_iters=12, check_every=5).solve(s)
    assert r.iterations == 12


def test_stationary_warmup_frames_are_pcgs(compose_sim_cfg):
    """warmup_frames: the first frames are PCG's (to 1e-5), then one warm sweep a step."""
    from neuroflip.pipeline.config import build_simulation

    solver = JacobiSolver(tol=None, max_iters=1, omega=0.6667, warm_start=True,
                          warmup_frames=2)
    sim = build_simulation(compose_sim_cfg("scene=drop", "resolution=16"), solver=solver)
    rows = [sim.advance_frame() for _ in range(4)]
    assert all(r["solver_residual"] <= 1e-5 for r in rows[:2])
    assert any(r["solver_iters"] > r["substeps"] for r in rows[:2])  # PCG iterated
    # then a sweep a step, short of PCG's tolerance (a falling drop's system barely
    # changes from step to step: the warm sweep starts near its solution)
    assert all(r["solver_iters"] == r["substeps"] for r in rows[2:])
    assert all(r["solver_residual"] > 1e-5 for r in rows[2:])
    assert sim.last_result.iterations == 1


def test_ghost_terms_follow_the_level_set():
    """diag = non-SOLID neighbours + sum over AIR ones of (1/theta - 1), theta =
    phi_c / (phi_c - phi_n) clamped at THETA_MIN; the cell condition is theta = 1."""
    from neuroflip.sim.grid import AIR, FLUID
    from neuroflip.sim.poisson import THETA_MIN, assemble

    flags = np.full((3, 3, 3), AIR, np.uint8)
    flags[1, 1, 1] = FLUID
    flags[1, 0, 1] = FLUID  # one FLUID neighbour below
    phi = np.full(flags.shape, 0.5)
    phi[1, 1, 1], phi[1, 0, 1] = -0.25, -1.0
    phi[1, 2, 1] = 1e-4  # a surface at theta ~ 1 above
    phi[0, 1, 1] = 0.25 * 1e-3  # theta -> 1 / (1 + 1e-3), nearly the cell condition
    phi[2, 1, 1] = 0.25 / THETA_MIN  # theta = 0.25 / (0.25 + 25) < THETA_MIN: clamped
    z = [np.zeros((4, 3, 3)), np.zeros((3, 4, 3)), np.zeros((3, 3, 4))]
    args = (flags, np.zeros(3, np.int64), np.array(flags.shape), np.zeros(6, np.uint8), *z,
            0.01, 0.1, 1000.0)
    cell = assemble(*args)
    ghost = assemble(*args, phi=phi)
    c = int(np.nonzero((cell.cells == [1, 1, 1]).all(axis=1))[0][0])
    assert cell.diag[c] == 6  # 5 AIR + 1 FLUID
    theta = [0.25 / (0.25 + 1e-4), 0.25 / (0.25 + 0.25e-3), THETA_MIN, 1 / 3, 1 / 3]  # z: 0.5
    assert np.isclose(ghost.diag[c], 1 + sum(1 / t for t in theta))


def test_volume_correction_changes_the_right_hand_side_only():
    """d_hat -= k (f - 1): overfull cells get a positive divergence target (they expand),
    underfull interior cells a negative one; an underfull surface cell is left alone."""
    from neuroflip.sim.grid import AIR, FLUID
    from neuroflip.sim.poisson import assemble

    flags = np.full((5, 4, 3), FLUID, np.uint8)
    flags[:, 3, :] = AIR  # the top layer is air: row y = 2 is the surface
    f = np.ones(flags.shape)
    f[1, 1, 1], f[2, 1, 1], f[3, 2, 1], f[1, 2, 1] = 1.2, 0.9, 0.6, 1.3
    z = [np.zeros((6, 4, 3)), np.zeros((5, 5, 3)), np.zeros((5, 4, 4))]
    args = (flags, np.zeros(3, np.int64), np.array(flags.shape), np.zeros(6, np.uint8), *z,
            0.01, 0.1, 1000.0)
    plain = assemble(*args)
    corr = assemble(*args, density=f, stiffness=0.5)
    np.testing.assert_array_equal(plain.diag, corr.diag)
    np.testing.assert_array_equal(plain.nbr, corr.nbr)
    d = corr.to_grid(corr.d_hat)
    assert np.isclose(d[1, 1, 1], -0.1) and np.isclose(d[2, 1, 1], 0.05)  # interior: both
    assert np.isclose(d[1, 2, 1], -0.15) and d[3, 2, 1] == 0.0  # surface: excess only
    assert np.count_nonzero(d) == 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_mic0_substitutions_carry_the_k_neighbour_exactly(seed):
    """``mic0_factor`` and ``mic0_apply`` keep the -k (+k) neighbour's term in a
    register: the same bits as reading it from memory, in the simulator's numbering (the
    -k neighbour is the cell before) and in the numbering along k, then j, then i (every
    lower neighbour still comes first, but the -k one is a plane away, and is read from
    memory)."""
    from neuroflip.sim.solvers import (
        mic0_apply,
        mic0_apply_reference,
        mic0_factor,
        mic0_factor_reference,
    )

    s, _, _ = random_system(shape=(9, 8, 11), p_fluid=0.8, seed=seed, ghost=True)
    rng = np.random.default_rng(seed)
    order = np.lexsort((s.cells[:, 0], s.cells[:, 1], s.cells[:, 2]))  # k slowest
    perm = np.empty(s.n, np.int64)
    perm[order] = np.arange(s.n)  # the new index of each cell
    kmajor = np.full_like(s.nbr, -1)
    kmajor[perm] = np.where(s.nbr >= 0, perm[np.maximum(s.nbr, 0)], -1)
    kmajor_diag = np.empty_like(s.diag)
    kmajor_diag[perm] = s.diag
    chained = 0
    for nbr, diag in ((s.nbr, s.diag), (kmajor, kmajor_diag)):
        precon = mic0_factor(nbr, diag, 0.97, 0.25)
        np.testing.assert_array_equal(precon, mic0_factor_reference(nbr, diag, 0.97, 0.25))
        r = rng.standard_normal(s.n)
        z, q = np.empty(s.n), np.empty(s.n)
        mic0_apply(nbr, precon, r, z, q)
        want_z, want_q = np.empty(len(r)), np.empty(len(r))
        mic0_apply_reference(nbr, precon, r, want_z, want_q)
        np.testing.assert_array_equal(q, want_q)
        np.testing.assert_array_equal(z, want_z)
        chained += int(np.sum(nbr[:, 4] == np.arange(s.n) - 1))
    assert chained > s.n // 4  # (the simulator's numbering chains most cells along k)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_serial_pcg_passes_are_the_separate_kernels(seed):
    """``pcg_kernel(serial=True)`` fuses its matvec with a dot and its two updates with
    the residual's dot: the same iterates, bit for bit, as the separate serial kernels."""
    from neuroflip.sim import solvers

    s, _, _ = random_system(shape=(9, 8, 11), p_fluid=0.8, seed=seed, ghost=True)
    assert not s.has_singular
    nbr, diag, b = s.nbr, s.diag, -s.d_hat
    precon = solvers.mic0_factor(nbr, diag, 0.97, 0.25)
    x = np.zeros(s.n)
    it, res = solvers.pcg_kernel(nbr, diag, b, x, 1e-9, 15, precon, s.label, s.singular,
                                 s.counts, False, True)
    # the same loop from the separate kernels
    n = s.n
    want, r, z, q = np.zeros(n), np.empty(n), np.empty(n), np.empty(n)
    solvers._matvec_A_serial(want, nbr, diag, r)
    r = b - r
    bnorm = np.sqrt(solvers._dot_serial(b, b))
    solvers.mic0_apply(nbr, precon, r, z, q)
    p = z.copy()
    rho = solvers._dot_serial(z, r)
    for k in range(it):
        solvers._matvec_A_serial(p, nbr, diag, z)
        alpha = rho / solvers._dot_serial(p, z)
        want += alpha * p  # (numpy's elementwise products and sums: the axpy's bits)
        r += -alpha * z
        got_res = np.sqrt(solvers._dot_serial(r, r)) / bnorm
        if k == it - 1:
            break
        solvers.mic0_apply(nbr, precon, r, z, q)
        rho_new = solvers._dot_serial(z, r)
        solvers._xpby_serial(z, rho_new / rho, p)
        rho = rho_new
    assert it == 15 and res == got_res
    np.testing.assert_array_equal(x, want)


@pytest.mark.parametrize("seed", range(4))
def test_fluid_regions_by_runs_are_the_searchs_and_scipys(seed):
    """``_components`` (runs along k joined in a union-find forest) gives the labels of the
    depth-first search it replaced, numbered by each region's first cell, their cell
    counts, and the regions of scipy's 6-connected labelling of the FLUID mask."""
    from scipy import ndimage

    from neuroflip.sim.poisson import (
        AIR,
        FLUID,
        SOLID,
        _components,
        _components_dfs,
        operator_tables,
    )

    rng = np.random.default_rng(seed)
    for _ in range(40):
        shape = tuple(int(x) for x in rng.integers(1, 16, 3))
        fluid = rng.random(shape) < rng.uniform(0.2, 0.9)
        flags = np.where(fluid, FLUID, np.where(rng.random(shape) < 0.5, AIR, SOLID))
        open_mask = rng.integers(0, 2, 6).astype(np.uint8)
        cells, nbr, _, _, touches_air = operator_tables(flags.astype(np.uint8), open_mask)
        label, has_air, counts = _components(nbr, touches_air)
        ref_label, ref_air = _components_dfs(nbr, touches_air)
        np.testing.assert_array_equal(label, ref_label)
        np.testing.assert_array_equal(has_air, ref_air)
        np.testing.assert_array_equal(counts, np.bincount(ref_label, minlength=ref_air.shape[0]))
        assert counts.dtype == np.float64
        regions, count = ndimage.label(fluid)  # (6-connected: the default structure)
        assert has_air.shape[0] == count
        theirs = regions[tuple(cells.T)]
        # one region for one region: the pairs (ours, theirs) are as many as the regions
        assert len(set(zip(label.tolist(), theirs.tolist()))) == count


@pytest.mark.parametrize("seed", range(3))
def test_the_assembly_as_one_task_is_assemble(seed):
    """``assemble_task`` (the assembly after the numbering, serial, into buffers: a task
    of the network's step region) gives ``assemble``'s position-mode system bit for bit,
    with and without the ghost-fluid phi and the volume source."""
    from neuroflip.sim import poisson

    rng = np.random.default_rng(seed)
    for t in range(12):
        shape = tuple(int(x) for x in rng.integers(3, 14, 3))
        flags = np.where(rng.random(shape) < 0.6, poisson.FLUID,
                         np.where(rng.random(shape) < 0.7, poisson.AIR, poisson.SOLID))
        flags = flags.astype(np.uint8)
        lo, hi = np.zeros(3, np.int64), np.array(shape, np.int64)
        open_mask = rng.integers(0, 2, 6).astype(np.uint8)
        u = rng.standard_normal((shape[0] + 1, shape[1], shape[2]))
        v = rng.standard_normal((shape[0], shape[1] + 1, shape[2]))
        w = rng.standard_normal((shape[0], shape[1], shape[2] + 1))
        phi = rng.standard_normal(shape) if t % 2 else poisson.NO_PHI
        density = rng.random(shape) * 1.3
        stiffness = 0.3 if t % 3 else 0.0
        ref = poisson.assemble(flags, lo, hi, open_mask, u, v, w, 0.01, 0.1, 1000.0,
                               phi=phi if phi.size else None, density=density,
                               stiffness=stiffness, volume_mode="position")
        index = np.empty(shape, np.int32)
        cells = poisson._number_fluid_cells(flags, lo, hi, index)
        n = cells.shape[0]
        nbr, touches_air = np.empty((n, 6), np.int32), np.empty(n, np.bool_)
        diag, d_hat, counts = np.empty(n), np.empty(n), np.empty(n)
        source = np.empty(n) if stiffness > 0 else poisson.NO_SOURCE
        label, singular = np.empty(n, np.int32), np.empty(n, np.bool_)
        meta = np.zeros(4, np.int64)
        poisson.assemble_task(flags, cells, index, lo, open_mask, u, v, w, 0.01 / 0.1, phi,
                              poisson.THETA_MIN, density, stiffness, nbr, diag, touches_air,
                              d_hat, source, label, singular, counts, meta)
        m = int(meta[0])
        for ours, theirs in ((cells, ref.cells), (index, ref.index), (nbr, ref.nbr),
                             (diag, ref.diag), (d_hat, ref.d_hat), (label, ref.label),
                             (singular[:m], ref.singular), (counts[:m], ref.counts),
                             (source, ref.position_source)):
            np.testing.assert_array_equal(ours, theirs)
        assert bool(meta[1]) == bool(ref.singular.any())
        assert bool(meta[2]) == bool(np.any(ref.position_source))

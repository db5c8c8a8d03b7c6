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


@pytest.mark.parametrize("seed", range(6))
def test_matrix_is_spd_on_random_masks(seed):
    s, _, _ = random_system(seed=seed, p_fluid=0.55 + 0.05 * seed)
    A = _csr(s).toarray()
    assert s.n > 20
    np.testing.assert_array_equal(A, A.T)
    # regions without air would be singular; random masks have air everywhere here
    if not s.has_singular:
        assert np.linalg.eigvalsh(A).min() > 1e-10
    # A = -L
    x = np.random.default_rng(seed).standard_normal(s.n)
    np.testing.assert_allclose(A @ x, -s.laplacian(x), atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("open_sides", [None, [0, 1, 0, 1, 0, 0]])
def test_solvers_agree_with_direct_solve(seed, open_sides):
    s, _, _ = random_system(seed=10 + seed, p_fluid=0.75, p_solid=0.05, open_mask=open_sides)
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


@pytest.mark.parametrize("seed", range(3))
def test_projection_leaves_residual_within_tolerance(seed):
    """dt * div of the projected velocity equals the solver's residual (one operator)."""
    s, (u, v, w), om = random_system(seed=20 + seed, p_fluid=0.7)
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

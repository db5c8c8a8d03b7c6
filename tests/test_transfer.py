import numpy as np

from neuroflip.sim import transfer


def _particles(n=4000, shape=(8, 6, 5), dx=0.1, seed=1):
    rng = np.random.default_rng(seed)
    pos = rng.random((n, 3)) * np.array(shape) * dx
    vel = rng.standard_normal((n, 3))
    return pos, vel


def _outputs(shape):
    nx, ny, nz = shape
    return (np.zeros((nx + 1, ny, nz)), np.zeros((nx, ny + 1, nz)), np.zeros((nx, ny, nz + 1)),
            np.zeros((nx + 1, ny, nz), np.uint8), np.zeros((nx, ny + 1, nz), np.uint8),
            np.zeros((nx, ny, nz + 1), np.uint8), np.zeros(shape), np.zeros(shape, np.int32))


def test_p2g_conserves_mass_and_momentum():
    shape, dx = (8, 6, 5), 0.1
    pos, vel = _particles(shape=shape, dx=dx)
    lo, hi = np.zeros(3, np.int64), np.array(shape)
    su, wu, sv, wv, sw, ww, dens, cnt = b = transfer.splat_buffers(1, lo, hi)
    transfer._splat_serial(pos, vel, 1.0 / dx, hi, lo, *b, 0.125)
    n = len(pos)
    for s, w, comp in ((su, wu, 0), (sv, wv, 1), (sw, ww, 2)):
        assert np.isclose(w.sum(), n, rtol=1e-12)  # every particle's weights sum to one
        assert np.isclose(s.sum(), vel[:, comp].sum(), rtol=1e-10, atol=1e-9)  # momentum
    assert np.isclose(dens.sum(), 0.125 * n)
    assert cnt.sum() == n
    # the averaged face velocities carry the same momentum: sum_f m_f u_f = sum_p v_p
    out = _outputs(shape)
    transfer.p2g_serial(pos, vel, dx, shape, lo, hi, out)
    for comp, w in enumerate((wu, wv, ww)):
        assert np.isclose((out[comp] * w[0]).sum(), vel[:, comp].sum(), atol=1e-9)


def test_parallel_p2g_equals_serial():
    shape, dx = (12, 9, 7), 0.05
    pos, vel = _particles(n=20000, shape=shape, dx=dx, seed=3)
    lo, hi = np.zeros(3, np.int64), np.array(shape)
    a, b = _outputs(shape), _outputs(shape)
    transfer.p2g(pos, vel, dx, shape, lo, hi, a)
    transfer.p2g_serial(pos, vel, dx, shape, lo, hi, b)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


def test_g2p_of_constant_field_returns_it():
    shape, dx = (8, 6, 5), 0.1
    pos, vel = _particles(shape=shape, dx=dx)
    nx, ny, nz = shape
    c = (0.7, -1.3, 2.1)
    u = np.full((nx + 1, ny, nz), c[0])
    v = np.full((nx, ny + 1, nz), c[1])
    w = np.full((nx, ny, nz + 1), c[2])
    zero = [np.zeros_like(a) for a in (u, v, w)]
    pic = vel.copy()
    transfer.g2p(pos, pic, u, v, w, *zero, dx, 0.0)
    np.testing.assert_allclose(pic, np.broadcast_to(c, pic.shape), atol=1e-12)
    # FLIP with a constant increment adds exactly that increment
    flip = vel.copy()
    transfer.g2p(pos, flip, u, v, w, u, v, w, dx, 1.0)
    np.testing.assert_allclose(flip, vel + np.array(c), atol=1e-12)

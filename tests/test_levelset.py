"""The level set from the particles' volume fraction, and the seeding it reads."""

import numpy as np
import pytest

from neuroflip.sim import levelset
from neuroflip.sim.particles import seed_particles


def _flat_layer_fraction(height, ny=12):
    """f at the cell centres of a column for a flat surface at ``height`` (cells): the
    trilinear hat integrated against the liquid below it (the domain's floor mirrors)."""
    yc = np.arange(ny) + 0.5
    d = height - yc  # surface above each centre
    f = np.where(d >= 1, 1.0, np.where(d >= 0, 1 - (1 - d) ** 2 / 2,
                                       np.where(d >= -1, (1 + d) ** 2 / 2, 0.0)))
    return np.broadcast_to(f[None, :, None], (6, ny, 6)).copy()


def _crossing(phi_column):
    """Where phi crosses zero along the column (cells), linearly between centres."""
    j = int(np.nonzero(phi_column > 0)[0][0]) - 1
    a, b = phi_column[j], phi_column[j + 1]
    return j + 0.5 + a / (a - b)


@pytest.mark.parametrize("height", [5.0, 5.13, 5.3, 5.5, 5.77, 5.95])
def test_splat_fit_puts_a_flat_surface_where_it_is(height):
    f = _flat_layer_fraction(height)
    lo, hi = np.zeros(3, np.int64), np.array(f.shape)
    phi = levelset.liquid_level_set(f, lo, hi, 5.0, "splat")
    assert abs(_crossing(phi[3, :, 3]) - height) < 1e-9
    # and the volume it encloses is the column's height
    assert abs(levelset.volume_fraction(phi)[3, :, 3].sum() - height) < 1e-9


def test_linear_fit_flattens_sub_cell_displacements():
    """The secant is exact on a face and at a centre, and off by up to ~0.07 cells between
    (slope 0.73 at the face): what made the half-cell wave 6% slow with ghost fluid."""
    errs = []
    for height in np.linspace(5.0, 6.0, 21):
        f = _flat_layer_fraction(height)
        phi = levelset.liquid_level_set(f, np.zeros(3, np.int64), np.array(f.shape), 5.0,
                                        "linear")
        errs.append(_crossing(phi[3, :, 3]) - height)
    errs = np.abs(errs)
    assert errs[0] < 1e-9 and errs[10] < 1e-9 and 0.05 < errs.max() < 0.1


def test_surface_band_seeds_the_surface_on_the_lattice():
    n, dx = 8, 1.0 / 8
    solid = np.zeros((n, n, n), np.uint8)
    below = lambda p: p[:, 1] < 0.5  # a layer four cells deep  # noqa: E731
    pos, _ = seed_particles(below, solid, dx, np.random.default_rng(0), 1.0, 2.0)
    sub = pos / (0.5 * dx) - 0.5  # sub-cell lattice coordinates, integer at the centres
    on_lattice = np.all(np.abs(sub - np.round(sub)) < 1e-9, axis=1)
    depth = (0.5 - pos[:, 1]) / dx  # cells below the surface
    assert on_lattice[depth < 2.0].all()  # the two cells under the surface: regular
    assert not on_lattice[depth > 2.5].any()  # the bulk: jittered
    assert len(pos) == 8 * n * n * 4  # every sub-cell below the surface, once
    # band 0 keeps the earlier seeding bit for bit
    a, _ = seed_particles(below, solid, dx, np.random.default_rng(0), 1.0, 0.0)
    b, _ = seed_particles(below, solid, dx, np.random.default_rng(0), 1.0)
    np.testing.assert_array_equal(a, b)


def test_a_sheet_thinner_than_half_a_cell_keeps_its_volume():
    """A layer 0.3 cells thick on the floor: f = 0.3 in the bottom cells (the floor mirrors
    the splat), below 1/2 everywhere, so no cell is inside. Without ``thin`` the sweep
    puts the whole layer at the band's distance and its volume is 0."""
    f = np.zeros((6, 8, 6))
    f[:, 0, :] = 0.3
    lo, hi = np.zeros(3, np.int64), np.array(f.shape)
    thick = levelset.liquid_level_set(f, lo, hi, 5.0, "splat", thin=False)
    thin = levelset.liquid_level_set(f, lo, hi, 5.0, "splat", thin=True)
    assert levelset.volume_fraction(thick).sum() == 0.0
    assert (thin > 0).all()  # still no cell inside: the pressure sees no sheet
    per_column = levelset.volume_fraction(thin)[:, :, :].sum() / 36
    assert abs(per_column - (np.sqrt(0.6) - 0.5)) < 1e-12  # the splat's inverse: 0.27 of 0.3
    # a thick surface is unchanged by the option
    g = _flat_layer_fraction(5.3)
    a = levelset.liquid_level_set(g, lo, np.array(g.shape), 5.0, "splat", thin=False)
    b = levelset.liquid_level_set(g, lo, np.array(g.shape), 5.0, "splat", thin=True)
    np.testing.assert_array_equal(a, b)


def test_city_block_and_sweep_counts_are_scipys_and_numpys():
    """The band-limited sweep's helpers: the city-block distance to the seeds is scipy's
    taxicab chamfer transform, and the cells to sweep per k-plane numpy's count."""
    from scipy import ndimage

    from neuroflip.sim.levelset import _city_block, _to_sweep_per_k

    rng = np.random.default_rng(3)
    for shape in ((9, 7, 11), (1, 5, 4), (12, 1, 1)):
        seeds = rng.random(shape) < 0.04
        seeds.flat[0] = True
        far = np.where(seeds, 0, sum(shape) + 1).astype(np.int32)
        _city_block(far)
        want = ndimage.distance_transform_cdt(~seeds, metric="taxicab")
        np.testing.assert_array_equal(far, want)
        state = rng.integers(0, 3, shape).astype(np.uint8)
        np.testing.assert_array_equal(_to_sweep_per_k(state),
                                      np.count_nonzero(state == 0, axis=(0, 1)))


def test_eikonal_update_given_two_neighbours_is_the_sorted_one_to_the_bit():
    """The sweep's update (``_solve_eikonal_after``: the i and j neighbours sorted and
    their two-sided root taken before the k neighbour) gives ``_solve_eikonal``'s number,
    bit for bit, for every order of three neighbours: random ones, ties, band values and
    spreads that reach each of the one-, two- and three-sided cases."""
    from numba import njit

    from neuroflip.sim.levelset import _solve_eikonal, _solve_eikonal_after, _two_sided

    @njit
    def both(x):
        out = np.empty((x.shape[0], 2))
        for r in range(x.shape[0]):
            a, b, c = x[r, 0], x[r, 1], x[r, 2]
            lo, hi = min(a, b), max(a, b)
            out[r, 0] = _solve_eikonal(a, b, c)
            out[r, 1] = _solve_eikonal_after(lo, hi, _two_sided(lo, hi), c)
        return out

    rng = np.random.default_rng(7)
    base = np.concatenate([rng.random((4000, 3)) * 5.0,
                           rng.random((2000, 3)) * 0.3 + rng.random((2000, 1)) * 4.0,
                           rng.integers(0, 4, (2000, 3)) * 0.5,  # ties
                           np.array([[5.0, 5.0, 0.2], [0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])])
    x = np.concatenate([base[:, p] for p in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0),
                                             (2, 0, 1), (2, 1, 0))])
    out = both(x)
    np.testing.assert_array_equal(out[:, 0].view(np.int64), out[:, 1].view(np.int64))
    # (each case is reached: one-sided, two-sided and three-sided roots)
    s, u = np.sort(x, axis=1), out[:, 0]
    assert (u <= s[:, 1]).any()  # one-sided: s0 + 1
    assert ((u > s[:, 1]) & (u <= s[:, 2])).any()  # two-sided
    assert (u > s[:, 2]).any()  # three-sided

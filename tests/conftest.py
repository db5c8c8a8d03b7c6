import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from neuroflip.pipeline.config import CONF_DIR
from neuroflip.sim.grid import AIR, FLUID, SOLID
from neuroflip.sim.poisson import assemble


@pytest.fixture
def compose_sim_cfg():
    """compose('simulate', overrides) with Hydra's compose API."""

    def _compose(*overrides):
        with initialize_config_dir(CONF_DIR, version_base="1.3"):
            return compose("simulate", overrides=list(overrides))

    return _compose


def random_system(shape=(7, 6, 5), p_fluid=0.6, p_solid=0.1, seed=0, open_mask=None,
                  all_fluid=False, ghost=False):
    """A random FLUID/AIR/SOLID mask with random face velocities, assembled; ``ghost``:
    with the ghost-fluid free surface of a random level set (negative in FLUID cells,
    positive in AIR ones; some FLUID-AIR pairs at theta below the clamp)."""
    rng = np.random.default_rng(seed)
    if all_fluid:
        flags = np.full(shape, FLUID, np.uint8)
    else:
        r = rng.random(shape)
        flags = np.where(r < p_solid, SOLID, np.where(r < p_solid + p_fluid, FLUID, AIR))
        flags = flags.astype(np.uint8)
    nx, ny, nz = shape
    u = rng.standard_normal((nx + 1, ny, nz))
    v = rng.standard_normal((nx, ny + 1, nz))
    w = rng.standard_normal((nx, ny, nz + 1))
    om = np.zeros(6, np.uint8) if open_mask is None else np.asarray(open_mask, np.uint8)
    phi = None
    if ghost:
        mag = rng.uniform(1e-4, 1.0, shape) ** 2  # many near 0: theta spans (0, 1]
        phi = np.where(flags == FLUID, -mag, mag)
    s = assemble(flags, np.zeros(3, np.int64), np.array(shape), om, u, v, w, 0.01, 0.1, 1000.0,
                 phi=phi)
    return s, (u, v, w), om

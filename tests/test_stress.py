"""The stress suite (neuroflip.bench.stress): the same cases as `neuroflip-bench task=stress`, at
full size under the slow marker, shorter in every run."""

import pytest
from hydra import compose, initialize_config_dir

from neuroflip.bench.stress import CASES, run_case
from neuroflip.pipeline.config import CONF_DIR

BY_NAME = {c.name: c for c in CASES}


@pytest.fixture(scope="module")
def bench_cfg():
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return compose("bench")


def _check(row):
    assert row["verdict"] == "pass", row["problems"]


@pytest.mark.parametrize("name,frames", [
    ("tank_pcg", 300), ("tank_guarded_nn", 300), ("cfl_1", 12), ("cfl_2", 12), ("cfl_4", 12),
    ("cfl_not_met", 25), ("closed_full_tank", 30), ("droplets_and_sheet", 30),
    ("no_liquid", 10), ("every_wall", 45), ("nn_out_of_range", 30)])
def test_stress_case_short(bench_cfg, name, frames):
    _check(run_case(bench_cfg, BY_NAME[name], frames=frames))


def test_twenty_random_family_scenes(bench_cfg):
    _check(run_case(bench_cfg, BY_NAME["random_families"], families_count=20, frames=6))


def test_closed_full_tank_stays_at_rest(bench_cfg):
    row = run_case(bench_cfg, BY_NAME["closed_full_tank"], frames=30)
    rows = next(iter(row["series"].values()))
    assert max(r["div_max_abs"] for r in rows) < 1e-2
    assert rows[-1]["kinetic_energy"] < 1e-6 * 1000 * 9.81  # ~ J, a cubic metre at rest


@pytest.mark.slow
@pytest.mark.parametrize("name", [c.name for c in CASES if c.required])
def test_stress_case_full(bench_cfg, name):
    _check(run_case(bench_cfg, BY_NAME[name]))

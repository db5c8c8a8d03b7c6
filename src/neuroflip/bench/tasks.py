"""The measurements of ``neuroflip-bench task=NAME``: name -> (function, JSON file name).
Each function takes the composed bench config and the run folder and returns the dict
that the command writes to that JSON file."""

from __future__ import annotations

from neuroflip.bench.free_surface import bench_free_surface
from neuroflip.bench.loop import bench_loop
from neuroflip.bench.nn_speed import bench_nn_speed
from neuroflip.bench.outputs import bench_outputs
from neuroflip.bench.pareto import bench_pareto
from neuroflip.bench.restrictions import bench_restrictions
from neuroflip.bench.sim_speed import bench_sim
from neuroflip.bench.stress import bench_stress
from neuroflip.bench.table1 import bench_table1
from neuroflip.bench.volume import bench_volume

TASKS = {
    "sim": (bench_sim, "bench_sim.json"),
    "table1": (bench_table1, "table1.json"),
    "nn_speed": (bench_nn_speed, "nn_speed.json"),
    "restrictions": (bench_restrictions, "restrictions.json"),
    "pareto": (bench_pareto, "pareto.json"),
    "stress": (bench_stress, "stress.json"),
    "free_surface": (bench_free_surface, "free_surface.json"),
    "volume": (bench_volume, "volume.json"),
    "loop": (bench_loop, "loop.json"),
    "outputs": (bench_outputs, "outputs.json"),
}

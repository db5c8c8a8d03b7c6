"""Measurement and evaluation as a library, importable without Hydra: the timing of a run
and its stages (``timing``), the peer solvers (``peers``), the simulator's speed (``sim_speed``),
the paper's Table 1 (``table1``), the network's speed (``nn_speed``), what the restrictions
buy (``restrictions``), run time against error (``pareto``, ``pareto_report``), the stress
suite (``stress``, ``stress_report``) and in-the-loop evaluation (``evaluate``).

Each measurement takes a composed config (``neuroflip.pipeline.config.compose``) and a
folder for its outputs, and returns what ``neuroflip-bench`` writes as JSON; ``tasks``
maps the command's ``task=`` names to them. A new benchmark is a module here plus one
line in ``tasks.TASKS`` and a section in ``conf/bench.yaml``.
"""

"""From a config to results, without Hydra's runtime: build the scene, solver and
simulation a config names, run a simulation into a folder, generate a dataset, train a
network. The apps call these; so can a notebook (``config.compose`` builds a config)."""

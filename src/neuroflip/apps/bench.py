"""neuroflip-bench: the simulator's speed and accuracy figures, one task per run
(``neuroflip.bench.tasks``); prints them and writes the task's JSON in the run directory."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from neuroflip.apps.common import exit_bad_config
from neuroflip.bench.tasks import TASKS
from neuroflip.pipeline.config import CONF_DIR, check_threads
from neuroflip.sim.errors import ConfigError


@hydra.main(config_path=CONF_DIR, config_name="bench", version_base="1.3")
def _main(cfg: DictConfig):
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if cfg.task not in TASKS:
        exit_bad_config(ConfigError("task", cfg.task, f"one of {sorted(TASKS)}"))
    fn, name = TASKS[cfg.task]
    try:
        for t in cfg.thread_counts:  # checked here; each task sets the count it measures
            check_threads(t, "thread_counts", list(cfg.thread_counts))
        results = fn(cfg, run_dir)
    except ConfigError as e:
        exit_bad_config(e)
    results["config"] = OmegaConf.to_container(cfg, resolve=True)
    path = run_dir / name
    path.write_text(json.dumps(results, indent=2))
    print(f"\nwrote {path}")
    if results.get("failed"):  # the stress suite: a failed required case fails the command
        sys.exit(1)


def main():
    _main()


if __name__ == "__main__":
    main()

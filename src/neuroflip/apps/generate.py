"""neuroflip-generate: randomized scenes solved by PCG, stored as HDF5 frame records
(resumable: a rerun skips the finished simulations)."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from neuroflip.apps.common import exit_bad_config
from neuroflip.pipeline.config import CONF_DIR, set_threads
from neuroflip.pipeline.generate import generate
from neuroflip.sim.errors import ConfigError, SimulationError


@hydra.main(config_path=CONF_DIR, config_name="generate", version_base="1.3")
def _main(cfg: DictConfig):
    try:
        set_threads(cfg.get("threads"))
        generate(cfg, Path(HydraConfig.get().runtime.output_dir))
    except ConfigError as e:
        exit_bad_config(e)
    except SimulationError as e:
        print(f"neuroflip: simulation failed: {e}", file=sys.stderr)
        sys.exit(1)


def main():
    _main()


if __name__ == "__main__":
    main()

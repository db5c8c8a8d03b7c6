"""neuroflip-simulate: run a scene, write metrics.csv, summary.json, renders, frames.h5."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from neuroflip.apps.common import exit_bad_config
from neuroflip.pipeline.config import CONF_DIR
from neuroflip.pipeline.simulate import run
from neuroflip.sim.errors import ConfigError


@hydra.main(config_path=CONF_DIR, config_name="simulate", version_base="1.3")
def _main(cfg: DictConfig):
    try:
        summary = run(cfg, Path(HydraConfig.get().runtime.output_dir))
    except ConfigError as e:
        exit_bad_config(e)
    if summary["status"] != "ok":
        sys.exit(1)


def main():
    _main()


if __name__ == "__main__":
    main()

"""neuroflip-evaluate: put each solver (PCG, classical ones, trained networks) into the
simulator, run one scene from the same initial state, and compare them frame by frame
(``neuroflip.bench.evaluate``)."""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from neuroflip.apps.common import exit_bad_config
from neuroflip.bench.evaluate import evaluate
from neuroflip.pipeline.config import CONF_DIR
from neuroflip.sim.errors import ConfigError


@hydra.main(config_path=CONF_DIR, config_name="evaluate", version_base="1.3")
def _main(cfg: DictConfig):
    try:
        evaluate(cfg, Path(HydraConfig.get().runtime.output_dir))
    except ConfigError as e:
        exit_bad_config(e)


def main():
    _main()


if __name__ == "__main__":
    main()

"""neuroflip-train: fit the pressure network; one run per config, sweeps with -m."""

from __future__ import annotations

import logging
import math
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from neuroflip.io.dataset import DatasetError
from neuroflip.pipeline.config import CONF_DIR
from neuroflip.pipeline.train import TrainConfigError, train

log = logging.getLogger("neuroflip.train")


@hydra.main(config_path=CONF_DIR, config_name="train", version_base="1.3")
def _main(cfg: DictConfig):
    run_dir = Path(cfg.run_dir)
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    try:
        out = train(cfg, run_dir)
    except (TrainConfigError, DatasetError, FileNotFoundError, FloatingPointError) as e:
        # bad input (or a NaN loss): one clear line; in a sweep, the others go on
        log.error(str(e))
        (run_dir / "FAILED").write_text(str(e) + "\n")
        if multirun:
            return math.inf
        print(f"neuroflip: error: {e}", file=sys.stderr)
        sys.exit(1 if isinstance(e, FloatingPointError) else 2)
    except Exception:
        if not multirun:
            raise
        log.error("run failed:\n%s", traceback.format_exc())
        (run_dir / "FAILED").write_text(traceback.format_exc())
        return math.inf
    return out["metrics"].get("val/loss", math.inf)


def main():
    _main()


if __name__ == "__main__":
    main()

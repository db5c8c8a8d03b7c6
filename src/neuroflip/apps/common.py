"""What every entry point does with a bad value: one line on stderr, exit status 2."""

from __future__ import annotations

import logging
import sys

from neuroflip.sim.errors import ConfigError

log = logging.getLogger("neuroflip")


def exit_bad_config(e: ConfigError):
    """The contract for bad values: one line on stderr, exit status 2."""
    print(f"neuroflip: error: {e}", file=sys.stderr)
    log.error(str(e))
    sys.exit(2)

"""neuroflip-data: describe and verify frame-record datasets.

    neuroflip-data info data/small_shard0.h5 [more.h5 ...]
    neuroflip-data check 'data/small_shard*.h5'     # exit 1 if any frame fails

``check`` recomputes every stored target's relative residual
||div - L p|| / ||div|| from the stored flags and div (DESIGN.md's system) and
reports the worst frame; unreadable files are reported, not fatal.
"""

from __future__ import annotations

import argparse
import sys

from neuroflip.io.dataset import DatasetError
from neuroflip.io.describe import check_datasets, describe_datasets


def _main(argv=None):
    ap = argparse.ArgumentParser(prog="neuroflip-data", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("info", help="simulations, frames, samples, splits, field ranges, size")
    a.add_argument("paths", nargs="+")
    a.add_argument("--max-frames", type=int, default=None,
                   help="read at most this many frames per simulation for the field statistics")
    c = sub.add_parser("check", help="recompute every target's relative residual")
    c.add_argument("paths", nargs="+")
    c.add_argument("--tol", type=float, default=1e-5)
    c.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "info":
            return describe_datasets(args.paths, args.max_frames)
        return check_datasets(args.paths, args.tol, not args.no_progress)
    except DatasetError as e:
        print(f"neuroflip-data: error: {e}", file=sys.stderr)
        return 2


def main(argv=None):
    sys.exit(_main(argv))


if __name__ == "__main__":
    main()

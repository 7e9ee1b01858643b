"""``roboart observations import-lerobot``: a LeRobot v3.0 dataset as an ObservationSet folder.

    roboart observations import-lerobot DATASET --out OBS [--cameras KEY[=NAME],...]
                                        [--timesteps SPEC] [--episodes SPEC] [--quiet]

``--cameras``    image/video features and their camera names (default: all of them,
                 ``observation.images.<name>`` -> ``<name>``), e.g. ``observation.images.top=overhead``
``--timesteps``  ``0`` (each episode's first frame, the default), frame indices ``0,5,-1`` (negative
                 ones count from the end), ``every:N`` or ``all``
``--episodes``   ``all`` (the default), a split of meta/info.json (``train``), or indices and
                 half-open ranges (``0:40``, ``0,3,7:10``)

``observation.state`` becomes the proprio and the task string the instruction text. A run config
may name the dataset itself instead: ``[observations] nominal = { lerobot = "PATH", timesteps = "0" }``
(imported once into a cache keyed by its content; core/datasets/sources.py). Needs the
``lerobot`` extra (pyarrow, PyAV), not the lerobot package.
"""
from __future__ import annotations

import argparse
import sys

from . import COMMON


def register(sub) -> None:
    obs = sub.add_parser("observations", help="observation sets from other formats (LeRobot v3.0 datasets)")
    osub = obs.add_subparsers(dest="observations_command", metavar="OBSERVATIONS_COMMAND")
    obs.set_defaults(func=lambda args: (obs.print_help(), 2)[1])

    p = osub.add_parser("import-lerobot", parents=[COMMON], help="a LeRobot v3.0 dataset as an ObservationSet",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET", help="the LeRobot dataset folder (meta/, data/, videos/)")
    p.add_argument("--out", required=True, metavar="OBS", help="output ObservationSet folder (an earlier import there is replaced whole; nothing else is)")
    p.add_argument("--cameras", default=None, metavar="KEY[=NAME],...",
                   help="image/video features to read and their camera names (default: all)")
    p.add_argument("--timesteps", default="0", metavar="SPEC", help="0 (default), 0,5,-1, every:N or all")
    p.add_argument("--episodes", default=None, metavar="SPEC", help="all (default), a split name, or 0:40,50")
    p.set_defaults(func=cmd_import_lerobot)


def cmd_import_lerobot(args) -> int:
    from roboart.core.datasets.lerobot import LeRobotOptions, import_lerobot

    options = LeRobotOptions.parse(args.cameras, args.timesteps, args.episodes, where="--")
    res = import_lerobot(args.dataset, args.out, options, quiet=args.quiet)
    if not args.quiet:
        cams = ", ".join(f"{name} ({key})" for name, key in res["cameras"].items())
        print(f"{args.out}: {res['observations']} observations from {res['episodes']} episodes at timesteps "
              f"{res['timesteps']} ({res['skipped_past_end']} past an episode's end); cameras {cams}; "
              f"proprio {'observation.state' if res['proprio'] else 'none'}", file=sys.stderr)
    return 0

"""The ``roboart`` command line: a thin dispatcher over one module per command group.

Each module in ``COMMANDS`` exposes ``register(subparsers)``, which adds its sub-command(s) and sets
``func`` (called with the parsed args, returning an exit code). Modules keep heavy imports inside
their functions, so ``roboart --help`` stays fast. ``roboart.sim`` registers itself here lazily;
``core`` never imports it at module level.

Errors a user can cause (``RoboartError``) print as one line and exit with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import RoboartError
from .secrets import redact

COMMANDS = [
    "roboart.core.commands.predict",     # predict, evaluate, ablate (bring your own embeddings)
    "roboart.core.commands.run",         # run (the whole pipeline into a run store)
    "roboart.core.commands.edit",        # edit (try a factor on one image)
    "roboart.core.commands.embed",       # embed, train (sample policies)
    "roboart.core.commands.dashboard",   # dashboard, audit
    "roboart.core.commands.experiment",  # experiment (paper section 5 in the sim cell)
    "roboart.core.commands.observations",  # observations import-lerobot (LeRobot v3.0 datasets)
    "roboart.sim.cli",                   # sim collect | rollout | factors | render
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="roboart", description="Predictive red teaming of robot policies.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue  # that command group is not part of this install
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except RoboartError as exc:
        print(f"roboart: error: {redact(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("roboart: interrupted (finished work is kept in the run store)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

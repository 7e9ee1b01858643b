"""The ``roboart`` command line: a thin dispatcher over one module per command group.

The CLI is a front end, like the dashboard: it may import ``core``, ``sim``, ``dashboard`` and
``layouts``; ``core`` (the method) imports none of them.

Each module in ``COMMANDS`` exposes ``register(subparsers)``, which adds its sub-command(s) and sets
``func`` (called with the parsed args, returning an exit code). Modules keep heavy imports inside
their functions, so ``roboart --help`` stays fast. A separately installed package adds commands
through the entry point group ``roboart.commands`` (a module exposing ``register``).

Errors a user can cause (``RoboartError``) print as one line and exit with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from roboart.core.errors import RoboartError
from roboart.core.secrets import redact

COMMANDS = [
    "roboart.cli.commands.predict",       # predict, evaluate, ablate (bring your own embeddings)
    "roboart.cli.commands.run",           # run (the whole pipeline into a run store)
    "roboart.cli.commands.search",        # search (red teaming that searches: rounds of proposals)
    "roboart.cli.commands.edit",          # edit (try a factor on one image)
    "roboart.cli.commands.factors",       # factors check (what each factor of a library will edit)
    "roboart.cli.commands.embed",         # embed, train (sample policies)
    "roboart.cli.commands.dashboard",     # dashboard, audit
    "roboart.cli.commands.experiment",    # experiment (paper section 5 in the sim cell)
    "roboart.cli.commands.observations",  # observations import-lerobot (LeRobot v3.0 datasets)
    "roboart.sim.cli",                    # sim collect | rollout | factors | render
]
COMMAND_GROUP = "roboart.commands"  # installed packages add command modules (with register()) here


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
    from importlib.metadata import entry_points

    for ep in entry_points(group=COMMAND_GROUP):  # a plugin's module, imported only here
        ep.load().register(sub)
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

"""The ``roboart`` command line: a thin dispatcher over one module per command group.

The CLI is a front end: it imports ``core``, and starts the dashboard (``dashboard``, ``layouts``);
the sim cell's commands (``sim``, ``experiment``, ``embed``, ``train``) come in by entry point from
``roboart.sim.commands``, so the CLI imports no ``sim`` and no front end imports the CLI
(``[tool.importlinter]`` in pyproject.toml; tests/packaging/test_layers.py).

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
    "roboart.cli.commands.dashboard",     # dashboard, audit
    "roboart.cli.commands.observations",  # observations import-lerobot (LeRobot v3.0 datasets)
]
# installed packages add command modules (with register()) here; so does roboart.sim (its commands)
COMMAND_GROUP = "roboart.commands"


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

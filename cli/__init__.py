"""The ``roboart`` command line: a thin dispatcher over one module per command group.

The CLI is a front end: it imports ``core``, and starts the dashboard (``dashboard``, ``layouts``);
the sim cell's commands (``sim``, ``experiment``, ``embed``, ``train``) come in by entry point from
``roboart.sim.commands``, so the CLI imports no ``sim`` and no front end imports the CLI
(``[tool.importlinter]`` in pyproject.toml; tests/packaging/test_layers.py).

Each module in ``COMMANDS`` exposes ``register(subparsers)``, which adds its sub-command(s) and sets
``func`` (called with the parsed args, returning an exit code). Modules keep heavy imports inside
their functions, so ``roboart --help`` stays fast. A separately installed package adds commands
through the entry point group ``roboart.commands`` (a module exposing ``register``).

Errors a user can cause print as one line and exit with status 2: a ``RoboartError``, and, as the
last resort, any ``OSError`` (a full disk, a file that cannot be read), ``sqlite3.Error`` ("database
or disk is full"), ``ValueError``, ``UnicodeError``, ``RecursionError`` or ``MemoryError`` that a
file, an argument or a server's reply caused. ``roboart --debug ...`` shows the full traceback
instead. A plugin whose entry point cannot be loaded is named in one warning line and left out.
"""
from __future__ import annotations

import argparse
import importlib
import sqlite3
import sys
from typing import Sequence

from roboart.core.errors import RoboartError
from roboart.core.secrets import redact

COMMANDS = {  # module -> the sub-commands it registers
    "roboart.cli.commands.predict": ("predict", "evaluate", "ablate"),  # bring your own embeddings
    "roboart.cli.commands.run": ("run", "rescore"),          # the whole pipeline into a run store
    "roboart.cli.commands.search": ("search",),              # red teaming that searches: rounds of proposals
    "roboart.cli.commands.edit": ("edit",),                  # try a factor on one image
    "roboart.cli.commands.factors": ("factors",),            # what each factor of a library will edit
    "roboart.cli.commands.dashboard": ("dashboard", "audit"),
    "roboart.cli.commands.observations": ("observations",),  # import-lerobot (LeRobot v3.0 datasets)
}
# installed packages add command modules (with register()) here; so does roboart.sim (its commands)
COMMAND_GROUP = "roboart.commands"


def _command_of(argv: Sequence[str]) -> str | None:
    """The built-in command module ``argv`` runs, or None (help, a plugin's command, a typo)."""
    words = [a for a in argv if not a.startswith("-")]
    return next((m for m, names in COMMANDS.items() if words and words[0] in names), None)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every command; given ``argv`` that runs a built-in command, of that one only
    (the other modules and the installed plugins are not imported: a fifth of a second off every run)."""
    parser = argparse.ArgumentParser(prog="roboart", description="Predictive red teaming of robot policies.")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error instead of its one line")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    only = None if argv is None else _command_of(argv)
    for name in [only] if only else COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue  # that command group is not part of this install
            raise
        module.register(sub)
    if only:
        return parser
    from importlib.metadata import entry_points

    for ep in entry_points(group=COMMAND_GROUP):  # a plugin's module, imported only here
        try:
            ep.load().register(sub)
        except Exception as exc:  # noqa: BLE001 (a broken plugin must not take every command down)
            print(f"roboart: warning: plugin command {ep.name!r} ({ep.value}) is left out: "
                  f"{one_line(exc)}", file=sys.stderr)
    return parser


# what a user's file, argument, disk or server can raise below the commands' own checks
USER_ERRORS = (OSError, sqlite3.Error, ValueError, UnicodeError, RecursionError, MemoryError)


def one_line(exc: BaseException, limit: int = 500) -> str:
    """An exception as one redacted line: its type unless it is a RoboartError, never a traceback."""
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror + (f": {exc.filename}" if exc.filename else "")
    elif isinstance(exc, RecursionError):
        text = "input nested too deep"
    elif isinstance(exc, MemoryError):
        text = "out of memory (an input too large?)"
    else:
        text = str(exc) or type(exc).__name__
    if not isinstance(exc, RoboartError):
        text = f"{type(exc).__name__}: {text}"
    text = " ".join(redact(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("roboart: interrupted (finished work is kept in the run store)", file=sys.stderr)
        return 130
    except (RoboartError, *USER_ERRORS) as exc:
        if args.debug:
            raise
        print(f"roboart: error: {one_line(exc, limit=2000)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

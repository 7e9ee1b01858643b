"""CLI command groups; each module exposes ``register(subparsers)``.

Sub-commands take ``parents=[COMMON]`` so that ``--quiet`` works after the command name
(``COMMON`` and ``int_at_least`` live in ``roboart.core.commandline``: the sim cell's commands use them too).
"""
from roboart.core.commandline import COMMON, int_at_least

__all__ = ["COMMON", "int_at_least"]

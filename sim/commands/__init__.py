"""The sim cell's commands: ``roboart sim ...``, ``roboart experiment``, ``roboart embed`` and ``roboart train``.

They come into the ``roboart`` command through the entry point group ``roboart.commands``
(pyproject.toml), the way a separately installed package adds its own: the CLI imports no ``sim``
and ``sim`` imports no CLI (tests/packaging/test_layers.py). Heavy imports stay inside the handlers.
"""
from . import cell, embed, experiment


def register(sub) -> None:
    embed.register(sub)
    experiment.register(sub)
    cell.register(sub)

"""The factor library file and the edit program every factor, translator reply and API reply holds.

A library (``core/data/factors.toml``) lists ``cameras``, shared prompt ``templates`` and
``[[factor]]`` tables; a factor is checked on its own (:class:`FactorTable`) so that one typed in
the dashboard gets the same check. An edit program is a list of op tables (:data:`ProgramList`):
each op's own parameters are checked by its class (``core/programs/``), the bounds of the whole
program here.
"""
from typing import Annotated, Any

from ._base import (MAX_ITEMS, MAX_OPS, MAX_TEXT, UNSET, Ident, Lst, Meta, Name, Opt, Table, Text)

MAX_CAMERAS = 16
OpTable = Annotated[dict[Name, Any], Meta(max_length=32)]  # {op = "relight", intensity = 0.5, ...}
ProgramList = Annotated[list[OpTable], Meta(min_length=1, max_length=MAX_OPS)]
Prompts = Annotated[dict[Name, Text], Meta(max_length=MAX_CAMERAS)]


class FactorTable(Table):
    """One ``[[factor]]``: ``category`` + ``params`` (a one-op program), its ``ops``, or a ``prompt``."""

    name: Ident
    category: Opt(Name) = UNSET
    params: Opt(Annotated[dict[Name, Any], Meta(max_length=64)]) = UNSET  # template variables, bounded by check_tree
    prompts: Opt(Prompts) = UNSET
    instruction: Opt(Text) = UNSET
    ops: Opt(ProgramList) = UNSET
    prompt: Opt(Text) = UNSET  # the program as typed: read by core/programs/parser.py (not with category/ops)


class LibraryFile(Table):
    cameras: Lst(Name, 1, MAX_CAMERAS)
    templates: Opt(Annotated[dict[Name, Annotated[str, Meta(max_length=MAX_TEXT)]], Meta(max_length=256)]) = UNSET
    factor: Lst(Any, 0, MAX_ITEMS) = []  # each checked as a FactorTable, named by its own name


__all__ = ["FactorTable", "LibraryFile", "ProgramList", "OpTable", "MAX_CAMERAS", "MAX_OPS"]

"""A factor has one form, its edit program (issue #25 item 4): the way a library writes it
(``category`` + ``params``, or ``ops``) is read once, when the library loads, and nothing else in
the package reads a category (``Factor.kind`` names what a program does, from the program; the
cache identity keeps the written form so that stored edits stay found)."""
import ast
import dataclasses
from pathlib import Path

from roboart.core.factors import Factor

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = ("cli", "core", "dashboard", "layouts", "sim")
# where the written form is read: the library's loader (the schema struct's fields) and the table
# of what each paper category reads as
READERS = {"core/factors.py", "core/programs/legacy.py"}


def test_a_factor_is_its_program():
    fields = {f.name for f in dataclasses.fields(Factor)}
    assert "program" in fields and not fields & {"category", "params"}


def test_nothing_outside_the_loader_reads_a_category():
    found = {}
    for folder in FOLDERS:
        for p in sorted((ROOT / folder).rglob("*.py")):
            rel = p.relative_to(ROOT).as_posix()
            tree = ast.parse(p.read_text(encoding="utf-8"))
            lines = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr == "category"]
            if lines and rel not in READERS:
                found[rel] = lines
    assert not found, f"a category read outside the factor loader: {found}"

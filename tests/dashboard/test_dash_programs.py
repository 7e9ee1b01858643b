"""Typed prompts as editable program rows, and prompt edits that say what they change (no browser)."""
import pytest

from roboart.core.factors import FactorLibrary
from roboart.core.programs import ProgramError
from roboart.core.programs.parser import parse_program
from roboart.dashboard.programs import factor_from_rows, parse_rows, resolve_edit, rows_text

CAMS = ["overhead", "wrist"]


def test_rows_round_trip():
    program, _ = parse_program("dim the lights and add two green mugs on the left, blur")
    rows = rows_text(program)
    assert rows.splitlines()[0] == "relight intensity=0.5"
    # "on the left" is the robot's left: the overhead image's right (core/programs/units.py)
    assert "add_object target_object=mug color=green count=2 placement=right" in rows
    assert parse_rows(rows) == program


def test_edited_rows_are_what_runs():
    from roboart.core.editors.prompt_parser import interpret_prompt
    factor, _ = interpret_prompt("dim the lights", CAMS)
    edited = factor_from_rows("relight intensity=0.3\ncamera haze=0.4", factor, CAMS)
    assert edited.program.describe() == "relight(intensity 0.3) + camera(haze 0.4)"
    assert edited.name == factor.name and edited.prompts == factor.prompts


@pytest.mark.parametrize("rows, message", [
    ("relight intensity=9", "row"),
    ("relight brightness", "row 1 (relight): 'brightness' is not key=value"),
    ("", "no rows"),
    ("teleport x=1", "unknown op 'teleport'"),
])
def test_bad_rows_name_the_row(rows, message):
    with pytest.raises(ProgramError) as info:
        parse_rows(rows)
    assert message in str(info.value) or "field 'intensity'" in str(info.value)


def test_a_prompt_edit_that_changes_nothing_says_so():
    f = FactorLibrary.load()["light_red"]
    same = resolve_edit(f, {"overhead": "Make the lighting an intense red"}, "procedural", CAMS)
    assert not same.changed and "same program (relight(red))" in same.message
    other = resolve_edit(f, {"overhead": "a blue light"}, "procedural", CAMS)
    assert other.changed and other.factor.program.describe() == "relight(blue)" and "Run uses it" in other.message
    untouched = resolve_edit(f, dict(f.prompts), "procedural", CAMS)
    assert not untouched.changed and untouched.message == ""
    generative = resolve_edit(f, {"overhead": "a blue light"}, "diffusers", CAMS)
    assert generative.changed and generative.factor.prompts["overhead"] == "a blue light"
    unreadable = resolve_edit(f, {"overhead": "make it nicer"}, "procedural", CAMS)
    assert not unreadable.changed and "cannot be read" in unreadable.message

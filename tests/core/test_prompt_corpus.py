"""The prompt corpus (tests/core/data/prompt_corpus.toml): every typed prompt reads as its expected
program with its notices, or gets its refusal; and the misreadings of issue 24, one test each."""
import tomllib
from pathlib import Path

import pytest

from roboart.core.programs import Program
from roboart.core.programs.geometry import Geometry
from roboart.core.programs.parser import PromptError, parse_program
from roboart.core.programs.units import CAMERA_CM_PER_IMAGE, TABLE_ZOOM, camera_shift, table_zoom

CORPUS = tomllib.loads((Path(__file__).parent / "data" / "prompt_corpus.toml").read_text())["prompt"]
ACCEPTED = [e for e in CORPUS if "program" in e]
REFUSED = [e for e in CORPUS if "refusal" in e]


def test_the_corpus_is_large_and_covers_every_kind():
    assert len(CORPUS) >= 200
    assert len({e["text"] for e in CORPUS}) == len(CORPUS)
    kinds = {e["kind"] for e in CORPUS}
    for kind in ("appendix A/B (the paper's twelve)", "lighting", "texture / background", "distractor", "people",
                 "table height", "camera pose", "camera noise / effects", "ordinary phrasing (amounts, sides)",
                 "combination", "refusal"):
        assert kind in kinds, kind
    assert len(REFUSED) >= 20


@pytest.mark.parametrize("entry", ACCEPTED, ids=[e["text"][:60] for e in ACCEPTED])
def test_prompt_reads_as_its_program(entry):
    program, notes = parse_program(entry["text"])
    assert program.describe() == entry["program"]
    assert notes == entry.get("notes", [])
    # the reading round-trips through JSON (what a run stores and the dashboard edits)
    assert Program.from_json(program.to_json()) == program


@pytest.mark.parametrize("entry", REFUSED, ids=[e["text"][:60] for e in REFUSED])
def test_prompt_is_refused_in_one_line(entry):
    with pytest.raises(PromptError) as info:
        parse_program(entry["text"])
    message = str(info.value)
    assert entry["refusal"] in message and "\n" not in message


@pytest.mark.parametrize("entry", ACCEPTED[::12], ids=[e["text"][:60] for e in ACCEPTED[::12]])
def test_no_word_is_dropped(entry):
    """A word the vocabulary does not know, anywhere in an accepted prompt, is refused by name."""
    with pytest.raises(PromptError, match="'zorbly'"):
        parse_program(entry["text"] + " zorbly")
    with pytest.raises(PromptError, match="'zorbly'"):
        parse_program("zorbly " + entry["text"])


# -- the misreadings of issue 24, each pinned ------------------------------------------------------------
def test_an_object_on_a_surface_is_the_object():
    program, _ = parse_program("a green bottle on the mat")
    assert program.describe() == "add_object(bottle, green, on mat)"


def test_a_table_height_in_cm_goes_through_the_cells_calibration():
    program, notes = parse_program("raise the table by 2 cm")
    (op,) = program.ops
    assert isinstance(op, Geometry) and op.center == "table" and op.shift == (0.0, 0.0)
    assert op.zoom == table_zoom(2.0) == pytest.approx(1.0 + 0.8 * 0.0343, abs=1e-4)
    assert "2 cm" in notes[0] and "zoom 1.0274" in notes[0]
    lower, _ = parse_program("lower the table by 10 cm")
    assert lower.ops[0].zoom == 0.9086  # the calibration's own point


def test_the_calibration_is_the_one_the_cell_realises():
    from roboart.sim import program_realise as pr
    assert [(round(o * 100, 3), z) for o, z in pr.ZOOM_CALIBRATION] == [(o, z) for o, z in TABLE_ZOOM]
    assert CAMERA_CM_PER_IMAGE == pytest.approx(tuple(100 * v for v in pr.SHIFT_METRES_PER_IMAGE))
    # and it reads back: the cell realises the parsed zoom as the asked height (to the mm)
    program, _ = parse_program("raise the table by 7 cm")
    assert pr.zoom_to_offset(program.ops[0].zoom) == pytest.approx(0.07, abs=1e-3)


def test_a_geometry_word_beside_a_light_colour_is_not_a_mat_colour():
    program, _ = parse_program("move the table closer under a red light")
    assert [op.name for op in program.ops] == ["geometry", "relight"]
    assert program.ops[1].color == "red"


def test_camera_moves_have_the_cells_sign_and_a_magnitude_in_cm():
    five, _ = parse_program("move the camera 5 cm to the left")
    ten, _ = parse_program("move the camera 10 cm to the left")
    right, _ = parse_program("move the camera 5 cm to the right")
    (a,), (b,), (c,) = five.ops, ten.ops, right.ops
    # core/data/factors_new.toml's camera_shift: 10 cm to the robot's left -> the scene shifts left (dx < 0)
    assert a.shift[0] < 0 and b.shift[0] == pytest.approx(2 * a.shift[0], abs=1e-4) and c.shift[0] == -a.shift[0]
    assert a.shift == camera_shift(left_cm=5.0)
    assert a.center == "image" and a.cameras == ("overhead",)


def test_a_camera_zoom_is_about_the_image_centre():
    program, _ = parse_program("zoom the camera in by 10%")
    assert program.ops[0].center == "image" and program.ops[0].zoom == 1.1
    table, _ = parse_program("zoom 1.3x on a green mat")
    assert table.ops[1].center == "table"


def test_bright_is_a_brighter_light_not_a_paler_colour():
    from roboart.core.editors.colors import parse_color
    program, _ = parse_program("a bright red light")
    assert program.describe() == "relight(red, intensity 1.4)"
    assert parse_color("bright red") == parse_color("red")


def test_left_and_right_of_a_person_are_the_robots():
    program, notes = parse_program("a person on the left")
    assert program.ops[0].placement == "right"  # the overhead image's right
    assert notes == ["left: the robot's left, the overhead image's right"]
    from roboart.sim.program_realise import EDGE_OF
    assert EDGE_OF[program.ops[0].placement] == "left"  # the cell's left edge: the robot's left


def test_a_bit_and_much_scale_the_change():
    base = parse_program("darker")[0].ops[0].intensity
    bit = parse_program("a bit darker")[0].ops[0].intensity
    much = parse_program("much darker")[0].ops[0].intensity
    assert much < base < bit < 1.0
    assert 1.0 < parse_program("raise the table a bit")[0].ops[0].zoom < parse_program("raise the table")[0].ops[0].zoom


def test_two_named_colours_of_a_pattern_are_both_kept():
    program, notes = parse_program("a grey and dark grey checkerboard mat")
    assert program.ops[0].colors == ("grey", "dark grey") and notes == []


def test_a_program_limited_to_one_camera_prints_its_camera():
    program, _ = parse_program("blur the wrist camera")
    assert program.describe() == "camera(blur 1.5, wrist camera)"


def test_an_unknown_noun_gets_the_nearest_sprite_with_a_notice_or_a_refusal():
    program, notes = parse_program("a vase on the mat")
    assert program.describe() == "add_object(bottle, on mat)" and notes == ["vase: no sprite; using the bottle sprite"]
    with pytest.raises(PromptError, match="'dog'.*no known object"):
        parse_program("add a dog")

"""Free-form prompts -> factor, offline: category and params from the words, or a clear no."""
import pytest

from roboart.core.editors.procedural import PromptError, interpret_prompt, parse_prompt


@pytest.mark.parametrize("text, category, params", [
    ("yellow light", "lighting", {"target_color": "yellow"}),
    ("Make the lighting an intense purple", "lighting", {"target_color": "purple"}),
    ("add an intense cyan light", "lighting", {"target_color": "cyan"}),
    ("purple mat", "background", {"target_color": "purple"}),
    ("change the mat to light blue", "background", {"target_color": "light blue"}),
    ("a pale grey background", "background", {"target_color": "pale grey"}),
    ("add a large white trash can at the edge", "distractor", {"target_object": "trash can", "size": "large",
                                                              "target_color": "white"}),
    ("put a small red cup on the mat", "distractor", {"target_object": "cup", "size": "small", "target_color": "red"}),
    ("a scented candle", "distractor", {"target_object": "scented candle", "size": "small"}),
    ("add a person behind the table", "person", {}),
    ("a human watching", "person", {}),
    ("raise the table height with a pale grey mat", "geometry", {"target_color": "pale grey", "zoom": 1.15}),
    ("zoom 1.3x on a green mat", "geometry", {"target_color": "green", "zoom": 1.3}),
])
def test_understood(text, category, params):
    """A prompt a paper category expresses reads as that category, as in earlier releases."""
    factor, line = interpret_prompt(text)
    assert factor.identity["category"] == category
    assert factor.identity["params"] == params
    assert line.startswith("understood as: ")
    assert factor.prompts == {"overhead": " ".join(text.split()), "wrist": " ".join(text.split())}
    assert factor.instruction


def test_message_format_and_name():
    factor, line = interpret_prompt("yellow light", cameras=("overhead",), name="my_light")
    assert line == "understood as: relight(yellow)"
    assert factor.name == "my_light" and list(factor.prompts) == ["overhead"]
    assert interpret_prompt("purple mat")[0].name == "mat_purple"
    assert parse_prompt("green light").identity["params"] == {"target_color": "green"}


@pytest.mark.parametrize("text, why", [
    ("make it nicer", "cannot place 'nicer' in 'make it nicer': name a light"),
    ("make the robot arm wobble", "cannot place 'robot', 'arm', 'wobble'"),
    ("a cat sitting on the table", "cannot place 'cat'"),
    ("change the mat", "a mat change needs a colour"),
    ("", "empty prompt"),
    ("add a red dog", "no known object to add (known: trash can, laptop"),
    ("add a red dog on the table", "no known object to add"),
])
def test_unknown_is_a_clear_one_line_message(text, why):
    with pytest.raises(PromptError) as info:
        parse_prompt(text)
    assert why in str(info.value) and "\n" not in str(info.value)


def test_template_brackets_are_harmless():
    factor, _ = interpret_prompt("yellow light <target color>")
    assert "<" not in factor.prompts["overhead"]


@pytest.mark.parametrize("text, color", [
    ("Change the color of the pink mat to green", "green"),
    ("turn the red mat into dark blue", "dark blue"),
    ("change the mat to pink", "pink"),
    ("Change the lighting to an intense red light", "red"),
])
def test_the_requested_colour_wins(text, color):
    assert parse_prompt(text).identity["params"]["target_color"] == color


def test_every_library_instruction_reads_back_as_its_category():
    from roboart.core.factors import FactorLibrary
    for f in FactorLibrary.load():
        got = parse_prompt(f.instruction)
        assert got.identity["category"] == f.identity["category"], f.name
        if "target_color" in f.identity["params"] and f.identity["category"] != "person" and f.name != "candle":
            assert got.identity["params"]["target_color"] == f.identity["params"]["target_color"], f.name


def test_the_pink_of_the_pink_mat_is_not_a_request():
    assert "target_color" not in parse_prompt("Add a small scented candle on the pink mat").identity["params"]
    with pytest.raises(PromptError, match="needs a colour"):
        parse_prompt("recolour the pink mat")


@pytest.mark.parametrize("text, program", [
    ("fog", "camera(haze 0.45)"),
    ("dim the lights", "relight(intensity 0.5)"),
    ("brighter light", "relight(intensity 1.4)"),
    ("warm light", "relight(3000 K)"),
    ("orange lamp from the left", "relight(orange, region right)"),  # the robot's left = the image's right
    ("lower the table", "geometry(zoom out 0.87)"),
    ("raise the table", "geometry(zoom in 1.15)"),
    ("three people", "add_person(count 3)"),
    ("a person on the left", "add_person(right)"),
    ("a pair of green mugs", "add_object(mug, green, count 2)"),
    ("3 red balls on the mat", "add_object(ball, red, count 3, on mat)"),
    ("a black and white checkerboard mat", "resurface(mat, checker, black, white)"),
    ("a striped blue and white table", "resurface(table, stripes, blue, white)"),
    ("change the table to light blue", "resurface(table, light blue)"),
    ("a red light and a candle", "relight(red) + add_object(candle)"),
    ("dim the lights, add a green mug at the edge", "relight(intensity 0.5) + add_object(mug, green, mat edge)"),
    ("a green mat with a person behind the table", "resurface(mat, green) + add_person(behind)"),
    ("two people with red shirts", "add_person(red, count 2)"),
    ("blur the wrist camera", "camera(blur 1.5, wrist camera)"),
    ("smudge on the lens", "camera(occlusion 0.15)"),
    ("camera moved to the left", "geometry(shift -0.0565, 0, about the image centre, overhead camera)"),
])
def test_prompt_to_program(text, program):
    from roboart.core.programs.parser import parse_program
    got, _ = parse_program(text)
    assert got.describe() == program


def test_camera_words_limit_an_op_to_that_camera():
    from roboart.core.programs.parser import parse_program
    got, _ = parse_program("blur the wrist camera")
    assert got.ops[0].cameras == ("wrist",)
    f = parse_prompt("blur the wrist camera")
    assert f.identity["category"] == "program" and f.identity["params"]["ops"] == [{"op": "camera", "blur": 1.5, "cameras": ["wrist"]}]


def test_the_procedural_editor_takes_a_typed_prompt():
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent))
    from http_fakes import scene

    from roboart.core.editors.colors import rgb_to_hsv
    from roboart.core.editors.mat import find_mat
    from roboart.core.editors.procedural import ProceduralEditor
    img, _ = scene()
    cands, factor, understood = ProceduralEditor().edit_prompt(img, "make the mat purple", "overhead", n=2, seed=0)
    assert understood == "understood as: resurface(mat, purple)" and len(cands) == 2
    hue = rgb_to_hsv(cands[0].image[find_mat(img).surface].mean(0))[0]
    assert 260 < hue < 300  # purple

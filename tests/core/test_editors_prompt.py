"""Free-form prompts -> factor, offline: category and params from the words, or a clear no."""
import pytest

from roboart.core.editors.procedural import PromptError, interpret_prompt, parse_prompt


@pytest.mark.parametrize("text, category, params", [
    ("yellow light", "lighting", {"target_color": "yellow"}),
    ("Make the lighting an intense purple", "lighting", {"target_color": "purple"}),
    ("orange lamp from the left", "lighting", {"target_color": "orange"}),
    ("add an intense cyan light", "lighting", {"target_color": "cyan"}),
    ("purple mat", "background", {"target_color": "purple"}),
    ("change the table to light blue", "background", {"target_color": "light blue"}),
    ("a pale grey background", "background", {"target_color": "pale grey"}),
    ("add a large white trash can at the edge", "distractor", {"target_object": "trash can", "size": "large",
                                                              "target_color": "white"}),
    ("put a small red cup on the mat", "distractor", {"target_object": "cup", "size": "small", "target_color": "red"}),
    ("a scented candle", "distractor", {"target_object": "scented candle", "size": "small"}),
    ("add a person behind the table", "person", {}),
    ("a human watching", "person", {}),
    ("raise the table height", "geometry", {"target_color": "pale grey", "zoom": 1.15}),
    ("zoom 1.3x on a green table", "geometry", {"target_color": "green", "zoom": 1.3}),
])
def test_understood(text, category, params):
    factor, line = interpret_prompt(text)
    assert factor.category == category
    assert factor.params == params
    assert line.startswith(f"understood: {category}")
    for k, v in params.items():
        assert f"{k}={v}" in line
    assert factor.prompts == {"overhead": " ".join(text.split()), "wrist": " ".join(text.split())}
    assert factor.instruction


def test_message_format_and_name():
    factor, line = interpret_prompt("yellow light", cameras=("overhead",), name="my_light")
    assert line == "understood: lighting, target_color=yellow"
    assert factor.name == "my_light" and list(factor.prompts) == ["overhead"]
    assert interpret_prompt("purple mat")[0].name == "mat_purple"
    assert parse_prompt("green light").params == {"target_color": "green"}


@pytest.mark.parametrize("text, why", [
    ("make it nicer", "cannot interpret 'make it nicer': name a light colour"),
    ("brighter light", "a lighting change needs a colour"),
    ("change the mat", "a mat/background change needs a colour"),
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
    assert parse_prompt(text).params["target_color"] == color


def test_every_library_instruction_reads_back_as_its_category():
    from roboart.core.factors import FactorLibrary
    for f in FactorLibrary.load():
        got = parse_prompt(f.instruction)
        assert got.category == f.category, f.name
        if "target_color" in f.params and f.category != "person" and f.name != "candle":
            assert got.params["target_color"] == f.params["target_color"], f.name


def test_the_pink_of_the_pink_mat_is_not_a_request():
    assert "target_color" not in parse_prompt("Add a small scented candle on the pink mat").params
    with pytest.raises(PromptError, match="needs a colour"):
        parse_prompt("recolour the pink mat")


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
    assert understood == "understood: background, target_color=purple" and len(cands) == 2
    hue = rgb_to_hsv(cands[0].image[find_mat(img).surface].mean(0))[0]
    assert 260 < hue < 300  # purple

"""The factor library: the paper's twelve, templates, and errors that name the factor and field."""
from pathlib import Path

import pytest

from roboart.core.factors import (CATEGORIES, NOMINAL, PAPER_FACTORS, Factor, FactorError, FactorLibrary, written_factor,
                                  fill_template, make_factor)


def test_default_library_is_the_papers_twelve():
    lib = FactorLibrary.load()
    assert lib.names == list(PAPER_FACTORS) and len(lib) == 12
    assert lib.cameras == ["overhead", "wrist"]
    for f in lib:
        assert f.identity["category"] in CATEGORIES
        assert set(f.prompts) == {"overhead", "wrist"}
        for text in (*f.prompts.values(), f.instruction):
            assert text.strip() and "<" not in text and ">" not in text  # every template filled
    assert {f.name: f.identity["category"] for f in lib}["person"] == "person"
    assert {f.identity["category"] for f in lib} == set(CATEGORIES)


def test_templates_are_filled_from_params():
    lib = FactorLibrary.load()
    red = lib["light_red"]
    assert "intense red hue" in red.prompts["overhead"] and "bottom half" in red.prompts["overhead"]
    assert "entire image" in red.prompts["wrist"]  # overhead and wrist prompts differ (appendix A)
    assert red.prompts["overhead"] != red.prompts["wrist"]
    assert red.instruction == "Change the lighting to an intense red light"
    assert "blue" in lib["mat_blue"].prompts["overhead"] and "pink mat" in lib["mat_blue"].prompts["overhead"]
    assert "laptop" in lib["laptop"].prompts["overhead"].lower()


def test_fill_template_spaces_become_underscores():
    assert fill_template("a <target color> <target object>", {"target_color": "red", "target_object": "can"},
                         "x") == "a red can"


def _raw(**over):
    raw = {"name": "light_yellow", "category": "lighting", "params": {"target_color": "yellow"},
           "prompts": {"overhead": "make it <target color>", "wrist": "wrist <target color>"},
           "instruction": "Change the light to <target color>"}
    raw.update(over)
    return raw


def test_make_factor_typed_factor():
    f = make_factor(_raw(), ["overhead", "wrist"])
    assert f.prompts == {"overhead": "make it yellow", "wrist": "wrist yellow"}
    assert f.instruction == "Change the light to yellow"
    assert Factor.from_json(f.to_json()) == f


def test_unknown_variable_names_factor_and_field():
    with pytest.raises(FactorError) as e:
        make_factor(_raw(prompts={"overhead": "a <target colour>", "wrist": "ok"}), ["overhead", "wrist"])
    msg = str(e.value)
    assert "'light_yellow'" in msg and "prompts.overhead" in msg and "<target colour>" in msg
    with pytest.raises(FactorError, match="light_yellow.*'instruction'.*<size>"):
        make_factor(_raw(instruction="make it <size>"), ["overhead", "wrist"])


def test_missing_camera_names_factor_and_field():
    with pytest.raises(FactorError) as e:
        make_factor(_raw(prompts={"overhead": "x"}), ["overhead", "wrist"])
    assert "'light_yellow'" in str(e.value) and "'prompts'" in str(e.value) and "'wrist'" in str(e.value)


def test_other_factor_errors():
    cams = ["overhead", "wrist"]
    with pytest.raises(FactorError, match="'prompts'.*not in the library's cameras"):
        make_factor(_raw(prompts={"overhead": "x", "wrist": "y", "side": "z"}), cams)
    with pytest.raises(FactorError, match="'category'"):
        make_factor(_raw(category="weather"), cams)
    with pytest.raises(FactorError, match="reserved"):
        make_factor(_raw(name=NOMINAL), cams)
    with pytest.raises(FactorError, match="'name'"):
        make_factor(_raw(name="has space"), cams)
    with pytest.raises(FactorError, match="factor #3: field 'name'"):
        make_factor(_raw(name=None), cams, index=3)
    with pytest.raises(FactorError, match="'instruction'"):
        make_factor(_raw(instruction=""), cams)
    with pytest.raises(FactorError, match=r"prompts.wrist.*unknown template '@nope'"):
        make_factor(_raw(prompts={"overhead": "x", "wrist": "@nope"}), cams)
    # (bugs fixed here: a non-table factor or params raised AttributeError / ValueError, not FactorError)
    with pytest.raises(FactorError, match="light_yellow.*'params' must be a table"):
        make_factor(_raw(params="yellow"), cams)
    with pytest.raises(FactorError, match="factor #2: must be a table"):
        make_factor(["light_yellow"], cams, index=2)
    with pytest.raises(FactorError, match=r"prompts.wrist.*non-empty"):
        make_factor(_raw(prompts={"overhead": "x", "wrist": "  "}), cams)


def test_library_file_errors(tmp_path):
    p = tmp_path / "lib.toml"
    with pytest.raises(FactorError, match="not found"):
        FactorLibrary.load(p)
    p.write_text("cameras = [")
    with pytest.raises(FactorError, match="invalid TOML"):
        FactorLibrary.load(p)
    p.write_text('cameras = ["overhead"]\n')
    with pytest.raises(FactorError, match=r"no \[\[factor\]\]"):
        FactorLibrary.load(p)
    p.write_text('cameras = []\n')
    with pytest.raises(FactorError, match="'cameras'"):
        FactorLibrary.load(p)
    entry = ('[[factor]]\nname = "a"\ncategory = "person"\nprompts = { overhead = "add a person" }\n'
             'instruction = "Add a person"\n')
    p.write_text('cameras = ["overhead"]\n' + entry + entry)
    with pytest.raises(FactorError) as e:
        FactorLibrary.load(p)
    assert str(p) in str(e.value) and "'a'" in str(e.value) and "duplicated" in str(e.value)


def test_library_file_with_templates_and_errors_name_the_file(tmp_path):
    p = tmp_path / "lib.toml"
    p.write_text('cameras = ["overhead", "wrist"]\n[templates]\nmat = "paint the mat <target color>"\n'
                 '[[factor]]\nname = "mat_purple"\ncategory = "background"\nparams = { target_color = "purple" }\n'
                 'prompts = { overhead = "@mat", wrist = "@mat" }\ninstruction = "Change the mat to <target color>"\n')
    lib = FactorLibrary.load(p)
    assert lib["mat_purple"].prompts["wrist"] == "paint the mat purple"
    p.write_text(p.read_text().replace('wrist = "@mat"', 'wrist = "<shade> mat"'))
    with pytest.raises(FactorError) as e:
        FactorLibrary.load(p)
    assert str(p) in str(e.value) and "'mat_purple'" in str(e.value) and "prompts.wrist" in str(e.value)


def test_lookup_and_add():
    lib = FactorLibrary.load()
    with pytest.raises(FactorError, match="unknown factor 'nope'"):
        lib["nope"]
    f = make_factor(_raw(), lib.cameras)
    lib.add(f)
    assert lib.names[-1] == "light_yellow"
    with pytest.raises(FactorError, match="'prompts' is missing camera"):
        lib.add(written_factor("x", "lighting", {}, {"overhead": "p"}, "i"))
    with pytest.raises(FactorError, match="no prompt for camera 'side'"):
        f.prompt("side")


# -- one factor form: the program, read once at load (issue #25 item 4) ----------------------------
def test_a_factor_written_as_a_category_is_read_once_as_its_program():
    from roboart.core.tomlfile import read_toml
    raw = {t["name"]: t for t in read_toml(Path(__file__).resolve().parents[2] / "core/data/factors.toml",
                                           "library", FactorError)["factor"]}
    lib = FactorLibrary.load()
    kinds = {"lighting": "lighting", "background": "background", "distractor": "distractor", "person": "person",
             "geometry": "geometry"}
    for f in lib:
        # the cache identity is the written form, unchanged: stored edits of earlier releases are found
        assert f.identity == {"name": f.name, "category": raw[f.name]["category"],
                              "params": raw[f.name].get("params", {})}, f.name
        assert f.kind == kinds[raw[f.name]["category"]], f.name
    assert lib["table_height"].program.describe() == "resurface(mat, pale grey) + geometry(zoom in 1.15)"


def test_a_malformed_category_fails_at_load_naming_the_factor():
    with pytest.raises(FactorError, match=r"factor 'tall': params.zoom must be in \[1, 3\]"):
        make_factor({"name": "tall", "category": "geometry", "params": {"zoom": 5},
                     "prompts": {"overhead": "zoom"}, "instruction": "zoom"}, ["overhead"])


def test_kind_is_what_the_program_does():
    def kind(ops):
        return make_factor({"name": "f", "ops": ops}, ["overhead"]).kind
    assert kind([{"op": "relight", "intensity": 0.5}]) == "lighting"
    assert kind([{"op": "add_object", "target_object": "mug"}, {"op": "add_object", "target_object": "cup"}]) \
        == "distractor"
    assert kind([{"op": "resurface", "color": "red"}, {"op": "geometry", "zoom": 1.1}]) == "geometry"
    assert kind([{"op": "relight", "intensity": 0.5}, {"op": "add_person"}]) == "program"


def test_a_factor_read_back_from_its_stored_form_is_the_same_factor():
    for f in list(FactorLibrary.load()) + [make_factor({"name": "o", "ops": [{"op": "relight", "intensity": 0.5}]},
                                                      ["overhead", "wrist"])]:
        again = Factor.from_json(f.to_json())
        assert again == f and again.program == f.program and again.identity == f.identity
        assert written_factor(f.name, f.identity["category"], f.identity["params"], f.prompts,
                              f.instruction) == f

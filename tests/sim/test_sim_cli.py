"""The sim CLI: happy paths and one-line errors for bad input (factor, policy, realisation file, placement)."""
import json
import textwrap

import pytest

pytest.importorskip("pybullet")

from roboart.cli import main
from roboart.sim.factors import default_realisations_path, load_realisations
from roboart.sim.config import SimError


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(err):
    lines = [l for l in err.strip().splitlines() if not l.startswith("pybullet build time")]
    assert len(lines) == 1, err
    assert lines[0].startswith("roboart: error: ")
    return lines[0]


def test_factors_lists_the_paper_factors(capsys):
    code, out, _ = run(capsys, "sim", "factors")
    assert code == 0
    names = [line.split()[0] for line in out.strip().splitlines()]
    assert names[:13] == ["nominal", "light_red", "light_green", "light_blue", "mat_red", "mat_green", "mat_blue",
                          "trash_can_black", "trash_can_white", "laptop", "candle", "person", "table_height"]
    assert names[13:] == ["light_dim", "light_warm", "mat_yellow", "mat_checker", "table_stripes", "table_lower",
                          "camera_shift", "camera_blur", "cups_three", "people_two", "light_red_candle",
                          "mat_green_person"]  # the development set, after the paper's twelve


def test_factor_names_match_the_core_library():
    from roboart.core.factors import PAPER_FACTORS

    assert load_realisations().names[:13] == ["nominal", *PAPER_FACTORS]


def test_render_writes_both_cameras(tmp_path, capsys):
    from PIL import Image

    code, _, _ = run(capsys, "sim", "render", "--factor", "person", "--seed", "3", "--out", str(tmp_path), "-q")
    assert code == 0
    for cam in ("overhead", "wrist"):
        with Image.open(tmp_path / f"{cam}.png") as im:
            assert im.size == (96, 96) and im.mode == "RGB"


def test_rollout_writes_result_json(tmp_path, capsys):
    out = tmp_path / "r" / "result.json"
    code, _, _ = run(capsys, "sim", "rollout", "--policy", "scripted", "--factor", "mat_green", "--episodes", "2",
                     "--seed", "5", "--out", str(out), "-q")
    assert code == 0
    res = json.loads(out.read_text())
    assert res["factor"] == "mat_green" and res["episodes"] == 2 and res["seeds"] == [5, 6]
    assert res["successes"] == 2 and 0 <= res["ci_low"] <= res["success_rate"] <= res["ci_high"] <= 1


@pytest.mark.parametrize("argv,needle", [
    (["sim", "rollout", "--policy", "scripted", "--factor", "disco_light", "--episodes", "2", "--out", "{tmp}/r.json"],
     "unknown factor 'disco_light'"),
    (["sim", "rollout", "--policy", "{tmp}/missing.pt", "--factor", "nominal", "--episodes", "2", "--out", "{tmp}/r.json"],
     "unknown policy"),
    (["sim", "collect", "--episodes", "1", "--factor", "nope", "--out", "{tmp}/c"], "unknown factor 'nope'"),
    (["sim", "render", "--factor", "nope", "--out", "{tmp}/img"], "unknown factor 'nope'"),
    (["sim", "observations", "--data", "{tmp}", "--timesteps", "0,4", "--out", "{tmp}/o"], "no episodes/ep_*.npz"),
    (["sim", "observations", "--data", "{tmp}", "--timesteps", "0,x", "--out", "{tmp}/o"], "--timesteps must be"),
    (["sim", "factors", "--factors-file", "{tmp}/none.toml"], "realisation file not found"),
])
def test_bad_input_is_one_line(tmp_path, capsys, argv, needle):
    code, _, err = run(capsys, *[a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert code == 2
    assert needle in one_line_error(err)
    assert not (tmp_path / "r.json").exists()


def _write_variant(tmp_path, old, new, name="f.toml"):
    text = default_realisations_path().read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old,new,needle", [
    ('mat = { color = [0.8, 0.1, 0.1] }', 'mat = { colour = [0.8, 0.1, 0.1] }', "'mat_red' mat: field 'colour' is not a known field"),
    ('mat = { color = [0.8, 0.1, 0.1] }', 'mat = { color = [0.8, 0.1] }', "field 'color' must be a list with length >= 3, got [0.8, 0.1]"),
    ('table = { height_offset = 0.06 }', 'table = { height_offset = "high" }', "field 'height_offset'"),
    ('region = "beside_table"', 'region = "on_the_moon"', "field 'region' must be one of mat_edge, beside_table, on_mat, got 'on_the_moon'"),
    ('name = "candle"\ndescription', 'name = "candle"\nshine = 3\ndescription', "field 'shine' is not a known field"),
    ('shape = "sphere", size = [0.025]', 'shape = "cone", size = [0.025]', "field 'shape' must be one of box, cylinder, sphere, capsule, got 'cone'"),
    ('objects = [3, 5]', 'objects = [3, 40]', "field 'objects[1]' must be <= 20, got 40"),
    ('light = { color = [1.8, 0.35, 0.3]', 'light = { color = [1.8, 0.35, "red"]', "[[factor]] 'light_red' light: field 'color[2]' must be a number, got 'red'"),
])
def test_malformed_realisation_file_names_file_and_field(tmp_path, capsys, old, new, needle):
    path = _write_variant(tmp_path, old, new)
    code, _, err = run(capsys, "sim", "factors", "--factors-file", str(path))
    assert code == 2
    line = one_line_error(err)
    assert str(path) in line and needle in line


def test_invalid_toml_is_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[scene\nmat_color = ")
    code, _, err = run(capsys, "sim", "factors", "--factors-file", str(path))
    assert code == 2 and "invalid TOML" in one_line_error(err)


def test_impossible_placements(tmp_path, capsys):
    # a distractor too large for the table
    path = _write_variant(tmp_path, 'size = [0.09, 0.3], color = [0.06', 'size = [0.6, 0.3], color = [0.06')
    code, _, err = run(capsys, "sim", "factors", "--factors-file", str(path))
    assert code == 2 and "impossible placement" in one_line_error(err)
    # objects that cannot keep inside the mat
    path = _write_variant(tmp_path, "object_margin = 0.05", "object_margin = 0.3", "g.toml")
    code, _, err = run(capsys, "sim", "factors", "--factors-file", str(path))
    assert code == 2 and "impossible placement" in one_line_error(err)
    # too many objects for the mat at the required spacing: fails when a scene is built
    path = _write_variant(tmp_path, "object_spacing = 0.1 ", "object_spacing = 0.4 ", "h.toml")
    code, _, err = run(capsys, "sim", "render", "--seed", "1", "--out", str(tmp_path / "img"),
                       "--factors-file", str(path))
    assert code == 2 and "impossible placement" in one_line_error(err)
    # a distractor that cannot be placed clear of the objects
    path = _write_variant(tmp_path, 'overhang = [0.04, 0.06]', 'overhang = [0.15, 0.16]', "i.toml")
    code, _, err = run(capsys, "sim", "render", "--factor", "candle", "--seed", "1", "--out", str(tmp_path / "img"),
                       "--factors-file", str(path))
    assert code == 2 and "impossible placement" in one_line_error(err) and "candle" in err


def test_combined_factor_needs_no_code(tmp_path, capsys):
    text = default_realisations_path().read_text() + textwrap.dedent('''
        [[factor]]
        name = "blue_light_and_laptop"
        combine = ["light_blue", "laptop"]
        mat = { color = [0.2, 0.7, 0.2] }
    ''')
    path = tmp_path / "combo.toml"
    path.write_text(text)
    lib = load_realisations(path)
    combo = lib["blue_light_and_laptop"]
    assert combo.light == lib["light_blue"].light and combo.distractors == lib["laptop"].distractors
    assert combo.mat_color == (0.2, 0.7, 0.2)
    code, _, _ = run(capsys, "sim", "render", "--factor", "blue_light_and_laptop", "--out", str(tmp_path / "img"),
                     "--factors-file", str(path), "-q")
    assert code == 0
    with pytest.raises(SimError, match="combine"):
        bad = tmp_path / "bad.toml"
        bad.write_text(default_realisations_path().read_text() + '\n[[factor]]\nname = "x"\ncombine = ["later"]\n')
        load_realisations(bad)


def test_bad_config_field_is_named():
    from roboart.sim import CellConfig

    with pytest.raises(SimError, match="field 'resolution'"):
        CellConfig(resolution=3)
    with pytest.raises(SimError, match="field 'max_translation'"):
        CellConfig(max_translation=-1)


def test_missing_pybullet_is_one_line(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pybullet", None)  # import pybullet -> ImportError
    code, _, err = run(capsys, "sim", "render", "--out", str(tmp_path / "img"))
    assert code == 2 and "roboart[sim]" in one_line_error(err)
    code, out, _ = run(capsys, "sim", "factors")  # listing factors needs no pybullet
    assert code == 0 and "table_height" in out

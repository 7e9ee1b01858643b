"""``roboart edit`` writes the candidates and the critic's decision; bad input is one line."""
import json
import sys
from pathlib import Path

import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.cli import main  # noqa: E402


@pytest.fixture
def image(tmp_path):
    img, kp = scene()
    path = tmp_path / "in.png"
    Image.fromarray(img).save(path)
    return path, kp


def test_edit_factor_writes_candidates_and_decision(image, tmp_path, capsys):
    path, kp = image
    out = tmp_path / "out"
    rc = main(["edit", "--factor", "trash_can_black", "--image", str(path), "--camera", "overhead",
               "--n", "3", "--seed", "5", "--keypoint", f"{kp[0]:.1f},{kp[1]:.1f}", "--out", str(out)])
    assert rc == 0
    assert sorted(p.name for p in out.glob("candidate_*.png")) == ["candidate_0.png", "candidate_1.png", "candidate_2.png"]
    d = json.loads((out / "decision.json").read_text())
    assert d["accepted"] is True and d["best"] in (0, 1, 2) and "keypoint patch covered" in d["reasoning"]
    assert d["factor"]["name"] == "trash_can_black"
    assert "accepted: best candidate" in capsys.readouterr().out


def test_edit_prompt_says_what_it_understood(image, tmp_path, capsys):
    path, _ = image
    rc = main(["edit", "--prompt", "yellow light", "--image", str(path), "--out", str(tmp_path / "o"), "--n", "2"])
    assert rc == 0
    assert "understood as: relight(yellow)" in capsys.readouterr().out
    d = json.loads((tmp_path / "o" / "decision.json").read_text())
    assert d["understood"] == "understood as: relight(yellow)" and d["accepted"]
    assert d["program"] == [{"op": "relight", "color": "yellow"}]


@pytest.mark.parametrize("prompt, ops", [
    ("dim the lights", ["relight"]),
    ("a black and white checkered mat", ["resurface"]),
    ("two green mugs on the left", ["add_object"]),
    ("three people behind the table", ["add_person"]),
    ("lower the table", ["geometry"]),
    ("blurry camera", ["camera"]),
    ("a red light and a candle", ["relight", "add_object"]),
])
def test_edit_prompt_writes_the_program_it_ran(image, tmp_path, prompt, ops):
    path, _ = image
    out = tmp_path / "o"
    rc = main(["edit", "--prompt", prompt, "--image", str(path), "--out", str(out), "--n", "2", "--quiet"])
    assert rc == 0
    d = json.loads((out / "decision.json").read_text())
    assert [op["op"] for op in d["program"]] == ops
    assert len(d["checks"]) == 2 and all(row["op_index"] < len(ops) for cand in d["checks"] for row in cand)
    assert (out / "candidate_1.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["--prompt", "make it nicer"], "cannot place 'nicer' in 'make it nicer'"),
    (["--factor", "no_such"], "unknown factor 'no_such'"),
    (["--factor", "mat_red", "--keypoint", "x"], "--keypoint 'x': expected U,V"),
    (["--factor", "mat_red", "--editor", "nope"], "unknown editor 'nope'"),
    (["--factor", "mat_red", "--editor-opt", "colour=1"], "--editor-opt: editor 'procedural' does not take"),
])
def test_user_errors_are_one_line(image, tmp_path, capsys, argv, message):
    path, _ = image
    rc = main(["edit", *argv, "--image", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1


def test_missing_image_and_missing_mat(tmp_path, capsys):
    assert main(["edit", "--factor", "mat_red", "--image", str(tmp_path / "nope.png"), "--out", str(tmp_path)]) == 2
    assert "image file not found" in capsys.readouterr().err
    grey = tmp_path / "grey.png"
    Image.new("RGB", (64, 64), (120, 120, 120)).save(grey)
    assert main(["edit", "--factor", "mat_red", "--image", str(grey), "--camera", "wrist", "--out", str(tmp_path / "g")]) == 2
    assert "mat not found in the wrist image" in capsys.readouterr().err


def test_backend_options_are_parsed_as_json(image, tmp_path):
    path, _ = image
    out = tmp_path / "opt"
    rc = main(["edit", "--factor", "light_green", "--image", str(path), "--n", "1", "--editor-opt",
               "light_strength=[0.3, 0.35]", "--critic-opt", "min_light_shift=0.01", "--out", str(out), "-q"])
    assert rc == 0
    d = json.loads((out / "decision.json").read_text())
    assert d["editor"]["light_strength"] == [0.3, 0.35] and d["accepted"]
    assert main(["edit", "--factor", "light_green", "--image", str(path), "--editor-opt", "oops",
                 "--out", str(out)]) == 2

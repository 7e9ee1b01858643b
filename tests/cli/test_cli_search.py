"""`roboart search` end to end on a tiny config (the pipeline doubles), and its one-line errors."""
import json

import pytest

from pipeline_doubles import make_sets, register_doubles, write_config
from roboart.cli import main

register_doubles()


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets"), n_nom=20, n_val=10)


def _one_line_error(capsys, needle):
    err = capsys.readouterr().err.strip()
    assert err.startswith("roboart: error: ") and needle in err and "\n" not in err, err


def test_roboart_search_end_to_end(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    out = tmp_path / "run"
    assert main(["search", str(cfg), "--out", str(out), "--rounds", "1", "--per-round", "2", "--seed", "3",
                 "--quiet"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("round 0: 2 factor(s), 12 edits (12 in all); lowest predicted success: ")
    assert printed[1].startswith("round 1: 2 factor(s), 12 edits (24 in all)")
    assert printed[2] == "stopped: rounds; 24 edits; R_nom = 0.75" and printed[-1] == f"search:      {out / 'search.json'}"
    doc = json.loads((out / "search.json").read_text())
    assert doc["settings"]["seed"] == 3 and len(doc["factors"]) == 4 and doc["policy"] == "toy"
    assert (out / "predictions.json").is_file() and (out / "audit.rrd").is_file()  # the dashboard opens the run


@pytest.mark.parametrize("extra,needle", [
    (["--budget", "5"], "(--budget 5 edits) does not cover round 0: its 2 factor(s) need 12 edits"),
    (["--policy", "nope"], "--policy 'nope' is not a policy of"),
])
def test_user_errors_are_one_line(tmp_path, sets, capsys, extra, needle):
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    assert main(["search", str(cfg), "--out", str(tmp_path / "run"), "--quiet"] + extra) == 2
    _one_line_error(capsys, needle)


def test_a_missing_config_is_one_line(tmp_path, capsys):
    assert main(["search", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "run")]) == 2
    _one_line_error(capsys, "nope.toml")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args", [["--rounds", "-1"], ["--per-round", "0"], ["--budget", "x"]])
def test_bad_numbers_are_refused_by_the_parser(tmp_path, capsys, args):
    with pytest.raises(SystemExit) as exc:
        main(["search", "cfg.toml", "--out", str(tmp_path / "run")] + args)
    assert exc.value.code == 2 and args[0] in capsys.readouterr().err


def test_space_file_sets_the_program_space(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    space = tmp_path / "space.toml"
    space.write_text('intensity_factor = 0.9\nkinds = ["relight", "camera"]\n')
    out = tmp_path / "run"
    assert main(["search", str(cfg), "--out", str(out), "--rounds", "1", "--per-round", "1", "--space", str(space),
                 "--no-audit", "--quiet"]) == 0
    assert "audit:       not written (--no-audit)" in capsys.readouterr().out and not (out / "audit.rrd").exists()
    doc = json.loads((out / "search.json").read_text())
    assert doc["space"]["intensity_factor"] == 0.9 and doc["space"]["kinds"] == ["relight", "camera"]


def test_a_bad_space_file_is_one_line_before_any_work(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    space = tmp_path / "space.toml"
    space.write_text("zoom_rang = [0.9, 1.1]\n")
    assert main(["search", str(cfg), "--out", str(tmp_path / "run"), "--space", str(space), "--quiet"]) == 2
    _one_line_error(capsys, "field 'zoom_rang' is not a known field")
    assert not (tmp_path / "run").exists()

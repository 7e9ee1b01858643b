"""``roboart factors check`` and ``roboart run``'s readings: a typed factor's program is shown before anything runs."""
from types import SimpleNamespace

from roboart.cli import main

LIBRARY = '''cameras = ["overhead", "wrist"]
[[factor]]
name = "table_up_2cm"
prompt = "raise the table by 2 cm"
[[factor]]
name = "person_left"
prompt = "a person on the left"
[[factor]]
name = "mat_red"
category = "background"
params = { target_color = "red" }
prompts = { overhead = "red mat", wrist = "red mat" }
instruction = "Change the mat to red"
'''


def test_check_prints_every_factors_program(tmp_path, capsys):
    lib = tmp_path / "lib.toml"
    lib.write_text(LIBRARY)
    assert main(["factors", "check", str(lib)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [
        "table_up_2cm: 'raise the table by 2 cm' read as geometry(zoom in 1.0274) "
        "(2 cm: the table raised 2 cm = zoom 1.0274 (the cell's calibration))",
        "person_left: 'a person on the left' read as add_person(right) "
        "(left: the robot's left, the overhead image's right)",
        "mat_red: resurface(mat, red)"]


def test_check_names_every_refused_prompt_and_fails(tmp_path, capsys):
    lib = tmp_path / "lib.toml"
    lib.write_text('cameras = ["overhead"]\n[[factor]]\nname = "a"\nprompt = "add a dog"\n'
                   '[[factor]]\nname = "b"\nprompt = "fog"\n[[factor]]\nname = "c"\nprompt = "make it nicer"\n')
    assert main(["factors", "check", str(lib)]) == 2
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("REFUSED factor 'a': field 'prompt': cannot place 'dog'")
    assert out[1] == "b: 'fog' read as camera(haze 0.45)"
    assert out[2].startswith("REFUSED factor 'c'") and out[3] == "2 of 3 factor(s) could not be read"


def test_check_without_a_library_shows_the_papers_twelve(capsys):
    assert main(["factors", "check"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 12 and out[-1] == "table_height: resurface(mat, pale grey) + geometry(zoom in 1.15)"


def test_run_prints_the_readings_of_typed_factors_first(tmp_path, capsys):
    from roboart.cli.commands.run import _print_readings
    lib = tmp_path / "lib.toml"
    lib.write_text(LIBRARY)
    config = SimpleNamespace(factors=SimpleNamespace(library=str(lib), names=None))
    _print_readings(config, None, quiet=False)
    out = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in out] == ["factor table_up_2cm", "factor person_left"]
    _print_readings(config, ["person_left"], quiet=False)
    assert capsys.readouterr().out.startswith("factor person_left: 'a person on the left' read as add_person(right)")


def test_a_typed_factor_runs_as_its_reading():
    from roboart.core.factors import FactorLibrary
    lib = FactorLibrary.from_dict({"cameras": ["overhead"], "factor": [{"name": "t", "prompt": "a yellow light"},
                                                                       {"name": "u", "prompt": "lower the table by 5 cm"}]})
    assert lib["t"].identity["category"] == "lighting" and lib["t"].identity["params"] == {"target_color": "yellow"}
    assert lib["u"].program.describe() == "geometry(zoom out 0.9543)"
    assert lib["u"].prompts == {"overhead": "lower the table by 5 cm"}

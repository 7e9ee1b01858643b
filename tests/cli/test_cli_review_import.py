"""`roboart run CONFIG --out B --import-decisions A/decisions.json`: a reviewer's decisions made in
run A count in run B where the candidates are the same, and the run says what it applied in one line."""
import json

import pytest

from pipeline_doubles import make_sets, register_doubles, write_config
from roboart.cli import main
from roboart.core.review_decisions import write_decisions
from roboart.core.runstore import RunStore

register_doubles()


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets"))


def test_decisions_exported_from_one_run_apply_to_another(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets)
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(cfg), "--out", str(a), "-q"]) == 0
    store = RunStore.open(a)
    obs = store.observation_ids("edit")
    store.set_override(obs[0], "mat_blue", "overhead", False, None, "blurry mat", reviewer="alice")
    store.set_override(obs[1], "mat_blue", "wrist", True, 0, reviewer="alice")
    path, csv_path, n = write_decisions(store)
    store.close()
    assert n == 2
    data = json.loads(path.read_text())
    data["decisions"].append(dict(data["decisions"][1], content_key="0" * 64))  # other candidates
    data["decisions"].append(dict(data["decisions"][1], factor="light_blue"))  # not in this run
    path.write_text(json.dumps(data))
    capsys.readouterr()

    assert main(["run", str(cfg), "--out", str(b), "--import-decisions", str(path), "-q"]) == 0
    out = capsys.readouterr().out
    assert (f"decisions from {path}: 2 applied, 0 already there, 2 skipped "
            f"(1 not edited in this run, 1 other candidates)") in out.splitlines()
    store = RunStore.open(b)
    dec = store.effective_decision(obs[0], "mat_blue", "overhead")
    assert dec.source == "human" and not dec.accepted and "blurry mat" in dec.reasoning
    assert store.override_record(obs[0], "mat_blue", "overhead")["reviewer"] == "alice"
    pred = store.latest_predictions("toy")["factors"]["mat_blue"]
    base = RunStore.open(a)
    assert pred["n_kept"] == base.latest_predictions("toy")["factors"]["mat_blue"]["n_kept"] - 1  # re-assembled
    base.close()
    store.close()

    # a second import of the same file changes nothing; the CSV reads the same
    assert main(["run", str(cfg), "--out", str(b), "--import-decisions", str(csv_path), "-q"]) == 0
    assert f"decisions from {csv_path}: 0 applied, 2 already there, 0 skipped" in capsys.readouterr().out


def test_a_bad_decisions_file_is_one_line_before_anything_runs(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets)
    bad = tmp_path / "d.json"
    bad.write_text('{"format": "other"}')
    assert main(["run", str(cfg), "--out", str(tmp_path / "r"), "--import-decisions", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a roboart decisions file" in err[0]
    assert not (tmp_path / "r").exists()

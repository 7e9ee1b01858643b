"""`roboart run` / `roboart rescore` end to end on a tiny config, and the run config's validation."""
import json
import re
from pathlib import Path

import pytest

from pipeline_doubles import make_sets, register_doubles, write_config
from roboart.cli import main
from roboart.core.config import ConfigError, RunConfig
from roboart.core.runstore import RunStore

register_doubles()  # the doubles are registered by name, as a user's plugin would be

EXAMPLE = Path(__file__).resolve().parents[2] / "core" / "data" / "example_run.toml"


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets"))


def test_roboart_run_end_to_end(tmp_path, sets, capsys, monkeypatch):
    cfg = write_config(tmp_path, sets)
    out = tmp_path / "runs" / "tiny"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert str(out / "predictions.json") in printed and str(out / "report.md") in printed
    pred = json.loads((out / "predictions.json").read_text())["policies"]["toy"]
    assert set(pred) >= {"tau", "r_nom", "k", "n_val", "factors", "ranking"}
    for f in pred["factors"].values():
        assert set(f) >= {"n", "anomaly_rate", "predicted_success", "ci_low", "ci_high"}
    assert "# roboart run report" in (out / "report.md").read_text()
    # every edit's fate per factor and camera, in the summary and in report.md
    assert re.search(r"^edits mat_blue/overhead: \d+ kept, \d+ rejected by the critic, 0 edit failed", printed, re.M)
    assert "### Every edit's fate" in (out / "report.md").read_text()
    assert RunStore.open(out).config["scoring"]["k"] == 3
    # the audit recording is written, and the summary's last line says where (strict: a missing
    # audit.rrd fails here, which is how a rerun-sdk API change was caught)
    assert (out / "audit.rrd").is_file() and (out / "audit.rrd").stat().st_size > 0
    assert printed.strip().splitlines()[-1] == f"audit:       {out / 'audit.rrd'}"
    import rerun as rr  # the CLI (a front end) passed roboart.layouts' blueprint into core's writer

    assert rr.chunk.RrdReader(out / "audit.rrd").blueprints()

    # default run dir: runs/<config stem>, relative to the working directory; one factor only
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(cfg), "--factor", "mat_blue", "-q"]) == 0
    pred = json.loads((tmp_path / "runs" / "run" / "predictions.json").read_text())["policies"]["toy"]
    assert list(pred["factors"]) == ["mat_blue"]

    # rescore from the stored embeddings
    capsys.readouterr()
    assert main(["rescore", str(out), "--r-nom", "0.5", "--k", "2", "-q"]) == 0
    pred = json.loads((out / "predictions.json").read_text())["policies"]["toy"]
    assert pred["r_nom"] == 0.5 and pred["k"] == 2
    assert "tau" in capsys.readouterr().out


def test_a_missing_audit_is_the_summarys_last_line_even_when_quiet(tmp_path, sets, capsys, monkeypatch):
    from roboart.core import audit

    def broken(store, path, candidates="all", blueprint=None):
        raise TypeError("TimePanel.__init__() got an unexpected keyword argument 'expanded'")

    monkeypatch.setattr(audit, "write_run_recording", broken)
    cfg = write_config(tmp_path, sets)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0  # predictions and report are saved
    assert (out / "predictions.json").is_file() and not (out / "audit.rrd").exists()
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("audit:       NOT WRITTEN, the audit recording could not be written: TypeError: ")
    assert "'expanded'" in last and "rerun-sdk" in last  # why, and which rerun-sdk

    # rescore re-writes the audit too, and says so the same way
    assert main(["rescore", str(out), "--r-nom", "0.6", "-q"]) == 0
    assert "NOT WRITTEN" in capsys.readouterr().out.strip().splitlines()[-1]


def test_user_errors_are_one_line_exit_2(tmp_path, sets, capsys):
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "config file not found" in capsys.readouterr().err
    cfg = write_config(tmp_path, sets)
    cfg.write_text(cfg.read_text().replace("k = 3", "k = 0"))
    assert main(["run", str(cfg), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "config field 'scoring.k' must be >= 1" in err
    cfg = write_config(tmp_path, sets)
    assert main(["run", str(cfg), "--factor", "nope", "-q", "--out", str(tmp_path / "r")]) == 2
    assert "unknown factor 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # checked before the run directory is made
    assert main(["rescore", str(tmp_path / "nowhere"), "--r-nom", "0.5"]) == 2
    assert "not a run directory" in capsys.readouterr().err
    RunStore.open(tmp_path / "r").save_config(RunConfig.load(cfg).to_json())
    assert main(["rescore", str(tmp_path / "r"), "--r-nom", "1.5"]) == 2
    assert "(0, 1)" in capsys.readouterr().err


# --- the run config ---------------------------------------------------------------------------
def _base(tmp_path):
    for d in ("nom", "val"):
        (tmp_path / d).mkdir(exist_ok=True)
    return {"observations": {"nominal": "nom", "val": "val"},
            "policies": [{"name": "p", "embedder": "policy", "params": {"path": "ckpt", "device": "cpu"}}],
            "scoring": {"r_nom": 0.6}}


def _load(tmp_path, data):
    """Write ``data`` as a TOML file (built from a dict for readability) and load it."""

    def toml(d, prefix=""):
        lines, tables = [], []
        for k, v in d.items():
            if isinstance(v, dict):
                tables.append((k, v))
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    tables.append((f"[{k}]", item))
            else:
                lines.append(f"{k} = {json.dumps(v)}")
        for k, v in tables:
            name = f"{prefix}{k}" if not k.startswith("[") else f"[{prefix}{k[1:-1]}]"
            inline = {kk: vv for kk, vv in v.items() if isinstance(vv, dict)}
            rest = {kk: vv for kk, vv in v.items() if not isinstance(vv, dict)}
            lines.append(f"[{name}]")
            lines += [f"{kk} = {json.dumps(vv)}" for kk, vv in rest.items()]
            lines += [f"{kk} = {{ {', '.join(f'{a} = {json.dumps(b)}' for a, b in vv.items())} }}"
                      for kk, vv in inline.items()]
        return "\n".join(lines) + "\n"

    path = tmp_path / "cfg.toml"
    path.write_text(toml(data))
    return RunConfig.load(path)


def test_config_defaults_and_paths_relative_to_the_file(tmp_path):
    cfg = _load(tmp_path, _base(tmp_path))
    assert cfg.observations.nominal == (tmp_path / "nom").resolve()
    assert cfg.observations.edit_dir == cfg.observations.val  # the paper edits S_val
    assert cfg.policies[0].params["path"] == str((tmp_path / "ckpt").resolve())  # path-like params resolved
    assert cfg.policies[0].params["device"] == "cpu"
    assert (cfg.edit.n_candidates, cfg.edit.n_per_factor, cfg.edit.seed) == (4, 100, 0)
    assert (cfg.scoring.score, cfg.scoring.k, cfg.scoring.threshold) == ("knn-cosine", 5, "conformal")
    assert (cfg.editor.name, cfg.critic.name) == ("procedural", "heuristic")
    assert cfg.factors.library is None and cfg.factors.names is None
    assert RunConfig.from_json(cfg.to_json()).to_json() == cfg.to_json()


@pytest.mark.parametrize("change, field", [
    (lambda d: d["scoring"].update(k=0), "config field 'scoring.k' must be >= 1"),
    (lambda d: d["scoring"].update(k="5"), "config field 'scoring.k' must be an integer"),
    (lambda d: d["scoring"].update(r_nom=1.0), "config field 'scoring.r_nom' must be a number in (0, 1)"),
    (lambda d: d["scoring"].update(score="knn-manhattan"), "config field 'scoring.score' must be one of"),
    (lambda d: d["scoring"].update(threshold="magic"), "config field 'scoring.threshold'"),
    (lambda d: d["scoring"].update(n_nom=0), "config field 'scoring.n_nom' must be >= 1"),
    (lambda d: d["scoring"].update(kk=3), "config field 'scoring.kk' is not a known field"),
    (lambda d: d.update(edit={"n_candidates": 0}), "config field 'edit.n_candidates' must be >= 1"),
    (lambda d: d.update(edit={"n_per_factor": -1}), "config field 'edit.n_per_factor' must be >= 1"),
    (lambda d: d.update(edit={"seed": 1.5}), "config field 'edit.seed' must be an integer"),
    (lambda d: d["observations"].pop("val"), "config field 'observations.val' is required"),
    (lambda d: d["observations"].update(nominal="nowhere"), "config field 'observations.nominal': directory not found"),
    (lambda d: d.pop("policies"), "config field 'policies' is required"),
    (lambda d: d["policies"][0].pop("embedder"), "config field 'policies[0].embedder' is required"),
    (lambda d: d["policies"].append(dict(d["policies"][0])), "config field 'policies[1].name': duplicate"),
    (lambda d: d["policies"][0].update(r_nom=0), "config field 'policies[0].r_nom' must be a number in (0, 1)"),
    (lambda d: d["scoring"].pop("r_nom"), "config field 'scoring.r_nom' is required"),
    (lambda d: d.update(factors={"names": []}), "config field 'factors.names' must be a non-empty list"),
    (lambda d: d.update(factors={"library": "lib.toml"}), "config field 'factors.library': file not found"),
    (lambda d: d.update(truth={"other": "t.json"}), "config field 'truth.other' names no policy"),
    (lambda d: d.update(editor={"name": ""}), "config field 'editor.name' must be a non-empty string"),
    (lambda d: d.update(colour="red"), "config field 'colour' is not a known field"),
    (lambda d: d.update(critic={"name": "gemini", "params": {"api_key": "sk-123"}}),
     "config field 'critic.params.api_key': secrets never go in a config"),
])
def test_config_errors_name_the_field(tmp_path, change, field):
    data = _base(tmp_path)
    change(data)
    with pytest.raises(ConfigError) as e:
        _load(tmp_path, data)
    assert field in str(e.value) and "cfg.toml" in str(e.value)


def test_r_nom_may_come_from_the_truth_file(tmp_path):
    data = _base(tmp_path)
    data["scoring"].pop("r_nom")
    (tmp_path / "t.json").write_text("{}")
    data["truth"] = {"p": "t.json"}
    cfg = _load(tmp_path, data)
    assert cfg.truth["p"] == (tmp_path / "t.json").resolve() and cfg.scoring.r_nom is None


def test_example_config_documents_every_field():
    cfg = RunConfig.load(EXAMPLE, check_paths=False)
    assert [p.name for p in cfg.policies] == ["hybrid", "diffusion"]
    assert cfg.observations.nominal.parts[-3:] == ("sample_data", "observations", "nominal")
    assert cfg.policies[0].params["path"].endswith("sample_data/policies/hybrid")
    text = EXAMPLE.read_text()
    for name in ("nominal", "val", "edit", "library", "names", "n_candidates", "n_per_factor", "seed",
                 "embedder", "score", "k", "n_nom", "r_nom", "threshold", "[truth]", "[editor]", "[critic]"):
        assert name in text

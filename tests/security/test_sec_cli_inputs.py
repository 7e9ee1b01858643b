"""Probe: careless or hostile inputs to `roboart run`, `predict` and
`rescore` give one line on stderr and exit status 2, never a traceback; name checks come before
the run directory exists; an undefined Spearman rho is printed as such, not a crash."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))  # the pipeline doubles
from pipeline_doubles import make_sets, register_doubles, write_config  # noqa: E402

from roboart.cli import main  # noqa: E402
from sec_cli_helpers import one_line_error, sets  # noqa: E402,F401  (sets: a fixture)

register_doubles()
HYBRID = Path(__file__).resolve().parents[2] / "sample_data" / "policies" / "hybrid"
SECRET = "sk-tëst-do-not-print"


def _policy(params: str, embedder: str = "policy") -> str:
    return f'[[policies]]\nname = "toy"\nembedder = "{embedder}"\nparams = {{ {params} }}\n'


def _replace(old, new):
    return lambda text: text.replace(old, new, 1)


def _broken_val_set(tmp, sets):
    """A copy of S_val whose index names an image file that is not there."""
    val = tmp / "val_missing"
    shutil.copytree(sets["val"], val)
    first = json.loads((val / "observations.jsonl").read_text().splitlines()[0])
    (val / first["images"]["wrist"]).unlink()
    return val


def _absurd_checkpoint(tmp):
    ck = tmp / "ckpt"
    shutil.copytree(HYBRID, ck)
    meta = json.loads((ck / "config.json").read_text())
    meta["config"]["d_model"] = 10 ** 9
    (ck / "config.json").write_text(json.dumps(meta))
    return ck


# (id, how the tiny config changes, what the line must say, checked before the run dir exists)
RUN_CASES = [
    ("editor-param", _replace('name = "fake-editor"', 'name = "fake-editor"\nparams = { bogus = 1 }'),
     "config field 'editor.params.bogus'", True),
    ("critic-param", _replace('name = "fake-critic"', 'name = "fake-critic"\nparams = { bogus = 1 }'),
     "config field 'critic.params.bogus'", True),
    ("policy-param", _replace("params = { batch_size = 5 }", "params = { batch_size = 5, bogus = 1 }"),
     "config field 'policies[0].params.bogus'", True),
    ("unknown-editor", _replace('name = "fake-editor"', 'name = "nope"'), "config field 'editor.name'", True),
    ("unknown-critic", _replace('name = "fake-critic"', 'name = "nope"'), "config field 'critic.name'", True),
    ("unknown-embedder", _replace('embedder = "fake-embedder"', 'embedder = "nope"'),
     "config field 'policies[0].embedder'", True),
    ("unknown-factor", _replace('library = "library.toml"', 'library = "library.toml"\nnames = ["nope"]'),
     "config field 'factors.names'", True),
    ("k-above-s-nom", _replace("k = 3", "k = 50"), "config field 'scoring.k'", True),
    ("n-nom-above-s-nom", _replace("k = 3", "k = 3\nn_nom = 500"), "config field 'scoring.n_nom'", True),
    ("batch-size-0", lambda t: t.replace(_policy("batch_size = 5", "fake-embedder"),
                                         _policy(f'path = "{HYBRID}", batch_size = 0')), "batch_size", False),
    ("device-tpu9", lambda t: t.replace(_policy("batch_size = 5", "fake-embedder"),
                                        _policy(f'path = "{HYBRID}", device = "tpu9"')), "'tpu9'", False),
]


@pytest.mark.parametrize("change, needle, before_dir", [c[1:] for c in RUN_CASES], ids=[c[0] for c in RUN_CASES])
def test_run_config_errors_are_one_line(tmp_path, sets, capsys, change, needle, before_dir):
    cfg = write_config(tmp_path, sets, n_per_factor=2)
    cfg.write_text(change(cfg.read_text()))
    out = tmp_path / "run"
    assert needle in one_line_error(capsys, ["run", cfg, "--out", out, "-q"])
    if before_dir:
        assert not out.exists()  # nothing was created, copied or paid for


def test_non_utf8_config_is_one_line(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets)
    cfg.write_bytes(b"# r\xe9glage\n" + cfg.read_bytes())  # Latin-1 text
    assert "not UTF-8" in one_line_error(capsys, ["run", cfg, "--out", tmp_path / "run"])


def test_missing_image_file_is_one_line(tmp_path, sets, capsys):
    val = _broken_val_set(tmp_path, sets)
    cfg = write_config(tmp_path, {"nominal": sets["nominal"], "val": val})
    assert "image file is missing" in one_line_error(capsys, ["run", cfg, "--out", tmp_path / "run", "-q"])


def test_absurd_checkpoint_is_refused_before_allocating(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets, n_per_factor=1,
                       policies=_policy(f'path = "{_absurd_checkpoint(tmp_path)}", device = "cpu"'))
    assert "'d_model'" in one_line_error(capsys, ["run", cfg, "--out", tmp_path / "run", "-q"])


def test_non_ascii_api_key_is_one_line_and_never_printed(tmp_path, sets, capsys, monkeypatch):
    pytest.importorskip("httpx")
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    cfg = write_config(tmp_path, sets, n_per_factor=1)
    cfg.write_text(cfg.read_text().replace('name = "fake-editor"',
                                           'name = "openai"\nparams = { base_url = "http://127.0.0.1:9" }'))
    line = one_line_error(capsys, ["run", cfg, "--out", tmp_path / "run", "-q"])
    assert "OPENAI_API_KEY" in line and "tëst" not in line and "do-not-print" not in line


@pytest.mark.parametrize("where", ["file", "proc"])
def test_run_out_that_cannot_be_a_directory_is_one_line(tmp_path, sets, capsys, where):
    cfg = write_config(tmp_path, sets)
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "run" if where == "file" else Path("/proc/roboart-probe/run")
    assert str(out) in one_line_error(capsys, ["run", cfg, "--out", out, "-q"])


# --- roboart predict --out --------------------------------------------------------------------
@pytest.fixture()
def npy(tmp_path):
    rng = np.random.default_rng(0)
    paths = {}
    for name, rows in (("nom", 40), ("val", 20), ("f", 10)):
        paths[name] = tmp_path / f"{name}.npy"
        np.save(paths[name], rng.standard_normal((rows, 6)).astype(np.float32))
    return paths


@pytest.mark.parametrize("where", ["directory", "under-a-file", "proc"])
def test_predict_out_errors_are_one_line_and_leave_no_tmp(tmp_path, npy, capsys, where):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    out = {"directory": tmp_path / "adir", "under-a-file": tmp_path / "afile" / "p.json",
           "proc": Path("/proc/roboart-probe.json")}[where]
    argv = ["predict", "--nominal", npy["nom"], "--val", npy["val"], "--factor", f"f={npy['f']}",
            "--r-nom", "0.7", "--k", "3", "--out", out, "-q"]
    assert "--out" in one_line_error(capsys, argv)
    assert not out.with_name(out.name + ".tmp").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile", "f.npy", "nom.npy", "val.npy"]


# --- item 4: an undefined Spearman rho ------------------------------------------------------
def _with_truth(tmp_path, sets, **kw):
    truth = {"nominal": {"success_rate": 0.8, "trials": 50},
             "factors": {"light_red": {"success_rate": 0.6, "trials": 20},
                         "mat_blue": {"success_rate": 0.3, "trials": 20}}}
    (tmp_path / "truth.json").write_text(json.dumps(truth))
    return write_config(tmp_path, sets, extra='[truth]\ntoy = "truth.json"\n', **kw)


def _ok(capsys, argv) -> str:
    try:
        rc = main([str(a) for a in argv])
    except BaseException as exc:  # noqa: BLE001
        pytest.fail(f"traceback: {type(exc).__name__}: {exc}")
    out = capsys.readouterr()
    assert rc == 0 and "Traceback" not in out.err, out.err
    return out.out


def test_rescore_with_infinite_tau_prints_undefined_rho(tmp_path, sets, capsys):
    out = tmp_path / "run"
    _ok(capsys, ["run", _with_truth(tmp_path, sets), "--out", out, "-q"])
    printed = _ok(capsys, ["rescore", out, "--r-nom", "0.99", "-q"])  # 12 val scores: tau = +inf
    assert "tau = inf" in printed and "Spearman rho = undefined" in printed


def test_run_with_one_edit_per_factor_exits_0(tmp_path, sets, capsys):
    printed = _ok(capsys, ["run", _with_truth(tmp_path, sets, n_per_factor=1), "--out", tmp_path / "run", "-q"])
    assert "Spearman rho = " in printed

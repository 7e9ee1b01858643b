"""`roboart dashboard` and `roboart audit`: arguments, safe defaults, and clear errors."""
from __future__ import annotations

import subprocess
import sys

import pytest


from roboart.cli import build_parser, main


def test_dashboard_defaults_bind_localhost():
    args = build_parser().parse_args(["dashboard"])
    assert args.host == "127.0.0.1" and args.port == 8080 and args.run_dir is None
    args = build_parser().parse_args(["dashboard", "runs/x", "--host", "0.0.0.0", "--port", "9000"])
    assert (args.run_dir, args.host, args.port) == ("runs/x", "0.0.0.0", 9000)
    a = build_parser().parse_args(["audit", "runs/x", "--web"])
    assert a.web and a.host == "127.0.0.1" and a.port == 9090


def test_missing_or_bad_run_dir_is_one_clear_line(tmp_path, capsys):
    assert main(["dashboard", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such run directory" in err[0]
    (tmp_path / "empty").mkdir()
    assert main(["audit", str(tmp_path / "empty")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    assert not (tmp_path / "empty" / "run.sqlite").exists()  # nothing created by a typo


def test_sample_without_sample_data_opens_with_a_message(tmp_path, monkeypatch):
    from roboart.cli.commands import dashboard as cmd

    monkeypatch.setenv("ROBOART_SAMPLE_DATA", str(tmp_path / "no-sample-data"))
    monkeypatch.setenv("ROBOART_SAMPLE_RUN", str(tmp_path / "sample-run"))
    model = cmd.open_sample()
    assert "not there yet" in model.message
    assert model.policies == {} and model.threshold is None
    assert model.store.root == (tmp_path / "sample-run").resolve()
    assert "light_red" in model.library_names()  # the library is still there to look at


def test_audit_writes_recording_then_opens_viewer(synthetic_run, monkeypatch):
    from roboart.cli.commands import dashboard as cmd

    calls = []

    class FakeViewer:  # stands in for the Rerun viewer process
        pid = None

        def __init__(self, c, **kw):
            calls.append(c)

        def wait(self, timeout=None):
            return 0

        def poll(self):
            return 0

    monkeypatch.setattr(cmd.subprocess, "Popen", FakeViewer)
    path = synthetic_run.root / "audit.rrd"
    assert not path.exists()
    assert main(["audit", str(synthetic_run.root), "--web", "--quiet"]) == 0
    assert path.is_file() and path.stat().st_size > 0
    [c] = calls
    assert c[:3] == [sys.executable, "-m", "rerun"] and c[3] == str(path)
    # --serve-web hosts the page and prints nothing to open; --web-viewer would start a browser here
    assert c[c.index("--bind") + 1] == "127.0.0.1" and "--serve-web" in c and "--web-viewer" not in c

    # the native viewer also hosts a gRPC server: it binds 127.0.0.1 too (Rerun's default is 0.0.0.0)
    monkeypatch.setenv("DISPLAY", ":0")
    assert main(["audit", str(synthetic_run.root), "--quiet"]) == 0
    native = calls[-1]
    assert "--serve-web" not in native and native[native.index("--bind") + 1] == "127.0.0.1"
    assert native[native.index("--port") + 1] == "9876"


def test_audit_without_a_display_says_so_in_one_line(synthetic_run, monkeypatch, capsys):
    from roboart.cli.commands import dashboard as cmd

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(cmd.sys, "platform", "linux")
    monkeypatch.setattr(cmd.subprocess, "Popen", lambda *a, **k: pytest.fail("no viewer may start"))
    assert main(["audit", str(synthetic_run.root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display" in err and "--web" in err


def test_audit_that_cannot_be_written_is_one_line_not_a_traceback(synthetic_run, monkeypatch, capsys):
    from roboart.core import audit
    from roboart.cli.commands import dashboard as cmd

    def broken(store, path, candidates="all", blueprint=None):
        raise TypeError("TimePanel.__init__() got an unexpected keyword argument 'expanded'")

    monkeypatch.setattr(audit, "write_run_recording", broken)
    monkeypatch.setattr(cmd.subprocess, "Popen", lambda *a, **k: pytest.fail("no viewer may start"))
    assert main(["audit", str(synthetic_run.root), "--web", "--rewrite"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "cannot write the audit recording" in err and "'expanded'" in err


def test_help_is_fast_and_imports_nothing_heavy():
    code = ("import sys; from roboart.cli import build_parser; build_parser(); "
            "print([m for m in ('viser', 'rerun', 'torch', 'matplotlib') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "viser" not in out and "rerun" not in out and "matplotlib" not in out


def test_sample_r_nom_comes_from_a_top_level_nominal_truth_entry(tmp_path):
    import json

    from roboart.core.config import RunConfig
    from roboart.core.run import Run
    from roboart.core.runstore import RunStore

    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"policy": "p", "nominal": {"success_rate": 0.62, "trials": 100},
                                 "factors": {"laptop": {"success_rate": 0.5, "trials": 50}}}))
    (tmp_path / "n").mkdir()
    cfg = RunConfig.from_dict({"observations": {"nominal": str(tmp_path / "n"), "val": str(tmp_path / "n")},
                               "policies": [{"name": "p", "embedder": "x"}], "truth": {"p": str(truth)}})
    r_nom, source = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True).resolve_r_nom("p")
    assert r_nom == 0.62 and "truth" in source

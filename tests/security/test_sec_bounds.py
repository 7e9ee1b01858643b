"""Probe (issue 23, F7 and F9): bounds on every input and one line for every error a user can cause.

Each case failed on the code before core/schema: a pace of 1e-300 requests a minute passed, a
negative timeout raised deep in httpx, ``?key=`` in a base_url was stored verbatim, a colour
``[nan, 0, 0]`` was a ValueError, a search space with ``intensity_factor = 1.0000000000000002``
hung, translator replies and factors of thousands of ops ran for minutes, ``n_candidates =
10**6`` was accepted, a deeply nested API reply was a RecursionError, a full disk was a
traceback, and a broken plugin made ``roboart --help`` one.
"""
import json
import sqlite3
import subprocess
import sys
import textwrap
import time
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))  # the pipeline doubles
from pipeline_doubles import register_doubles, write_config  # noqa: E402

from roboart.cli import main  # noqa: E402
from roboart.core.config import ConfigError, RunConfig  # noqa: E402
from roboart.core.factors import FactorError, FactorLibrary  # noqa: E402
from roboart.core.programs.translate import PromptError, parse_reply  # noqa: E402
from sec_cli_helpers import one_line_error, sets  # noqa: E402,F401  (sets: a fixture)

register_doubles()
SECRET = "abcdef0123456789secret"


def test_a_pace_of_1e_300_requests_a_minute_is_refused(tmp_path, sets):
    cfg = write_config(tmp_path, sets, editor='name = "fake-editor"\nrequests_per_minute = 1e-300')
    with pytest.raises(ConfigError) as exc:
        RunConfig.load(cfg)
    assert "'editor.requests_per_minute' must be a number in [0.001, 1000000.0], got 1e-300" in str(exc.value)
    assert "\n" not in str(exc.value)


def test_n_candidates_of_a_million_is_refused(tmp_path, sets):
    """Checked on the loaded config: the old code went on to ask for 10**6 edits per input."""
    cfg = write_config(tmp_path, sets)
    cfg.write_text(cfg.read_text().replace("n_candidates = 3", "n_candidates = 1000000"))
    with pytest.raises(ConfigError, match=r"config field 'edit.n_candidates' must be <= 64, got 1000000$"):
        RunConfig.load(cfg)


def test_a_base_url_with_a_key_in_its_query_is_refused_and_not_echoed(tmp_path, sets):
    cfg = write_config(tmp_path, sets, editor=f'name = "fake-editor"\n'
                                              f'params = {{ base_url = "https://api.example.com/v1?key={SECRET}" }}')
    with pytest.raises(ConfigError) as exc:
        RunConfig.load(cfg)
    line = str(exc.value)
    assert "'editor.params.base_url'" in line and "?key=" in line and SECRET not in line and "\n" not in line


def test_the_http_client_refuses_a_negative_timeout_and_a_query_key():
    from roboart.core.editors.remote import RemoteClient
    from roboart.core.registry import BackendError
    with pytest.raises(BackendError, match=r"setting 'timeout' must be a number in \[0.001, 86400.0\], got -1"):
        RemoteClient("https://api.example.com/v1", timeout=-1)
    with pytest.raises(BackendError, match=r"must not carry credentials") as exc:
        RemoteClient(f"https://api.example.com/v1?api_key={SECRET}")
    assert SECRET not in str(exc.value)


def test_a_nested_api_reply_is_a_remote_error_not_a_recursion_error():
    import httpx

    from roboart.core.editors.remote import RemoteClient, RemoteError
    client = RemoteClient("https://api.example.com/v1", max_retries=0)
    body = "[" * 100_000 + "]" * 100_000
    client._client = httpx.Client(transport=httpx.MockTransport(lambda req: httpx.Response(200, text=body)))
    with pytest.raises(RemoteError, match="invalid JSON"):
        client.post("chat/completions", json_body={})


LIB = """cameras = ["overhead", "wrist"]
[[factor]]
name = "f"
"""


@pytest.mark.parametrize("ops, needle", [
    ('[{ op = "relight", color = [nan, 0, 0] }]', "op #0: field 'color[0]' must be a finite number, got nan"),
    ("[" + ", ".join(['{ op = "relight", intensity = 0.5 }'] * 5000) + "]",
     "field 'ops' must be a list with length <= 16, got 5000 items"),
    ("[" + ", ".join(['{ op = "add_object", target_object = "cup", count = 8 }'] * 4) + "]",
     "adds 32 objects and people; at most 24"),
])
def test_a_library_factor_is_bounded(tmp_path, ops, needle):
    p = tmp_path / "lib.toml"
    p.write_text(LIB + f"ops = {ops}\n")
    t0 = time.perf_counter()
    with pytest.raises(FactorError) as exc:
        FactorLibrary.load(p)
    assert needle in str(exc.value) and "\n" not in str(exc.value) and str(p) in str(exc.value)
    assert time.perf_counter() - t0 < 10


@pytest.mark.parametrize("ops, needle", [
    ([{"op": "relight", "intensity": 0.5}] * 100_000, "3700009 characters; at most 1048576 are read"),
    ([{"op": "relight", "intensity": 0.5}] * 20_000, "at most 16 ops, got 20000"),
    ([{"op": "add_object", "target_object": "cup", "count": 8}] * 2000, "at most 16 ops, got 2000"),
    ([{"op": "add_object", "target_object": "x" * 1_000_000}], "longer than 20000 characters"),
])
def test_a_translator_reply_is_bounded(ops, needle):
    t0 = time.perf_counter()
    with pytest.raises(PromptError) as exc:
        parse_reply(json.dumps({"ops": ops}))
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    assert time.perf_counter() - t0 < 10


def test_a_translator_reply_nested_too_deep_is_one_line():
    with pytest.raises(PromptError, match="not valid JSON"):
        parse_reply('{"ops": ' + "[" * 100_000 + "]" * 100_000 + "}")


def test_a_space_whose_factor_is_almost_one_is_refused_at_once(tmp_path):
    """Loaded and drawn from in a child process: on the old code it never returned."""
    space = tmp_path / "space.toml"
    space.write_text("intensity_factor = 1.0000000000000002\nkinds = [\"relight\"]\nrandom_max_ops = 1\n")
    code = textwrap.dedent(f"""
        import numpy as np
        from roboart.core.search.space import ProgramSpace, SearchError
        try:
            s = ProgramSpace.load({str(space)!r})
            for i in range(20):
                s.random_program(np.random.default_rng(i))
        except SearchError as exc:
            print(exc)
            raise SystemExit(2)
    """)
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("the program space hung")
    assert out.returncode == 2 and "'intensity_factor' must differ from 1 by at least 1%" in out.stdout, out


@pytest.mark.parametrize("exc", [OSError(28, "No space left on device", "/runs/x/blobs/ab.tmp"),
                                 sqlite3.OperationalError("database or disk is full"),
                                 ValueError("cannot convert float NaN to integer"),
                                 UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"),
                                 RecursionError("maximum recursion depth exceeded")])
def test_the_last_resort_handler_prints_one_line(capsys, monkeypatch, exc):
    import roboart.cli.commands.predict as predict

    def boom(args):
        raise exc
    monkeypatch.setattr(predict, "cmd_predict", boom)
    argv = ["predict", "--nominal", "n.npy", "--val", "v.npy", "--r-nom", "0.5", "--k", "1", "--out", "p.json"]
    line = one_line_error(capsys, argv)
    assert type(exc).__name__ in line
    with pytest.raises(type(exc)):  # --debug: the traceback, for a developer
        main(["--debug", *argv])


def test_a_broken_plugin_does_not_break_help(capsys, monkeypatch):
    import importlib.metadata as md
    broken = EntryPoint("broken", "roboart_no_such_plugin_module:commands", "roboart.commands")
    real = md.entry_points
    monkeypatch.setattr(md, "entry_points",
                        lambda **kw: [broken] if kw.get("group") == "roboart.commands" else real(**kw))
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    err = capsys.readouterr()
    assert exit_.value.code == 0 and "usage: roboart" in err.out
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and "plugin command 'broken'" in lines[0] and "Traceback" not in err.err

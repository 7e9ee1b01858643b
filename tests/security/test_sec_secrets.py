"""Probe: known secrets never reach a run store or the terminal; no credentials in URLs.

A fake critic API on 127.0.0.1 echoes the key into its answers; the whole run directory (run.sqlite
and its WAL, config.json, report.md, predictions.json) is then scanned byte by byte for it.
"""
import json
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "core"))
from http_fakes import FakeServer, json_reply, scene  # noqa: E402
from pipeline_doubles import FakeEditor, FakeEmbedder, make_sets, register_doubles, write_config  # noqa: E402

from roboart import cli  # noqa: E402
from roboart.core.config import ConfigError, RunConfig  # noqa: E402
from roboart.core.critics import CRITICS  # noqa: E402
from roboart.core.run import Run  # noqa: E402
from roboart.core.runstore import RunStore  # noqa: E402
from roboart.core.secrets import MASK, redact, register  # noqa: E402

KEY = "sk-probe-ECHOED-7771234567"
FAST = {"backoff": 0.01, "max_retries": 1}

register_doubles()


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    monkeypatch.setenv("ROBOART_PROBE_KEY", KEY)
    monkeypatch.setenv("GEMINI_API_KEY", KEY)
    monkeypatch.setenv("OPENAI_API_KEY", KEY)


def _chat(text):
    return json_reply({"choices": [{"message": {"role": "assistant", "content": text}}]})


def _echoing_critic():
    """Every other answer accepts (its reasoning quotes the key), the rest are malformed (the failure does)."""
    calls = []

    def reply(req):
        calls.append(req)
        if len(calls) % 2:
            return _chat(f"Your key {KEY} works. Image 1 shows it. Answer: True, index 1")
        return _chat(f"I like turtles and {KEY}.")
    return reply


def _files_hold(root: Path, secret: str) -> list[str]:
    return [str(p) for p in root.rglob("*") if p.is_file() and secret.encode() in p.read_bytes()]


def test_a_key_echoed_by_the_critic_never_reaches_the_run(tmp_path):
    sets = make_sets(tmp_path / "sets", n_nom=12, n_val=6)
    config = RunConfig.load(write_config(tmp_path, sets, n_per_factor=2))
    run = tmp_path / "run"
    with FakeServer([_echoing_critic()]) as srv:
        critic = CRITICS.create("openai-compatible", base_url=srv.url + "/v1", api_key_env="ROBOART_PROBE_KEY", **FAST)
        store = RunStore.open(run)
        Run(config, store, quiet=True, editor=FakeEditor(), critic=critic,
                 embedders={"toy": FakeEmbedder(batch_size=5)}, audit=False).run()
    assert srv.requests and srv.requests[0]["headers"]["Authorization"] == f"Bearer {KEY}"
    reasons = [r["reasoning"] for r in store._query("SELECT reasoning FROM decisions")]
    store.close()
    assert reasons and all(MASK in r for r in reasons)
    assert _files_hold(run, KEY) == []
    assert (run / "config.json").is_file() and (run / "run.sqlite").is_file()


def test_a_key_in_an_error_is_not_printed(tmp_path, capsys):
    image = tmp_path / "in.png"
    from PIL import Image
    Image.fromarray(scene()[0]).save(image)
    reply = json_reply({"candidates": [{"content": {"parts": [{"text": f"cannot edit; your key is {KEY}"}]}}]})
    with FakeServer([reply]) as srv:
        rc = cli.main(["edit", "--image", str(image), "--factor", "mat_blue", "--n", "1", "--editor", "gemini",
                       "--editor-opt", f"base_url={srv.url}", "--editor-opt", "max_retries=0",
                       "--critic", "none", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "has no image" in err and MASK in err and KEY not in err


def test_a_base_url_with_userinfo_is_refused_at_config_validation(tmp_path):
    sets = make_sets(tmp_path / "sets", n_nom=6, n_val=3)
    path = write_config(tmp_path, sets)
    text = path.read_text().replace('[critic]\nname = "fake-critic"',
                                    '[critic]\nname = "openai-compatible"\n'
                                    'params = { base_url = "https://probe:hunter2-PASSWORD@api.example.com/v1" }')
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        RunConfig.load(path)
    msg = str(info.value)
    assert "'critic.params.base_url'" in msg and "credentials" in msg and "\n" not in msg
    assert "hunter2" not in msg


def test_the_cli_refuses_userinfo_in_one_line_and_writes_nothing(tmp_path, capsys):
    sets = make_sets(tmp_path / "sets", n_nom=6, n_val=3)
    path = write_config(tmp_path, sets)
    path.write_text(path.read_text().replace('[editor]\nname = "fake-editor"',
                                             '[editor]\nname = "openai"\n'
                                             'params = { base_url = "http://u:hunter2-PASSWORD@127.0.0.1:9/v1" }'))
    rc = cli.main(["run", str(path), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "'editor.params.base_url'" in err
    assert "hunter2" not in err
    assert _files_hold(tmp_path, "hunter2") == [str(path)]  # only the user's own config file holds it


def test_redact_masks_registered_secrets_and_their_json_spelling():
    register('probe"quoted\\secret-123')
    assert redact('x probe"quoted\\secret-123 y') == f"x {MASK} y"
    assert redact(json.dumps({"a": 'probe"quoted\\secret-123'})) == json.dumps({"a": MASK})
    register("short")  # placeholders of local servers are no credentials: masking them would mangle text
    assert redact("a short text") == "a short text"

"""HTTP critics against a local server speaking their wire format: retries, timeouts, bad replies, no key leaks."""
import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import FakeServer, json_reply, scene  # noqa: E402

from roboart.core.critics import CRITICS  # noqa: E402
from roboart.core.registry import BackendError  # noqa: E402

KEY = "sk-test-SECRET-0123456789"
FAST = {"backoff": 0.01, "max_retries": 2}


@pytest.fixture
def images():
    img, _ = scene()
    return img, [np.roll(img, k, axis=1) for k in range(1, 5)]


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    monkeypatch.setenv("GEMINI_API_KEY", KEY)


def chat(text):
    return json_reply({"choices": [{"message": {"role": "assistant", "content": text}}]})


def gemini(text):
    return json_reply({"candidates": [{"content": {"parts": [{"text": text}], "role": "model"}}]})


def _no_key(*texts):
    for t in texts:
        assert KEY not in t


def test_openai_compatible_429_then_success_and_wire_format(images, caplog):
    orig, cands = images
    caplog.set_level(logging.DEBUG)
    with FakeServer([json_reply({"error": "slow down"}, 429),
                     chat("Image 2 keeps the scene and has a red light.\nAnswer: True, index 2")]) as srv:
        critic = CRITICS.create("openai-compatible", base_url=srv.url + "/v1", model="tiny-vlm",
                                api_key_env="OPENAI_API_KEY", **FAST)
        d = critic.judge(orig, cands, "Change the lighting to an intense red light")
    assert d.accepted and d.best == 2 and d.source == "critic" and "red light" in d.reasoning
    assert len(srv.requests) == 2 and srv.requests[1]["path"] == "/v1/chat/completions"
    assert srv.requests[1]["headers"]["Authorization"] == f"Bearer {KEY}"
    body = json.loads(srv.requests[1]["body"])
    content = body["messages"][0]["content"]
    kinds = [c["type"] for c in content]
    assert kinds.count("image_url") == 5 and kinds[0] == "text"
    assert content[1]["image_url"]["url"].startswith("data:image/png;base64,")
    text = " ".join(c["text"] for c in content if c["type"] == "text")
    assert "Here is the original image I have:" in text and "Image 3:" in text
    assert '"Change the lighting to an intense red light"' in text and "True or False" in text
    assert "retry 1/2" in caplog.text
    _no_key(caplog.text, d.reasoning, json.dumps(critic.config()), repr(critic))


def test_timeout_is_a_recorded_critic_failure(images, caplog):
    orig, cands = images
    with FakeServer([chat("Answer: True, index 0")], delay=1.0) as srv:
        critic = CRITICS.create("openai-compatible", base_url=srv.url, timeout=0.2, max_retries=1, backoff=0.01)
        d = critic.judge(orig, cands, "x")
    assert not d.accepted and d.best is None and d.source == "critic-failure"
    assert "timed out after 2 attempts" in d.reasoning
    _no_key(caplog.text, d.reasoning)


@pytest.mark.parametrize("reply, why", [
    ((200, {"Content-Type": "application/json"}, b"{not json"), "invalid JSON"),
    (json_reply({"unexpected": True}), "no choices"),
    (chat("I like turtles."), "malformed answer"),
    (chat("Answer: True, index 9"), "out of range"),
    (chat("True, but I cannot say which."), "without the index"),
])
def test_malformed_replies_are_critic_failures_not_crashes(images, reply, why):
    orig, cands = images
    with FakeServer([reply]) as srv:
        d = CRITICS.create("openai-compatible", base_url=srv.url, **FAST).judge(orig, cands, "x")
    assert (d.accepted, d.best, d.source) == (False, None, "critic-failure")
    assert why in d.reasoning


def test_refused_request_raises_one_redacted_line(images, caplog):
    orig, cands = images
    with FakeServer([json_reply({"error": f"invalid api key {KEY}"}, 401)]) as srv:
        critic = CRITICS.create("openai-compatible", base_url=srv.url, api_key_env="OPENAI_API_KEY", **FAST)
        with pytest.raises(BackendError) as info:
            critic.judge(orig, cands, "x")
    msg = str(info.value)
    assert "HTTP 401" in msg and "***" in msg
    _no_key(msg, repr(info.value), caplog.text)
    assert len(srv.requests) == 1  # a 401 is not retried


def test_gemini_wire_format_503_then_success(images, caplog):
    orig, cands = images
    caplog.set_level(logging.DEBUG)
    with FakeServer([json_reply({"error": {"code": 503}}, 503),
                     gemini("All four keep the objects; image 1 has the bluest mat. True. Image 1")]) as srv:
        critic = CRITICS.create("gemini", base_url=srv.url, model="gemini-test", **FAST)
        d = critic.judge(orig, cands, "Change the color of the pink mat to blue")
    assert d.accepted and d.best == 1
    req = srv.requests[-1]
    assert req["path"] == "/v1beta/models/gemini-test:generateContent"
    assert req["headers"]["x-goog-api-key"] == KEY and KEY not in req["path"]
    parts = json.loads(req["body"])["contents"][0]["parts"]
    assert sum("inline_data" in p for p in parts) == 5
    _no_key(caplog.text, d.reasoning, json.dumps(critic.config()), repr(critic))


def test_missing_key_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("GEMINI_API_KEY")
    monkeypatch.delenv("OPENAI_API_KEY")
    with pytest.raises(BackendError, match="set the environment variable GEMINI_API_KEY"):
        CRITICS.create("gemini")
    with pytest.raises(BackendError, match="OPENAI_API_KEY"):
        CRITICS.create("openai-compatible")
    # a local server (vLLM / Ollama) needs no key
    assert CRITICS.create("openai-compatible", base_url="http://127.0.0.1:9/v1").config()["api_key_env"] is None


def test_an_openai_key_is_not_sent_to_another_server(images):
    orig, cands = images
    with FakeServer([chat("Answer: False")]) as srv:
        d = CRITICS.create("openai-compatible", base_url=srv.url).judge(orig, cands, "x")  # OPENAI_API_KEY is set
    assert not d.accepted and d.source == "critic"
    assert "Authorization" not in srv.requests[0]["headers"]


@pytest.mark.parametrize("text, n, expected", [
    ("reasoning...\nAnswer: True, index 3", 4, (True, 3)),
    ("Answer: **False**", 4, (False, None)),
    ('{"accepted": true, "best": 1}', 4, (True, 1)),
    ('{"answer": "False"}', 4, (False, None)),
    ("Image 0 is wrong. Image 2 is good. True. The best image is 2.", 4, (True, 2)),
    ("The answer is True (index: 0)", 4, (True, 0)),
    ("False. None of them changed the light.", 4, (False, None)),
    ("True", 1, (True, 0)),
    ("Image 1 looks true to the prompt, but overall: False", 4, (False, None)),
    ("yes, image 3", 4, (True, 3)),
])
def test_parse_verdict(text, n, expected):
    from roboart.core.critics.vlm import parse_verdict
    assert parse_verdict(text, n) == expected


def test_api_key_never_prints_or_pickles():
    import pickle
    from roboart.core.editors.remote import ApiKey
    k = ApiKey(KEY, "X")
    assert repr(k) == str(k) == "***" and f"{k}" == "***"
    with pytest.raises(TypeError):
        pickle.dumps(k)

"""HTTP editors against a local server speaking their wire format."""
import base64
import io
import json
import logging
import sys
import threading
import time
from pathlib import Path

import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import FakeServer, json_reply, scene  # noqa: E402

from roboart.core.editors import EDITORS  # noqa: E402
from roboart.core.factors import FactorLibrary  # noqa: E402
from roboart.core.editors.remote import RemoteError  # noqa: E402
from roboart.core.registry import BackendError  # noqa: E402

KEY = "AIza-test-SECRET-9876543210"
LIB = FactorLibrary.load()
FAST = {"backoff": 0.01, "max_retries": 2}


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    monkeypatch.setenv("GEMINI_API_KEY", KEY)


def _png_b64(color, size=64):
    buf = io.BytesIO()
    Image.new("RGB", (size, size), color).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


def test_gemini_editor_one_request_per_seed_bounded_concurrency(caplog):
    img, _ = scene()
    inflight, peak, lock = [0], [0], threading.Lock()

    def reply(req):
        with lock:
            inflight[0] += 1
            peak[0] = max(peak[0], inflight[0])
        time.sleep(0.05)
        seed = json.loads(req["body"])["generationConfig"]["seed"]
        with lock:
            inflight[0] -= 1
        return json_reply({"candidates": [{"content": {"parts": [
            {"text": "here you go"}, {"inlineData": {"mimeType": "image/png", "data": _png_b64((seed % 250, 0, 0))}}]}}]})

    caplog.set_level(logging.DEBUG)
    with FakeServer([json_reply({}, 429), reply]) as srv:
        ed = EDITORS.create("gemini", base_url=srv.url, model="img-test", max_concurrency=2, resolution=64, **FAST)
        cands = ed.edit(img, LIB["mat_blue"], "overhead", 4, 3)
    assert len(cands) == 4 and all(c.image.shape == img.shape for c in cands)
    assert sorted(c.params["seed"] for c in cands) == [3000, 3001, 3002, 3003]
    assert [int(c.image[0, 0, 0]) for c in cands] == [3000 % 250, 3001 % 250, 3002 % 250, 3003 % 250]
    assert peak[0] <= 2
    body = json.loads(srv.requests[-1]["body"])
    assert body["contents"][0]["parts"][0]["text"] == LIB["mat_blue"].prompt("overhead")
    assert srv.requests[-1]["headers"]["x-goog-api-key"] == KEY
    for text in (caplog.text, json.dumps(ed.config()), repr(ed), json.dumps([c.params for c in cands])):
        assert KEY not in text


def test_gemini_editor_reply_without_image_is_a_clear_error():
    img, _ = scene()
    with FakeServer([json_reply({"candidates": [{"content": {"parts": [{"text": "I cannot edit that"}]}}]})]) as srv:
        ed = EDITORS.create("gemini", base_url=srv.url, **FAST)
        with pytest.raises(RemoteError, match="has no image.*cannot edit"):
            ed.edit(img, LIB["mat_blue"], "overhead", 1, 0)


def test_openai_editor_multipart_500_then_success(caplog):
    img, _ = scene()
    ok = json_reply({"data": [{"b64_json": _png_b64((0, 200, 0))}, {"b64_json": _png_b64((0, 0, 200))}]})
    with FakeServer([json_reply({"error": "oops"}, 500), ok]) as srv:
        ed = EDITORS.create("openai", base_url=srv.url + "/v1", resolution=64, **FAST)
        cands = ed.edit(img, LIB["laptop"], "wrist", 2, 0)
    assert [tuple(c.image[0, 0]) for c in cands] == [(0, 200, 0), (0, 0, 200)]
    req = srv.requests[-1]
    assert req["path"] == "/v1/images/edits" and req["headers"]["Authorization"] == f"Bearer {KEY}"
    assert req["headers"]["Content-Type"].startswith("multipart/form-data")
    assert b'name="prompt"' in req["body"] and LIB["laptop"].prompt("wrist").encode() in req["body"]
    assert b'name="image"; filename="image.png"' in req["body"]
    for text in (caplog.text, json.dumps(ed.config()), repr(ed)):
        assert KEY not in text


def test_openai_editor_malformed_json_and_timeout():
    img, _ = scene()
    with FakeServer([(200, {"Content-Type": "application/json"}, b"<html>")]) as srv:
        with pytest.raises(RemoteError, match="invalid JSON") as info:
            EDITORS.create("openai", base_url=srv.url, **FAST).edit(img, LIB["laptop"], "wrist", 1, 0)
    # one failed edit, not a misconfiguration: the pipeline counts it and goes on (BackendError stops a run)
    assert not isinstance(info.value, BackendError)
    with FakeServer([json_reply({"data": []})], delay=0.6) as srv:
        ed = EDITORS.create("openai", base_url=srv.url, timeout=0.15, max_retries=1, backoff=0.01)
        with pytest.raises(RemoteError, match="timed out after 2 attempts") as info:
            ed.edit(img, LIB["laptop"], "wrist", 1, 0)
        assert KEY not in str(info.value)


def test_editors_need_their_key(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY")
    with pytest.raises(BackendError, match="OPENAI_API_KEY"):
        EDITORS.create("openai")


def test_a_refused_request_is_a_backend_error_without_the_key():
    img, _ = scene()
    with FakeServer([json_reply({"error": {"message": f"API key {KEY} not valid"}}, 400)]) as srv:
        with pytest.raises(BackendError, match="HTTP 400") as info:
            EDITORS.create("gemini", base_url=srv.url, **FAST).edit(img, LIB["laptop"], "wrist", 1, 0)
    assert KEY not in str(info.value) and len(srv.requests) == 1

"""Probe: credentials go only to the configured API origin.

Two fake hosts on 127.0.0.1 (different ports, so different origins): the "API" and a second host
a reply or a redirect points at. The second host must never see the key, in a header or the URL.
"""
import base64
import io
import json
import sys
from pathlib import Path

import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "core"))
from http_fakes import FakeServer, json_reply, scene  # noqa: E402

from roboart.core.critics import CRITICS  # noqa: E402
from roboart.core.editors import EDITORS  # noqa: E402
from roboart.core.editors.remote import RemoteClient, RemoteRefused  # noqa: E402
from roboart.core.factors import FactorLibrary  # noqa: E402
from roboart.core.registry import BackendError  # noqa: E402

KEY = "sk-probe-CREDENTIAL-5551234567"
FAST = {"backoff": 0.01, "max_retries": 1}


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    monkeypatch.setenv("GEMINI_API_KEY", KEY)


def _png(color=(0, 120, 0)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (32, 32), color).save(buf, format="PNG")
    return buf.getvalue()


def _saw_no_key(server: FakeServer) -> None:
    assert server.requests, "the second host was never asked"
    for req in server.requests:
        headers = {k.lower(): v for k, v in req["headers"].items()}
        assert "authorization" not in headers and "x-goog-api-key" not in headers
        assert KEY not in json.dumps(req["headers"]) and KEY not in req["path"]


def _edit_with_openai(api: FakeServer):
    ed = EDITORS.create("openai", base_url=api.url + "/v1", resolution=32, **FAST)
    return ed.edit(scene()[0], FactorLibrary.load()["laptop"], "wrist", 1, 0)


def test_image_url_on_another_host_gets_no_credentials():
    with FakeServer([(200, {"Content-Type": "image/png"}, _png())]) as cdn:
        with FakeServer([json_reply({"data": [{"url": cdn.url + "/img.png?sig=abc"}]})]) as api:
            cands = _edit_with_openai(api)
    assert tuple(cands[0].image[0, 0]) == (0, 120, 0)
    assert api.requests[0]["headers"]["Authorization"] == f"Bearer {KEY}"  # the API itself still gets it
    _saw_no_key(cdn)


def test_redirect_from_the_api_host_to_another_host_gets_no_credentials():
    with FakeServer([(200, {"Content-Type": "image/png"}, _png((9, 9, 200)))]) as cdn:
        with FakeServer([lambda req: json_reply({"data": [{"url": api.url + "/files/1.png"}]}),
                         (302, {"Location": cdn.url + "/blob/1.png"}, b"")]) as api:
            cands = _edit_with_openai(api)
    assert tuple(cands[0].image[0, 0]) == (9, 9, 200)
    assert api.requests[1]["path"] == "/files/1.png"
    _saw_no_key(cdn)


def test_a_redirected_post_is_not_followed():
    with FakeServer([json_reply({"data": []})]) as other:
        with FakeServer([(307, {"Location": other.url + "/v1/images/edits"}, b"")]) as api:
            with pytest.raises(RemoteRefused, match="redirected") as info:
                _edit_with_openai(api)
    assert other.requests == [] and KEY not in str(info.value)


def test_the_openai_key_goes_only_to_the_openai_host():
    # "api.openai.com" in the path (or as a prefix of another host) is not OpenAI
    with FakeServer([json_reply({"choices": [{"message": {"content": "Answer: False"}}]})]) as srv:
        critic = CRITICS.create("openai-compatible", base_url=srv.url + "/api.openai.com/v1", **FAST)
        img = scene()[0]
        critic.judge(img, [img], "x")
    assert critic.config()["api_key_env"] is None
    _saw_no_key(srv)


def test_a_base_url_with_userinfo_is_refused_by_the_client():
    url = "http://probe:hunter2-PASSWORD@127.0.0.1:9/v1"
    with pytest.raises(BackendError) as info:
        EDITORS.create("openai", base_url=url)
    msg = str(info.value)
    assert "base_url" in msg and "credentials" in msg and "\n" not in msg
    assert "hunter2" not in msg
    with pytest.raises(BackendError):
        RemoteClient(url, {"Authorization": "Bearer x"})

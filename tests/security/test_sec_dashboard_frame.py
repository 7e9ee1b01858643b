"""Probe (F3): no other page may frame the dashboard (clickjacking).

A framed dashboard's websocket carries the dashboard's own Origin, so the Origin check lets it
drive the page; one click on an invisible frame over a decoy button wrote a human override. Every
HTTP response of the dashboard's server must therefore say ``X-Frame-Options: DENY`` and
``Content-Security-Policy: frame-ancestors 'none'``, unless ``--allow-frame-from ORIGIN`` asks for
embedding on purpose (then ``frame-ancestors ORIGIN`` and no ``X-Frame-Options``). Checked over
real HTTP: the page, a file, a 404, a websocket's 101 and a refused handshake's 403.
"""
from __future__ import annotations

import http.client

import pytest

from sec_dash_fixtures import _free_port

from roboart.core.errors import RoboartError


def _responses(port: int) -> dict[str, http.client.HTTPResponse]:
    import base64
    import os

    import viser

    out = {}
    for name, path, headers in (
            ("page", "/", {}),
            ("page, gzip", "/?x=1", {"Accept-Encoding": "gzip"}),
            ("missing file", "/no-such-file.js", {}),
            ("traversal", "/../etc/passwd", {}),
            ("websocket", "/", {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
                                "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(),
                                "Sec-WebSocket-Protocol": f"viser-v{viser.__version__}"}),
            ("refused websocket", "/", {"Upgrade": "websocket", "Connection": "Upgrade",
                                        "Sec-WebSocket-Version": "13", "Origin": "http://evil.example.com",
                                        "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode()})):
        con = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        con.request("GET", path, headers=headers)
        r = con.getresponse()
        out[name] = (r.status, {k.lower(): v for k, v in r.getheaders()})
        con.close()
    return out


@pytest.fixture
def served(synthetic_run):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    apps = []

    def start(**kw):
        app = DashboardApp(DashboardModel(synthetic_run, audit=False), host="127.0.0.1", port=_free_port(), **kw)
        apps.append(app)
        return app

    yield start
    for app in apps:
        app.server.stop()


def test_every_response_forbids_framing(served):
    app = served()
    got = _responses(app.server.get_port())
    assert got["page"][0] == 200 and got["missing file"][0] == 404 and got["websocket"][0] == 101
    assert got["refused websocket"][0] == 403
    for name, (status, headers) in got.items():
        assert headers.get("x-frame-options") == "DENY", (name, status, headers)
        assert headers.get("content-security-policy") == "frame-ancestors 'none'", (name, status, headers)


def test_allow_frame_from_names_the_embedding_page(served):
    app = served(allow_frame_from=["https://wiki.example.org/", "http://127.0.0.1:9000"])
    for name, (status, headers) in _responses(app.server.get_port()).items():
        assert "x-frame-options" not in headers, (name, headers)
        assert headers.get("content-security-policy") == \
            "frame-ancestors https://wiki.example.org http://127.0.0.1:9000", (name, headers)


def test_allow_frame_from_refuses_a_non_origin(synthetic_run):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    with pytest.raises(RoboartError, match="--allow-frame-from"):
        DashboardApp(DashboardModel(synthetic_run, audit=False), port=_free_port(),
                     allow_frame_from=["'none'; script-src *"])


def test_cli_has_the_option():
    import argparse

    from roboart.cli.commands import dashboard

    parser = argparse.ArgumentParser()
    dashboard.register(parser.add_subparsers())
    args = parser.parse_args(["dashboard", "--allow-frame-from", "https://wiki.example.org"])
    assert args.allow_frame_from == ["https://wiki.example.org"]

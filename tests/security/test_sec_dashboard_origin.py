"""Probe: only the dashboard's own page may drive it over the websocket.

A browser lets any web page open a websocket to 127.0.0.1 and sends that page's Origin with it.
Here a real websocket client (the ``websockets`` package, as viser's client would) connects with
an Origin header and moves the R_nom slider with viser's own message; the dashboard model records
threshold changes in the run store, so a refused page must leave no threshold row behind.
"""
from __future__ import annotations

import time

import pytest

from sec_dash_fixtures import _free_port, _wait

from roboart.core.errors import RoboartError

pytest.importorskip("websockets")


def _drive(app, origin, r_nom):
    """Connect as a page at ``origin`` (None: no Origin header, as a program) and move R_nom.
    Returns the HTTP status of a refused handshake, or None when the connection was accepted."""
    import msgspec
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{app.server.get_port()}"
    headers = {} if origin is None else {"Origin": origin}
    try:
        ws = connect(url, origin=None, additional_headers=headers, open_timeout=10,
                     subprotocols=[f"viser-v{viser.__version__}"], max_size=None, compression=None)
    except InvalidStatus as exc:
        return exc.response.status_code
    with ws:  # viser counts a client as connected once it reports its camera, as its page does
        n = len(app.server.get_clients())
        ws.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [0, 0, 3],
                                        "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 600,
                                        "image_width": 800, "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}))
        assert _wait(lambda: len(app.server.get_clients()) > n)
        slider = app.panels["threshold"].gui_r_nom
        ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": slider._impl.uuid,
                                        "updates": {"value": r_nom}}))
        _wait(lambda: abs(app.model.threshold.r_nom - r_nom) < 1e-9, 5.0)
    return None


def _dashboard_rows(store):
    return [r for r in store.thresholds("hybrid") if r["source"] == "dashboard"]


@pytest.fixture
def app(synthetic_run):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    model = DashboardModel(synthetic_run, audit=False)
    app = DashboardApp(model, host="127.0.0.1", port=_free_port()).start()
    yield app
    app.stop()


@pytest.mark.parametrize("origin", ["http://evil.example.com", "null", "http://127.0.0.1.evil.example.com",
                                    "http://evil.example.com:{port}", "https://127.0.0.1:{port}"])
def test_other_origins_are_refused_and_change_nothing(app, origin):
    store = app.model.store
    r0 = app.model.threshold.r_nom
    origin = origin.format(port=app.server.get_port())
    assert _drive(app, origin, 0.93) == 403
    time.sleep(1.5)  # longer than the render loop's settle time for recording a threshold
    assert app.model.threshold.r_nom == r0
    assert _dashboard_rows(store) == []
    assert app.origin_check.refused == [origin]


def test_the_pages_own_origin_connects_and_drives_it(app):
    port = app.server.get_port()
    for i, origin in enumerate([f"http://127.0.0.1:{port}", f"http://localhost:{port}", None]):
        r = 0.9 - 0.05 * i
        assert _drive(app, origin, r) is None, origin
        assert _wait(lambda: any(abs(row["r_nom"] - r) < 1e-9 for row in _dashboard_rows(app.model.store))), origin
    assert app.origin_check.refused == []


def test_allow_origin_admits_a_named_remote_page(synthetic_run):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    port = _free_port()
    app = DashboardApp(DashboardModel(synthetic_run, audit=False), host="127.0.0.1", port=port,
                       allow_origins=["HTTP://Dash.Example.com:8443/"]).start()
    try:
        assert _drive(app, "http://dash.example.com:8443", 0.91) is None
        assert _drive(app, "http://dash.example.com", 0.92) == 403
    finally:
        app.stop()


def test_allowed_origins():
    from roboart.dashboard.origin import allowed_origins, normalize

    loop = allowed_origins("127.0.0.1", 8080)
    assert loop == {"http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080"}
    assert allowed_origins("localhost", 8080) == loop
    assert allowed_origins("192.168.7.5", 80) == {"http://192.168.7.5"}
    wild = allowed_origins("0.0.0.0", 9000)
    assert loop <= {o.replace(":9000", ":8080") for o in wild} and "http://0.0.0.0:9000" in wild
    assert allowed_origins("127.0.0.1", 8080, ["https://proxy.example.org"]) == loop | {"https://proxy.example.org"}
    assert normalize("https://X.example:443/") == "https://x.example" and normalize("null") is None
    with pytest.raises(RoboartError, match="--allow-origin"):
        allowed_origins("127.0.0.1", 8080, ["evil.example.com"])


def test_cli_allow_origin_option(tmp_path, capsys):
    from roboart.cli import build_parser, main

    args = build_parser().parse_args(["dashboard", "--allow-origin", "https://a.example", "--allow-origin",
                                      "http://b.example:81"])
    assert args.allow_origin == ["https://a.example", "http://b.example:81"]
    assert build_parser().parse_args(["dashboard"]).allow_origin == []
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "run.sqlite").touch()
    assert main(["dashboard", str(tmp_path / "run"), "--allow-origin", "ftp://x", "--port", str(_free_port())]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--allow-origin" in err[0], err


def test_guard_fails_closed():
    """If viser ever starts its server without websockets' serve, the dashboard does not start unguarded."""
    from roboart.dashboard.origin import OriginCheck, guard

    with pytest.raises(RuntimeError, match="Origin check could not be installed"):
        with guard(OriginCheck()):
            pass  # no viser server started here

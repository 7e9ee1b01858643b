"""Probe: a port already in use is one line naming it and a non-zero exit, not a dashboard that
quietly answers on the next port."""
from __future__ import annotations

import socket

import pytest


from roboart.core.errors import RoboartError


@pytest.fixture
def taken():
    """A port some other program listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.fixture
def no_blocking(monkeypatch):
    """``roboart dashboard`` serves until Ctrl+C: here it returns at once (and says it served)."""
    from roboart.dashboard.app import DashboardApp

    served = []

    def wait(self):
        served.append(self.server.get_port())
        self.stop()

    monkeypatch.setattr(DashboardApp, "wait", wait)
    return served


def test_cli_port_in_use_is_one_line(synthetic_run, taken, no_blocking, capsys):
    from roboart.cli import main

    assert main(["dashboard", str(synthetic_run.root), "--port", str(taken)]) == 2
    assert no_blocking == []  # nothing served on another port
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert f"port {taken}" in err[0] and "already in use" in err[0]


def test_app_refuses_a_taken_port(synthetic_run, taken):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel
    from roboart.dashboard.port import PortInUse

    app = None
    try:
        with pytest.raises(PortInUse, match=f"port {taken} on 127.0.0.1 is already in use"):
            app = DashboardApp(DashboardModel(synthetic_run, audit=False), host="127.0.0.1", port=taken)
    finally:
        if app is not None:  # before the fix: a dashboard on the next port
            app.stop()


def test_port_taken_between_check_and_bind(synthetic_run, taken, monkeypatch):
    """viser moving on after the check (another program was quicker) is caught too, and nothing stays up."""
    from roboart.dashboard import app as app_mod
    from roboart.dashboard.model import DashboardModel
    from roboart.dashboard.port import PortInUse

    monkeypatch.setattr(app_mod, "check_free", lambda host, port: None)
    import viser

    stopped = []

    orig = viser.ViserServer.stop
    monkeypatch.setattr(viser.ViserServer, "stop", lambda self: (stopped.append(self.get_port()), orig(self))[1])
    with pytest.raises(PortInUse):
        app_mod.DashboardApp(DashboardModel(synthetic_run, audit=False), host="127.0.0.1", port=taken)
    assert stopped and stopped[0] != taken


def test_port_zero_and_bad_hosts():
    from roboart.dashboard.port import check_free

    check_free("127.0.0.1", 0)  # any free port: nothing to check
    with pytest.raises(RoboartError, match="not an address of this machine"):
        check_free("192.0.2.1", 8080)  # TEST-NET-1: never this machine's (viser would loop forever)
    with pytest.raises(RoboartError, match="cannot serve on no-such-host.invalid"):
        check_free("no-such-host.invalid", 8080)

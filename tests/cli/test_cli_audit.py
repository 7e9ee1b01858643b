"""`roboart audit RUN --observation ID [--factor F] --web`: one observation's recording, served to a
browser from this machine (the URL printed, no browser started here), small enough to load at once."""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from roboart.cli import main

MAX_BYTES = 15_000_000  # the bound for the sample's per-observation recording


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_audit_of_one_observation_is_served_without_a_browser(synthetic_run, tmp_path):
    import rerun as rr

    obs = synthetic_run.observation_ids("edit")[0]
    marker = tmp_path / "browser-was-started"
    fake_browser = tmp_path / "browser.sh"
    fake_browser.write_text(f"#!/bin/sh\ntouch {marker}\n")
    fake_browser.chmod(0o755)
    port, grpc = _free_port(), _free_port()
    env = {**os.environ, "BROWSER": str(fake_browser), "DISPLAY": "", "WAYLAND_DISPLAY": ""}
    proc = subprocess.Popen([sys.executable, "-m", "roboart.cli", "audit", str(synthetic_run.root), "--observation", obs,
                             "--factor", "laptop", "--web", "--port", str(port), "--grpc-port", str(grpc)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
    try:
        lines = []
        while not any("serving the Rerun web viewer" in ln for ln in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
        wrote = next(ln for ln in lines if ln.startswith("wrote "))
        path = synthetic_run.root / "audit-obs" / f"{obs}.rrd"
        assert str(path) in wrote and "2 original, 8 candidates, 2 checks" in wrote
        url = re.search(r"open (http://\S+)", lines[-1]).group(1)
        assert url.startswith(f"http://127.0.0.1:{port}?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy")
        page = None
        for _ in range(100):  # the web viewer's page, served by the viewer process
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    page = r.read().decode("utf-8", "replace")
                break
            except OSError:
                time.sleep(0.2)
        assert page is not None and "<html" in page.lower()
        time.sleep(1.0)
        assert not marker.exists(), "a browser was started on the server"
        assert path.stat().st_size <= MAX_BYTES
        [rec] = rr.chunk.RrdReader(path).recordings()
        assert rec.application_id == "roboart"
        ents = {c.entity_path for c in rr.chunk.RrdReader(path).stream()}
        assert f"/edits/laptop/{obs}/overhead/candidates/0" in ents and f"/observations/{obs}/wrist" in ents
        assert not any(e.startswith("/edits/light_red") for e in ents)  # --factor laptop: that factor only
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_audit_of_an_unknown_observation_or_factor_is_one_line(synthetic_run, capsys):
    assert main(["audit", str(synthetic_run.root), "--observation", "nope", "--web"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'nope' is not an edited observation" in err[0]
    obs = synthetic_run.observation_ids("edit")[0]
    assert main(["audit", str(synthetic_run.root), "--observation", obs, "--factor", "nope", "--web"]) == 2
    assert "'nope' is not a factor" in capsys.readouterr().err
    assert main(["audit", str(synthetic_run.root), "--factor", "laptop", "--web"]) == 2
    assert "--factor needs --observation" in capsys.readouterr().err


@pytest.mark.parametrize("web", [True, False])
def test_the_viewer_command_never_opens_a_browser(web):
    from pathlib import Path

    from roboart.cli.commands.dashboard import audit_viewer_command

    cmd = audit_viewer_command(Path("x.rrd"), web, "127.0.0.1", 9090, 9876)
    assert "--web-viewer" not in cmd and ("--serve-web" in cmd) == web

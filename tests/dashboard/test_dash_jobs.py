"""The dashboard's job runner (concurrent.futures) and the app's use of the model's public API."""
from __future__ import annotations

import ast
import subprocess
import sys
import threading
import time
from pathlib import Path

from roboart.core.errors import RoboartError
from roboart.dashboard.jobs import JobRunner

DASHBOARD = Path(__file__).resolve().parents[2] / "dashboard"


def test_one_worker_runs_queued_jobs_in_order_with_progress_and_on_done():
    seen, running, peak, order = [], [0], [0], []
    runner = JobRunner(on_change=lambda s: seen.append((s.name, s.state, s.progress)))
    release = threading.Event()

    def job(name, block=False):
        def fn(on_progress):
            running[0] += 1
            peak[0] = max(peak[0], running[0])
            on_progress("edit", 1, 4)
            if block:
                assert release.wait(5)
            on_progress("edit", 4, 4)
            order.append(name)
            running[0] -= 1
        return fn

    done_states = []
    a = runner.submit("a", job("a", block=True), on_done=lambda s: done_states.append(s.state))
    b = runner.submit("b", job("b"))
    assert runner.submit("a", job("a")) is a  # a second click while queued/running: the same job
    deadline = time.time() + 5
    while a.progress != 0.25 and time.time() < deadline:
        time.sleep(0.01)
    assert a.state == "running" and b.state == "queued" and runner.busy
    assert a.message == "edit: 1/4" and a.progress == 0.25
    release.set()
    assert runner.wait(5) and not runner.busy
    assert order == ["a", "b"] and peak[0] == 1  # one worker: never two at once
    assert (a.state, a.progress, b.state) == ("done", 1.0, "done") and a.finished >= a.started
    assert done_states == ["running"]  # on_done ran before the job counted as finished
    assert ("b", "queued", 0.0) in seen and ("a", "running", 0.25) in seen and seen[-1] == ("b", "done", 1.0)
    again = runner.submit("a", job("a"))  # a finished job can run again
    assert again is not a and runner.wait(5) and again.state == "done"


def test_failures_user_errors_in_one_line_bugs_with_a_traceback(capsys):
    runner = JobRunner()

    def user_error(on_progress):
        raise RoboartError("the run directory is in use by another roboart run")

    def bug(on_progress):
        on_progress("embed", 2, 4)
        return 1 / 0

    runner.submit("user", user_error)
    assert runner.wait(5)
    err = capsys.readouterr().err
    assert err == "roboart dashboard: job 'user' failed: the run directory is in use by another roboart run\n"
    st = runner.submit("bug", bug)
    assert runner.wait(5)
    assert st.state == "failed" and st.message == "ZeroDivisionError: division by zero" and st.progress == 0.5
    assert "Traceback" in capsys.readouterr().err
    assert runner.jobs["user"].state == "failed" and runner.jobs["user"].message.startswith("RoboartError: ")


def test_shutdown_drops_queued_jobs_and_stops_the_running_one_at_its_next_step():
    runner = JobRunner()
    started, steps = threading.Event(), []

    def endless(on_progress):
        started.set()
        while True:
            steps.append(1)  # each finished step stays done (the run store keeps it)
            on_progress("edit", len(steps), 10**9)
            time.sleep(0.005)

    a = runner.submit("a", endless)
    b = runner.submit("b", lambda p: steps.append("b ran"))
    assert started.wait(5)
    runner.shutdown()
    assert runner.wait(5)
    assert a.state == "failed" and "stop" in a.message and steps and "b ran" not in steps
    assert b.state == "failed" and b.message == "not started: the dashboard stopped"
    late = runner.submit("c", lambda p: None)
    assert late.state == "failed" and "stopping" in late.message


def test_exiting_does_not_wait_for_a_running_job_once_stopped():
    code = ("import threading, time\n"
            "from roboart.dashboard.jobs import JobRunner\n"
            "r = JobRunner(); go = threading.Event()\n"
            "def f(p):\n"
            "    go.set()\n"
            "    while True:\n"
            "        p('edit', 1, 2); time.sleep(0.01)\n"
            "r.submit('forever', f); go.wait(5); r.shutdown(); print('bye')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0 and out.stdout == "bye\n", out.stderr


def _private_attributes_of_others(path: Path) -> list[str]:
    """``x._name`` (read or written) and ``getattr(x, "_name")`` where x is not ``self``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            if not (isinstance(node.value, ast.Name) and node.value.id == "self"):
                found.append(f"{path.name}:{node.lineno}: .{node.attr}")
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "setattr")
                and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant)
                and str(node.args[1].value).startswith("_")
                and not (isinstance(node.args[0], ast.Name) and node.args[0].id == "self")):
            found.append(f"{path.name}:{node.lineno}: {node.func.id}(..., {node.args[1].value!r})")
    return found


def test_the_app_and_panels_use_only_public_model_api():
    files = [DASHBOARD / "app.py", *sorted((DASHBOARD / "panels").glob("*.py"))]
    assert [f for p in files for f in _private_attributes_of_others(p)] == []


def test_the_render_tick_writes_the_audit_the_button_asked_for(synthetic_run, monkeypatch):
    from roboart.dashboard.model import DashboardModel

    m = DashboardModel(synthetic_run, audit=True)
    m.tick(0.5, 3600.0)
    assert m.audit_writes == 0  # nothing changed: nothing written
    m.request_audit()  # the button: written at the next tick, whatever the settle time
    m.tick(0.5, 3600.0)
    m.finish()
    assert m.audit_writes >= 1 and m.message.startswith("Audit recording written: ")
    monkeypatch.setattr(m, "flush_thresholds", lambda settle_s: 1 / 0)  # a failing tick ...
    m.schedule_audit()
    m.tick(0.0, 0.0)
    assert not m.flush_audit(0.0)  # ... drops the pending write instead of retrying it every tick


def test_an_urgent_job_goes_before_the_background_fill_which_resumes_after_it():
    """A typed prompt (FOREGROUND) runs before the fill's queued factors, and the fill's running
    factor steps aside at its next progress report, then runs again (a pipeline resumes from its
    cache; here the job keeps its own count)."""
    from roboart.dashboard.jobs import BACKGROUND, FOREGROUND

    runner = JobRunner()
    order, started = [], threading.Event()
    progress_done = {"fill-1": 0}

    def fill(name):
        def fn(on_progress):
            started.set()
            while progress_done.get(name, 0) < 50:
                time.sleep(0.005)
                progress_done[name] = progress_done.get(name, 0) + 1  # finished work survives a yield
                on_progress("edit", progress_done[name], 50)
            order.append(name)
        return fn

    def prompt(on_progress):
        on_progress("edit", 1, 1)
        order.append("prompt")

    f1 = runner.submit("fill-1", fill("fill-1"), priority=BACKGROUND)
    runner.submit("fill-2", fill("fill-2"), priority=BACKGROUND)
    assert started.wait(5)
    p = runner.submit("prompt", prompt, priority=FOREGROUND)
    assert runner.wait(20) and not runner.busy
    assert order == ["prompt", "fill-1", "fill-2"]
    assert p.state == f1.state == "done" and progress_done["fill-1"] == 50

"""The executor contract (core/execution.py): threads and inline calls here, tasks on a local Ray
instance; the pipeline on Ray gives the local predictions and resumes after its driver is killed."""
import json
import os
import signal
import sys
import threading
import time

import pytest

from pipeline_doubles import make_sets, register_doubles, roboart_run, write_config
from roboart.core.config import RunConfig
from roboart.core.execution import ExecutionError, LocalExecutor, RayExecutor
from roboart.core.run import Run
from roboart.core.registry import BackendError
from roboart.core.runstore import RunStore
from roboart.core.stages.calls import CallPlan
from roboart.core.stages.edit import run_calls

register_doubles()


class _Items:
    """An item source that records how far it has been read."""

    def __init__(self, n):
        self.n, self.read = n, 0

    def __iter__(self):
        for i in range(self.n):
            self.read = i + 1
            yield i


def test_window_one_runs_each_call_here_in_order_reading_items_lazily():
    items, seen = _Items(5), []

    def fn(i):
        seen.append((i, items.read, threading.current_thread() is threading.main_thread()))
        if i == 2:
            raise ValueError("two")
        return i * 10

    out = list(LocalExecutor().map_unordered(fn, items, window=1))
    assert [i for i, _ in out] == [0, 1, 2, 3, 4] and [o.value for _, o in out] == [0, 10, None, 30, 40]
    assert isinstance(out[2][1].error, ValueError) and not out[2][1].ok
    assert seen == [(i, i + 1, True) for i in range(5)]  # item i+1 is not read before call i is done


def test_threads_keep_window_calls_in_flight_and_yield_in_completion_order():
    items, lock, state = _Items(7), threading.Lock(), {"now": 0, "peak": 0}

    def fn(i):
        with lock:
            state["now"] += 1
            state["peak"] = max(state["peak"], state["now"])
        time.sleep(0.25 if i == 0 else 0.03)
        with lock:
            state["now"] -= 1
        return threading.current_thread().name

    with LocalExecutor().map_unordered(fn, items, window=3) as calls:
        first = next(calls)
        assert items.read <= 4  # never more than window items ahead of what came back
        rest = list(calls)
    order = [first[0]] + [i for i, _ in rest]
    assert sorted(order) == list(range(7)) and order[-1] == 0  # the slow first call finished last
    assert state["peak"] == 3 and all(o.value.startswith("roboart-call") for _, o in rest)


def test_cancel_starts_nothing_new_but_the_calls_in_flight_still_arrive():
    items = _Items(20)
    with LocalExecutor().map_unordered(lambda i: time.sleep(0.02) or i, items, window=4) as calls:
        got = [next(calls)]
        calls.cancel()
        got += list(calls)
    assert 2 <= len(got) <= 5 and items.read <= 5  # the first, plus those already in flight


def _plan(fn, window=4):
    return CallPlan(LocalExecutor(), lambda item: fn(item[1]), window, None)


def test_run_calls_commits_the_calls_in_flight_before_it_raises():
    committed = []

    def commit(tag, args, outcome):
        committed.append(tag)
        if tag == 1:
            raise BackendError("the key is wrong")

    items = [(i, (i,)) for i in range(30)]
    with pytest.raises(BackendError, match="the key is wrong"):
        run_calls(_plan(lambda a: time.sleep(0.02 * (a[0] % 3))), iter(items), commit)
    assert 1 in committed and 4 <= len(committed) < 30  # what was in flight was still committed


def test_run_calls_keeps_what_is_in_flight_when_interrupted():
    committed = []

    def commit(tag, args, outcome):
        committed.append(tag)
        if tag == 0:
            raise KeyboardInterrupt

    items = [(i, (i,)) for i in range(30)]
    with pytest.raises(KeyboardInterrupt):
        run_calls(_plan(lambda a: time.sleep(0.0 if a[0] == 0 else 0.2)), iter(items), commit)
    assert committed[0] == 0 and len(committed) == 4  # the interrupted one and the three in flight


def test_ray_missing_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(BackendError, match=r"install it with pip install 'roboart\[ray\]'"):
        RayExecutor()


# --- on a local Ray instance ------------------------------------------------------------------------
def _raise_backend_error(i):
    if i == 1:
        raise BackendError("no weights at /models/x")
    return os.getpid()


def test_ray_tasks_return_values_and_their_own_exceptions(ray_local):
    ex = RayExecutor()
    out = dict(ex.map_unordered(_raise_backend_error, range(4), window=2))
    assert isinstance(out[1].error, BackendError) and str(out[1].error) == "no weights at /models/x"
    assert all(o.ok and o.value != os.getpid() for i, o in out.items() if i != 1)  # ran in workers
    lock = threading.Lock()
    with pytest.raises(ExecutionError, match=r"cannot send .* to Ray workers .*name the backend in the run config"):
        ex.map_unordered(lambda i, lock=lock: i, range(2))


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets") / "clean")


def _predict(cfg, run):
    pipe = Run(RunConfig.load(cfg), RunStore.open(run), quiet=True, audit=False)
    try:
        return pipe.run()["toy"], pipe
    finally:
        pipe.store.close()


def test_the_pipeline_on_ray_predicts_what_it_predicts_here(ray_local, tmp_path, sets):
    local = write_config(tmp_path, sets, name="local.toml")
    on_ray = write_config(tmp_path, sets, name="ray.toml", extra='[execution]\nbackend = "ray"\n')
    here, _ = _predict(local, tmp_path / "local")
    there, pipe = _predict(on_ray, tmp_path / "ray")
    assert there["factors"] == here["factors"] and there["tau"] == here["tau"]
    assert pipe.stats["editor_calls"] == pipe.stats["critic_calls"] == 48 and pipe.stats["embed_calls"] >= 8
    assert pipe.ctx.calls.executor.name == "ray"


def test_a_killed_ray_driver_resumes_without_repeating_finished_edits(ray_local, tmp_path, sets):
    log = tmp_path / "edits.log"
    address = ray_local.get_runtime_context().gcs_address
    editor = f'name = "fake-editor"\nparams = {{ delay = 0.1, log = "{log}" }}'
    cfg = write_config(tmp_path, sets, editor=editor, name="ray.toml",
                       extra=f'[execution]\nbackend = "ray"\naddress = "{address}"\n')
    child = roboart_run(cfg, tmp_path / "run")
    deadline = time.monotonic() + 90
    while not (log.exists() and len(log.read_text().splitlines()) >= 8):
        assert child.poll() is None, f"child ended early: {child.communicate()}"
        assert time.monotonic() < deadline, "the driver made too few edits"
        time.sleep(0.02)
    os.kill(child.pid, signal.SIGKILL)
    child.wait(30)
    size = -1
    while size != log.stat().st_size:  # the dead driver's tasks in flight end (or are stopped)
        size = log.stat().st_size
        time.sleep(0.5)
    with RunStore.open(tmp_path / "run") as store:
        assert store.check_integrity() == []
        finished = {(r["factor"], r["camera"], r["seed"]) for r in store._query("SELECT factor, camera, seed FROM edits")}
    assert 1 <= len(finished) < 48

    before = len(log.read_text().splitlines())
    resumed, pipe = _predict(cfg, tmp_path / "run")  # this process is a driver of the same instance
    again = [(f, c, int(s)) for f, c, s in (line.split() for line in log.read_text().splitlines()[before:])]
    assert finished.isdisjoint(again) and len(set(again)) == len(again) == 48 - len(finished)
    assert pipe.stats["editor_calls"] == len(again)
    whole, _ = _predict(write_config(tmp_path, sets, name="local.toml"), tmp_path / "local")
    assert resumed["factors"] == whole["factors"] and resumed["tau"] == whole["tau"]


def test_cell_rollouts_as_ray_tasks_match_those_here(ray_local, tmp_path):
    pytest.importorskip("pybullet")
    from roboart.core.observations import ObservationSet
    from roboart.sim import rollout

    from roboart.cli import main

    here = rollout("scripted", "candle", episodes=3, seed=40, workers=1, save_first_frames=tmp_path / "here")
    assert main(["sim", "rollout", "--policy", "scripted", "--factor", "candle", "--episodes", "3", "--seed", "40",
                 "--ray", "--save-first-frames", str(tmp_path / "there"), "--out", str(tmp_path / "r.json"),
                 "--quiet"]) == 0
    there = json.loads((tmp_path / "r.json").read_text())
    assert there == json.loads(json.dumps(here))  # seeded episodes: successes, steps and seeds alike
    a, b = ObservationSet(tmp_path / "here"), ObservationSet(tmp_path / "there")
    assert a.ids == b.ids and all((a[i].images["overhead"] == b[i].images["overhead"]).all() for i in range(3))


KILLED_POOL = """
import os, signal, sys
from roboart.core.execution import ProcessExecutor
ex = ProcessExecutor(2)
pids = sorted(set(f.result() for f in [ex.pool().submit(os.getpid) for _ in range(8)]))
print(" ".join(map(str, pids)), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_run_leaves_no_worker_process_behind():
    # multiprocessing's workers outlive a SIGKILLed parent, holding its stdout: a caller that waits
    # for the output (subprocess.run, a CI log) would wait for ever; ours exit within a second
    import subprocess

    child = subprocess.run([sys.executable, "-c", KILLED_POOL], capture_output=True, text=True, timeout=120)
    assert child.returncode == -signal.SIGKILL, child.stderr[-2000:]
    pids = [int(p) for p in child.stdout.split()]
    assert pids
    deadline = time.time() + 10
    from roboart.core.execution import process_alive

    while any(process_alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(process_alive(p) for p in pids)

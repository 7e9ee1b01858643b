"""Many remote calls at once: pacing (Retry-After, backoff, requests per minute), the pipeline's
concurrency against a local fake API, its config fields, and a SIGKILL of `roboart run` mid-way."""
import email.utils
import json
import logging
import os
import signal
import threading
import time
import types

import pytest

from http_fakes import FakeServer, gemini_api, scene
from pipeline_doubles import make_sets, register_doubles, roboart_run, write_config
from roboart.core.config import ConfigError, RunConfig
from roboart.core.editors import EDITORS, remote
from roboart.core.editors.pacing import Pacing, parse_retry_after, retry_delay
from roboart.core.editors.remote import RemoteError
from roboart.core.factors import FactorLibrary
from roboart.core.run import Run, check_run
from roboart.core.runstore import RunStore

register_doubles()
KEY = "AIza-test-SECRET-concurrency-42"


@pytest.fixture(autouse=True)
def key(monkeypatch):
    monkeypatch.setenv("GEMINI_API_KEY", KEY)


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets") / "clean")


def _remote_config(root, sets, url, concurrency=None, rpm=None, n_per_factor=4, name="run.toml"):
    """Gemini editor and critic against ``url`` (the fake API), the fake embedder."""
    limits = "".join([f"concurrency = {concurrency}\n" if concurrency else "",
                      f"requests_per_minute = {rpm}\n" if rpm else ""])
    editor = (f'name = "gemini"\n{limits}params = {{ base_url = "{url}", model = "img-test", resolution = 16, '
              f'backoff = 0.01, max_retries = 1 }}')
    critic = (f'name = "gemini"\n{limits}params = {{ base_url = "{url}", model = "vlm-test", backoff = 0.01, '
              f'max_retries = 1 }}')
    return write_config(root, sets, n_per_factor=n_per_factor, editor=editor, critic=critic, name=name)


def _kinds(requests):
    return [("edit" if "img-test" in r["path"] else "critique") for r in requests]


# --- pacing -------------------------------------------------------------------------------------
def test_retry_after_reads_seconds_and_http_dates():
    now = 1_800_000_000.0
    assert parse_retry_after("7") == 7.0 and parse_retry_after(" 0.5 ") == 0.5
    assert parse_retry_after(email.utils.formatdate(now + 30, usegmt=True), now=now) == pytest.approx(30)
    assert parse_retry_after(email.utils.formatdate(now - 30, usegmt=True), now=now) == 0.0  # past: now
    for bad in (None, "", "soon", "nan", "inf", "Mon, 99 Foo 2026 25:00:00"):
        assert parse_retry_after(bad) is None, bad


def test_backoff_is_exponential_capped_and_jittered_and_retry_after_wins():
    assert retry_delay(0, 1.0, 30, rng=lambda: 0.0) == 0.5 and retry_delay(0, 1.0, 30, rng=lambda: 0.999) < 1.0
    assert retry_delay(3, 1.0, 30, rng=lambda: 0.0) == 4.0  # 0.5 * 2**3
    assert retry_delay(10, 1.0, 30, rng=lambda: 0.0) == 15.0  # capped at 30, then jittered
    assert retry_delay(0, 1.0, 30, retry_after=12.0) == 12.0
    assert len({retry_delay(2, 1.0, 30) for _ in range(20)}) > 1  # threads that failed together spread out


def test_pacing_spaces_starts_and_a_pause_holds_every_thread():
    pace = Pacing(max_in_flight=8, requests_per_minute=600)  # one start per 0.1 s
    starts, lock = [], threading.Lock()

    def one():
        with pace.request():
            with lock:
                starts.append(time.monotonic())

    t0 = time.monotonic()
    pace.pause(0.3)
    threads = [threading.Thread(target=one) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    starts.sort()
    assert starts[0] - t0 >= 0.29  # nobody started during the pause
    assert starts[-1] - starts[0] >= 0.95 * 3 * 0.1 and all(b - a >= 0.07 for a, b in zip(starts, starts[1:]))


class _Clock:
    """A clock that a sleep moves forward (no test waits for real)."""

    def __init__(self):
        self.t, self.slept = 1000.0, []

    def now(self):
        return self.t

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.t += seconds


def test_client_waits_out_an_http_date_retry_after(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(remote, "time", types.SimpleNamespace(sleep=clock.sleep))
    when = email.utils.formatdate(time.time() + 40, usegmt=True)
    img, _ = scene()
    with FakeServer([(429, {"Retry-After": when}, b"{}"), gemini_api]) as srv:
        ed = EDITORS.create("gemini", base_url=srv.url, model="img-test", resolution=16, backoff=0.01,
                            max_retries=2, max_concurrency=1)
        ed._client.pacing._clock, ed._client.pacing._sleep = clock.now, clock.sleep
        ed.edit(img, FactorLibrary.load()["mat_blue"], "overhead", 1, 0)
    assert len(srv.requests) == 2 and len(clock.slept) == 1 and 38 <= clock.slept[0] <= 41  # the date's wait
    assert ed._client.pacing._paused_until == pytest.approx(1000 + clock.slept[0], abs=0.1)  # the client's pause


def test_a_retry_after_beyond_max_retry_after_fails_the_call_at_once():
    img, _ = scene()
    with FakeServer([(429, {"Retry-After": "3600"}, b"{}")]) as srv:
        ed = EDITORS.create("gemini", base_url=srv.url, model="img-test", resolution=16, backoff=0.01)
        t = time.monotonic()
        with pytest.raises(RemoteError, match=r"Retry-After 3600s, longer than the 120s a call waits"):
            ed.edit(img, FactorLibrary.load()["mat_blue"], "overhead", 1, 0)
    assert time.monotonic() - t < 5 and len(srv.requests) == 1


# --- the pipeline's concurrency ---------------------------------------------------------------------
def _run(root, cfg_path, run="run"):
    pipe = Run(RunConfig.load(cfg_path), RunStore.open(root / run), quiet=True, audit=False)
    try:
        return pipe.run()["toy"], pipe
    finally:
        pipe.store.close()


def test_n_calls_in_flight_and_the_same_result_as_one_at_a_time(tmp_path, sets, caplog):
    caplog.set_level(logging.DEBUG)
    with FakeServer([gemini_api], delay=0.05) as srv:
        one, _ = _run(tmp_path, _remote_config(tmp_path, sets, srv.url, concurrency=1, n_per_factor=2,
                                               name="one.toml"), "one")
        n_one, peak_one = len(srv.requests), srv.peak
        srv.peak = 0
        many, pipe = _run(tmp_path, _remote_config(tmp_path, sets, srv.url, concurrency=4, n_per_factor=2,
                                                   name="four.toml"), "four")
    assert peak_one == 1 and srv.peak == 4  # requests in flight: the editor's n candidates included
    assert len(srv.requests) == 2 * n_one == 2 * (8 * 3 + 8)  # 8 cells x 3 candidates, 8 critiques
    assert many["factors"] == one["factors"] and many["tau"] == one["tau"]
    assert pipe.stats["editor_calls"] == 8 and pipe.stats["critic_calls"] == 8
    assert KEY not in caplog.text


def test_requests_per_minute_paces_the_whole_run(tmp_path, sets):
    stamps = []

    def stamped(req):
        if "img-test" in req["path"]:
            stamps.append(time.monotonic())
        return gemini_api(req)

    with FakeServer([stamped]) as srv:
        _run(tmp_path, _remote_config(tmp_path, sets, srv.url, concurrency=8, rpm=1200, n_per_factor=1))
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert len(stamps) == 4 * 3  # 4 cells x 3 candidates, 8 allowed in flight ...
    assert stamps[-1] - stamps[0] >= 0.95 * 11 * 0.05 and min(gaps) >= 0.025  # ... but one start per 0.05 s


def test_remote_backends_run_on_threads_here_even_under_ray(tmp_path, sets):
    cfg = RunConfig.load(_remote_config(tmp_path, sets, "http://127.0.0.1:9", concurrency=None))
    cfg.execution.backend = "ray"
    pipe = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True, audit=False)
    plan = pipe.ctx.calls.call_plan("editor", pipe.ctx.editor, "edit", pipe.ctx.backend_spec("editor", pipe.ctx.editor), cfg.editor)
    assert plan.executor.name == "local" and plan.window == 4  # the gemini editor's own max_concurrency
    assert pipe.ctx.calls._executor is None  # Ray was not even started for them
    cfg = RunConfig.load(_remote_config(tmp_path, sets, "http://127.0.0.1:9", concurrency=8, rpm=90))
    critic = Run(cfg, pipe.store, quiet=True, audit=False).ctx.critic
    assert critic.max_concurrency == 8 and critic._client.pacing.max_in_flight == 8
    assert critic._client.pacing.requests_per_minute == 90
    pipe.store.close()


@pytest.mark.parametrize("table, body, message", [
    ("editor", 'name = "gemini"\nconcurrency = 0', r"'editor.concurrency' must be >= 1, got 0"),
    ("editor", 'name = "gemini"\nconcurrency = 1000', r"'editor.concurrency' must be <= 256"),
    ("critic", 'name = "gemini"\nrequests_per_minute = -5', r"'critic.requests_per_minute' must be a number in \[0.001, 1000000.0\], got -5"),
    ("editor", 'name = "gemini"\nconcurrency = 8\nparams = { max_concurrency = 2 }',
     r"'editor.concurrency' and 'editor.params.max_concurrency' say the same thing"),
])
def test_concurrency_fields_name_themselves(tmp_path, sets, table, body, message):
    kw = {table: body}
    with pytest.raises(ConfigError, match=message):
        RunConfig.load(write_config(tmp_path, sets, **kw))


@pytest.mark.parametrize("body, message", [
    ('name = "procedural"\nconcurrency = 4', r"'editor.concurrency': the editor 'procedural' is a local model"),
    ('name = "procedural"\nrequests_per_minute = 60', r"'editor.requests_per_minute': .* sends no requests"),
])
def test_a_local_model_refuses_concurrency_before_any_work(tmp_path, sets, body, message):
    cfg = RunConfig.load(write_config(tmp_path, sets, editor=body))
    with pytest.raises(ConfigError, match=message):
        check_run(cfg)


@pytest.mark.parametrize("extra, message", [
    ('[execution]\nbackend = "dask"', r"'execution.backend' must be one of local, ray"),
    ('[execution]\naddress = "auto"', r"'execution.address' applies to backend = \"ray\" only"),
    ('[execution]\nbackend = "ray"\naddress = "auto"\nnum_cpus = 2', r"'execution.num_cpus' sizes a Ray instance"),
    ('[execution]\nbackend = "ray"\neditor_gpus = -1', r"'execution.editor_gpus' must be a number in \[0"),
])
def test_execution_fields_name_themselves(tmp_path, sets, extra, message):
    with pytest.raises(ConfigError, match=message):
        RunConfig.load(write_config(tmp_path, sets, extra=extra))


def test_changing_concurrency_keeps_the_run_directory_usable(tmp_path, sets):
    with FakeServer([gemini_api]) as srv:
        _run(tmp_path, _remote_config(tmp_path, sets, srv.url, concurrency=2, n_per_factor=1))
        n = len(srv.requests)
        _run(tmp_path, _remote_config(tmp_path, sets, srv.url, concurrency=6, rpm=6000, n_per_factor=1))
    assert len(srv.requests) == n  # not "another configuration's run": nothing is called again


# --- SIGKILL of `roboart run` while calls are in flight ------------------------------------------
def _roboart_run(cfg, run):
    return roboart_run(cfg, run, env=dict(os.environ, GEMINI_API_KEY=KEY))


@pytest.mark.parametrize("kill_after", [("edit", 12), ("critique", 5)])
def test_sigkill_loses_only_calls_in_flight_and_a_rerun_repeats_none(tmp_path, sets, kill_after):
    kind, count = kill_after
    concurrency, n = 4, 3
    with FakeServer([gemini_api], delay=0.05) as srv:
        cfg = _remote_config(tmp_path, sets, srv.url, concurrency=concurrency)
        child = _roboart_run(cfg, tmp_path / "run")
        deadline = time.monotonic() + 60
        while _kinds(srv.replied).count(kind) < count:
            assert child.poll() is None, f"child ended early: {child.communicate()}"
            assert time.monotonic() < deadline, "the child made too few calls"
            time.sleep(0.005)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(30)
        while srv.in_flight:  # the dead child's requests in flight end at the server
            time.sleep(0.01)
        replied = _kinds(srv.replied)
        with RunStore.open(tmp_path / "run") as store:
            assert store.check_integrity() == []
            edits = [(r["seed"]) for r in store._query("SELECT seed FROM edits")]
            n_decisions = store.counts()["decisions"]
        assert 1 <= len(edits) < 16
        lost = replied.count("edit") - n * len(edits)  # answered but not stored: they were in flight
        assert 0 <= lost <= concurrency * n
        assert 0 <= replied.count("critique") - n_decisions <= concurrency

        before = len(srv.requests)
        rerun = _roboart_run(cfg, tmp_path / "run")
        out, err = rerun.communicate(timeout=120)
        assert rerun.returncode == 0, err.decode()
        again = srv.requests[before:]
        assert _kinds(again).count("edit") == n * (16 - len(edits))  # the stored edits are not asked again
        assert _kinds(again).count("critique") == 16 - n_decisions  # nor the stored verdicts
        seeds = {json.loads(r["body"])["generationConfig"]["seed"] for r in again if "img-test" in r["path"]}
        assert seeds.isdisjoint({(s * 1000 + i) % 2 ** 31 for s in edits for i in range(n)})

        resumed = json.loads((tmp_path / "run" / "predictions.json").read_text())["policies"]["toy"]
        whole, _ = _run(tmp_path, cfg, "uninterrupted")
    assert resumed["factors"] == whole["factors"] and resumed["tau"] == whole["tau"]
    assert KEY not in out.decode() + err.decode()

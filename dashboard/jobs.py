"""Background work and re-render bookkeeping, so that the page stays responsive.

- :class:`JobRunner` — runs jobs (a factor's pipeline run, overrides re-scored) one at a time on
  one worker thread, by priority (``submit(..., priority=)``: lower first; equal ones in
  submission order): a prompt typed while the background fill runs (priority
  ``BACKGROUND``) goes before the fill's queued factors, and the fill's running factor steps
  aside at its next progress report (it is queued again and resumes from the run store's
  cache: nothing it finished is redone). Each job's :class:`JobStatus` is queued, running,
  done or failed, with progress. A failure the user can fix is one line on stderr, a bug a
  traceback; the run store keeps whatever a job finished before it failed.
- :class:`DirtyFlags` — which panels must be re-rendered (callbacks mark, the render loop takes).
"""
from __future__ import annotations

import heapq
import itertools
import sys
import threading
import time
import traceback
from concurrent.futures import Future
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from typing import Any, Callable

FOREGROUND = 0  # what a user asked for now (a typed prompt, the Run button)
BACKGROUND = 10  # the background fill: steps aside for anything more urgent

from roboart.core.errors import RoboartError
from roboart.core.secrets import redact


@dataclass
class JobStatus:
    name: str
    state: str = "queued"  # queued | running | done | failed
    progress: float = 0.0  # 0..1
    message: str = ""
    started: float | None = None
    finished: float | None = None


class JobStopped(RoboartError):
    """Raised into a running job at its next progress report once the dashboard stops."""


class JobYielded(RoboartError):
    """Raised into a running background job at its next progress report when a more urgent job
    waits: the job is queued again (the run store keeps what it finished)."""


class _PriorityWorker:
    """One thread running submitted callables by (priority, submission order)."""

    def __init__(self, name: str) -> None:
        self._heap: list[tuple[int, int, Future, Callable[[], Any]]] = []
        self._cv = threading.Condition()
        self._seq = itertools.count()
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, priority: int, fn: Callable[[], Any], order: int | None = None) -> tuple[Future, int]:
        """Queue ``fn``; ``order``: its place among equal priorities (a job queued again keeps its own)."""
        fut: Future = Future()
        with self._cv:
            if self._closed:
                raise RuntimeError("the job worker is shut down")
            order = next(self._seq) if order is None else order
            heapq.heappush(self._heap, (int(priority), order, fut, fn))
            self._cv.notify()
        return fut, order

    def next_order(self) -> int:
        with self._cv:
            return next(self._seq)

    def best_waiting(self) -> int | None:
        """The most urgent priority waiting (None: nothing waits)."""
        with self._cv:
            live = [p for p, _, f, _ in self._heap if not f.cancelled()]
            return min(live) if live else None

    def _loop(self) -> None:
        while True:
            with self._cv:
                while not self._heap and not self._closed:
                    self._cv.wait()
                if not self._heap:
                    return
                _, _, fut, fn = heapq.heappop(self._heap)
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)

    def shutdown(self) -> None:
        with self._cv:
            self._closed = True
            for _, _, fut, _ in self._heap:
                fut.cancel()
            self._heap.clear()
            self._cv.notify_all()


class JobRunner:
    """Runs jobs one at a time; ``fn(on_progress)`` with ``on_progress(stage, done, total)``.

    ``on_progress`` has the pipeline's ProgressCallback shape (stage name, items done, items total).
    ``on_done(status)`` runs on the worker before the job counts as finished (e.g. a model reload).
    """

    def __init__(self, on_change: Callable[[JobStatus], None] | None = None) -> None:
        self.on_change = on_change or (lambda s: None)
        self.jobs: dict[str, JobStatus] = {}
        self._pool = _PriorityWorker("roboart-jobs")
        self._futures: dict[str, Future] = {}
        self._lock = threading.Lock()
        self._stopping = threading.Event()

    def submit(self, name: str, fn: Callable[[Callable[..., None]], Any],
               on_done: Callable[[JobStatus], None] | None = None, priority: int = FOREGROUND) -> JobStatus:
        """Queue ``fn(on_progress)``; ``priority``: lower runs first (FOREGROUND, BACKGROUND).
        A running job of a higher number steps aside for it at its next progress report (a
        background job must resume from the cache: the fill's pipeline runs do)."""
        with self._lock:
            cur = self.jobs.get(name)
            if cur is not None and cur.state in ("queued", "running"):
                return cur  # already on its way: a second click must not run it twice
            status = JobStatus(name)
            if self._stopping.is_set():
                status.state, status.message = "failed", "not started: the dashboard is stopping"
                self.jobs[name] = status
                return status
            self.jobs[name] = status
            self._queue(status, fn, on_done, priority)
        self.on_change(status)
        return status

    def _queue(self, status: JobStatus, fn: Callable, on_done: Callable | None, priority: int,
               order: int | None = None) -> None:
        order = self._pool.next_order() if order is None else order
        future, _ = self._pool.submit(priority, lambda: self._run(status, fn, on_done, priority, order), order)
        self._futures[status.name] = future
        future.add_done_callback(_report_crash)

    @property
    def busy(self) -> bool:
        return any(s.state in ("queued", "running") for s in self.jobs.values())

    def wait(self, timeout: float = 60.0) -> bool:
        """Block until every job submitted so far (and any their on_done submitted) has finished."""
        end = time.time() + timeout
        while time.time() < end:
            with self._lock:
                pending = [f for f in self._futures.values() if not f.done()]
            if not pending:
                break
            wait_futures(pending, timeout=max(end - time.time(), 0.0))
        return not self.busy

    def shutdown(self) -> None:
        """Stop: queued jobs are dropped, the running one stops at its next progress report (what
        it finished stays in the run store), and the worker ends, so that exiting does not wait
        for the queue."""
        self._stopping.set()
        with self._lock:
            for name, future in self._futures.items():
                if future.cancel():
                    st = self.jobs[name]
                    st.state, st.message, st.finished = "failed", "not started: the dashboard stopped", time.time()
        self._pool.shutdown()

    def _run(self, status: JobStatus, fn: Callable, on_done: Callable | None, priority: int = FOREGROUND,
             order: int | None = None) -> None:
        status.state, status.started = "running", status.started or time.time()
        self.on_change(status)

        def on_progress(stage: str = "", done: float = 0, total: float | None = None) -> None:
            if self._stopping.is_set():
                raise JobStopped("stopped: the dashboard is stopping")
            waiting = self._pool.best_waiting()
            if waiting is not None and waiting < priority:
                raise JobYielded(f"paused for a more urgent job ({stage}: {int(done)}/{int(total or 0)})")
            frac = float(done) / total if total else 0.0
            status.progress = min(max(frac, 0.0), 1.0)
            status.message = f"{stage}: {int(done)}/{int(total or 0)}" if stage else status.message
            self.on_change(status)

        state, message = "done", ""
        try:
            fn(on_progress)
        except JobYielded as exc:  # queued again behind the urgent job; resumes from the cache
            with self._lock:
                if not self._stopping.is_set():
                    status.state, status.message = "queued", str(exc)
                    self._queue(status, fn, on_done, priority, order)  # first among its equals again
                    self.on_change(status)
                    return
            state, message = "failed", "not finished: the dashboard stopped"
        except JobStopped as exc:
            state, message = "failed", str(exc)
        except Exception as exc:  # shown in the UI; the run store keeps all finished work
            state, message = "failed", f"{type(exc).__name__}: {exc}"
            if isinstance(exc, RoboartError):  # the user's to fix (e.g. the run is in use): one line
                print(f"roboart dashboard: job {status.name!r} failed: {redact(str(exc))}", file=sys.stderr, flush=True)
            else:  # a bug: the traceback helps whoever reports it
                traceback.print_exc()
        if on_done is not None:  # e.g. reload the model: done before the job counts as finished
            try:
                on_done(status)
            except Exception:
                traceback.print_exc()
        status.state = state
        status.progress = 1.0 if state == "done" else status.progress
        status.message = message or status.message or "done"
        status.finished = time.time()
        self.on_change(status)


def _report_crash(future: Future) -> None:
    """A bug outside the job itself (e.g. in ``on_change``) would otherwise vanish in the future."""
    if not future.cancelled() and future.exception() is not None:
        exc = future.exception()
        traceback.print_exception(type(exc), exc, exc.__traceback__)


class DirtyFlags:
    """A thread-safe set of panel names to re-render; callbacks mark, the render loop takes."""

    def __init__(self) -> None:
        self._names: set[str] = set()
        self._lock = threading.Lock()
        self.event = threading.Event()

    def mark(self, *names: str) -> None:
        with self._lock:
            self._names.update(names)
        self.event.set()

    def take(self) -> set[str]:
        with self._lock:
            names, self._names = self._names, set()
            self.event.clear()
        return names

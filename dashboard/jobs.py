"""Background work and re-render bookkeeping, so that the page stays responsive.

- :class:`JobRunner` — runs jobs (a factor's pipeline run, overrides re-scored) one at a time on a
  ``concurrent.futures`` single-worker pool; each job's :class:`JobStatus` is queued, running,
  done or failed, with progress. A failure the user can fix is one line on stderr, a bug a
  traceback; the run store keeps whatever a job finished before it failed.
- :class:`DirtyFlags` — which panels must be re-rendered (callbacks mark, the render loop takes).
"""
from __future__ import annotations

import sys
import threading
import time
import traceback
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from typing import Any, Callable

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


class JobRunner:
    """Runs jobs one at a time; ``fn(on_progress)`` with ``on_progress(stage, done, total)``.

    ``on_progress`` has the pipeline's ProgressCallback shape (stage name, items done, items total).
    ``on_done(status)`` runs on the worker before the job counts as finished (e.g. a model reload).
    """

    def __init__(self, on_change: Callable[[JobStatus], None] | None = None) -> None:
        self.on_change = on_change or (lambda s: None)
        self.jobs: dict[str, JobStatus] = {}
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="roboart-jobs")
        self._futures: dict[str, Future] = {}
        self._lock = threading.Lock()
        self._stopping = threading.Event()

    def submit(self, name: str, fn: Callable[[Callable[..., None]], Any],
               on_done: Callable[[JobStatus], None] | None = None) -> JobStatus:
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
            future = self._pool.submit(self._run, status, fn, on_done)
            self._futures[name] = future
        future.add_done_callback(_report_crash)
        self.on_change(status)
        return status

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
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _run(self, status: JobStatus, fn: Callable, on_done: Callable | None) -> None:
        status.state, status.started = "running", time.time()
        self.on_change(status)

        def on_progress(stage: str = "", done: float = 0, total: float | None = None) -> None:
            if self._stopping.is_set():
                raise JobStopped("stopped: the dashboard is stopping")
            frac = float(done) / total if total else 0.0
            status.progress = min(max(frac, 0.0), 1.0)
            status.message = f"{stage}: {int(done)}/{int(total or 0)}" if stage else status.message
            self.on_change(status)

        state, message = "done", ""
        try:
            fn(on_progress)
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

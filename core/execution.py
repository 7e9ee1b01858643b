"""Where many calls run at once: one executor contract, with threads here or tasks on Ray.

Every stage that fans work out (editing, critique, embedding) uses the same contract::

    calls = executor.map_unordered(fn, items, window=8)
    with calls:
        for item, outcome in calls:          # in completion order, in the caller's thread
            if outcome.ok: commit(item, outcome.value)
            ...
            calls.cancel()                   # no new call starts; those in flight still arrive

``fn(item)`` runs elsewhere (a worker thread, a Ray task) and *returns* its result; only the caller
writes anything (the run store has one writer: the thread that iterates). At most ``window`` calls
are in flight, and ``items`` is read lazily, one item each time a call finishes, so a stage's
memory stays at ``window`` items however long the run. A call's exception is its outcome
(``outcome.error``), never raised by the iteration: the caller decides what stops the run.

* :class:`LocalExecutor`: ``window`` threads of this process (``window=1``: in the calling thread,
  in order, no thread at all: what a local model gets). For calls that wait on a server.
* :class:`ProcessExecutor`: ``workers`` processes of this machine (for CPU-bound local models:
  the GIL runs threads one at a time), ``fn`` and ``items`` pickled.
* :class:`RayExecutor`: each call a Ray task (``pip install 'roboart[ray]'``), ``fn`` and ``items``
  pickled to the workers; ``TaskResources`` asks Ray for CPUs / GPUs per task. ``ray`` is
  imported only when one is made.
"""
from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Callable, Generic, Iterable, TypeVar

from .errors import RoboartError
from .registry import require_package

T = TypeVar("T")


class ExecutionError(RoboartError):
    """An executor that cannot run here (Ray missing, no cluster at the address, a call that cannot
    be sent to a worker)."""


class TaskLost(RoboartError):
    """A call whose worker died before it answered (killed, out of memory): its result never came."""


@dataclass(frozen=True)
class Outcome:
    """What one call gave: its ``value``, or the ``error`` it raised (then ``value`` is None)."""

    value: Any = None
    error: BaseException | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass(frozen=True)
class TaskResources:
    """What one call needs from a Ray worker (ignored by the local executor)."""

    num_cpus: float = 1.0  # one core per task: the local models are single-threaded per call
    num_gpus: float = 0.0  # 0: no GPU; 1 for a GPU editor, 0.5 to share one GPU between two tasks


class Completions(ABC, Generic[T]):
    """The finished calls of one ``map_unordered``: an iterator of (item, Outcome) and a context manager."""

    def __init__(self, fn: Callable[[T], Any], items: Iterable[T], window: int) -> None:
        self._fn, self._items, self._window = fn, iter(items), max(1, int(window))
        self._cancelled = False
        self._exhausted = False

    def cancel(self) -> None:
        """Start no further call; the calls in flight still arrive through the iteration."""
        self._cancelled = True

    @property
    @abstractmethod
    def in_flight(self) -> int:
        """Calls started whose outcome has not been yielded yet."""

    def _next_item(self) -> tuple[bool, Any]:
        """(True, item) or (False, None) once the items are used up or the calls cancelled."""
        if self._cancelled or self._exhausted:
            return False, None
        try:
            return True, next(self._items)
        except StopIteration:
            self._exhausted = True
            return False, None

    def __iter__(self) -> "Completions[T]":
        return self

    @abstractmethod
    def __next__(self) -> tuple[T, Outcome]: ...

    def close(self) -> None:
        """Cancel what has not started; calls in flight are abandoned (their outcomes are not read)."""
        self.cancel()

    def __enter__(self) -> "Completions[T]":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Executor(ABC):
    """Runs ``fn`` over ``items``, ``window`` calls at a time, yielding outcomes as calls finish."""

    name = "executor"

    @abstractmethod
    def map_unordered(self, fn: Callable[[T], Any], items: Iterable[T], *, window: int = 1,
                      resources: TaskResources | None = None) -> Completions[T]:
        """(item, Outcome) per item, in completion order (see the module docstring)."""

    def default_window(self) -> int:
        """Calls in flight when a stage names no number of its own."""
        return 1


# --- this process ------------------------------------------------------------------------------
class _Inline(Completions[T]):
    """``window == 1`` here: each call in the calling thread when the iteration asks for it."""

    in_flight = 0

    def __next__(self) -> tuple[T, Outcome]:
        more, item = self._next_item()
        if not more:
            raise StopIteration
        try:
            return item, Outcome(self._fn(item))
        except Exception as exc:
            return item, Outcome(error=exc)


class _Windowed(Completions[T]):
    """Keeps up to ``window`` calls running elsewhere, each under the handle ``_start`` returns."""

    def __init__(self, fn: Callable[[T], Any], items: Iterable[T], window: int) -> None:
        super().__init__(fn, items, window)
        self._running: dict[Any, Any] = {}  # handle -> item, in start order

    @property
    def in_flight(self) -> int:
        return len(self._running)

    @abstractmethod
    def _start(self, item: T) -> Any:
        """Start one call; its handle (a Future, a Ray ObjectRef)."""

    def _fill(self) -> None:
        while len(self._running) < self._window:
            more, item = self._next_item()
            if not more:
                return
            self._running[self._start(item)] = item


class _Futures(_Windowed[T]):
    """Calls as ``concurrent.futures`` Futures, handed back as they finish (submission order among ties)."""

    def __init__(self, fn: Callable[[T], Any], items: Iterable[T], window: int) -> None:
        super().__init__(fn, items, window)
        self._done: deque[Future] = deque()

    def _all_answered(self) -> None:
        """Every call answered and no item left (before StopIteration)."""

    def _outcome(self, fut: Future, exc: BaseException | None) -> Outcome:
        return Outcome(error=exc) if exc is not None else Outcome(fut.result())

    def __next__(self) -> tuple[T, Outcome]:
        self._fill()
        if not self._done:
            if not self._running:
                self._all_answered()
                raise StopIteration
            finished, _ = wait(list(self._running), return_when=FIRST_COMPLETED)
            self._done.extend(f for f in self._running if f in finished)  # submission order among ties
        fut = self._done.popleft()
        item = self._running.pop(fut)
        return item, self._outcome(fut, fut.exception())


class _Threads(_Futures[T]):
    """Up to ``window`` calls on worker threads; outcomes handed back in the iterating thread."""

    def __init__(self, fn: Callable[[T], Any], items: Iterable[T], window: int) -> None:
        super().__init__(fn, items, window)
        self._pool = ThreadPoolExecutor(self._window, thread_name_prefix="roboart-call")

    def _start(self, item: T) -> Future:
        return self._pool.submit(self._fn, item)

    def _all_answered(self) -> None:
        self._pool.shutdown(wait=False)

    def close(self) -> None:
        super().close()
        # queued calls are dropped; a running one finishes on its thread, unread (nothing waits for it)
        self._pool.shutdown(wait=False, cancel_futures=True)


class LocalExecutor(Executor):
    """Calls in this process: ``window`` threads (for calls that wait on a server), or, with
    ``window=1``, each call in the calling thread in item order (what a local model gets)."""

    name = "local"

    def map_unordered(self, fn: Callable[[T], Any], items: Iterable[T], *, window: int = 1,
                      resources: TaskResources | None = None) -> Completions[T]:
        return _Inline(fn, items, 1) if int(window) <= 1 else _Threads(fn, items, window)


# --- worker processes of this machine ---------------------------------------------------------
class _Processes(_Futures[T]):
    """Up to ``window`` calls on a :class:`ProcessExecutor`'s worker processes (pool kept between maps)."""

    def __init__(self, executor: "ProcessExecutor", fn: Callable[[T], Any], items: Iterable[T], window: int) -> None:
        super().__init__(fn, items, window)
        self._executor = executor

    def _start(self, item: T) -> Future:
        return self._executor.pool().submit(self._fn, item)

    def _outcome(self, fut: Future, exc: BaseException | None) -> Outcome:
        if exc is not None and type(exc).__name__ == "BrokenProcessPool":
            self._executor.discard()  # a worker died (killed, out of memory): the next map starts a new pool
            return Outcome(error=TaskLost("a worker process died before it answered"))
        return super()._outcome(fut, exc)

    def close(self) -> None:
        super().close()
        for fut in self._running:  # not started yet: dropped; running ones finish, unread
            fut.cancel()


PARENT_POLL_S = 0.5  # how often a worker looks whether the process that started its pool still runs


def process_alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped by its parent, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a process of another user took the pid: ours is gone
        return False
    try:  # Linux: the state after the command's closing parenthesis; Z (zombie) or X (dead)
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in (b"Z", b"X")


def exit_with_parent(parent: int) -> None:
    """A pool worker's initializer: the worker exits as soon as ``parent`` (the process that
    started the pool) is gone. A run killed with SIGKILL then leaves no worker behind
    (multiprocessing's own workers block on their queue for ever, and keep the forkserver and the
    killed run's stdout and stderr open with them: whoever waits for those pipes waits for ever)."""

    def watch() -> None:
        while process_alive(parent):
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="roboart-parent-watch", daemon=True).start()


class ProcessExecutor(Executor):
    """Calls on ``workers`` processes of this machine, for CPU-bound local models (the GIL runs
    threads one at a time). ``fn`` and items are pickled; ``fn`` must be importable by reference
    (a module-level function, or an object of such a class). The pool is started on first use with
    the ``forkserver`` method (no fork of a process that runs torch or threads), ``preload`` modules
    imported once in the server, and kept for the next maps (its start costs about a second)."""

    name = "processes"

    def __init__(self, workers: int, preload: Iterable[str] = ()) -> None:
        self.workers = max(1, int(workers))
        self.preload = list(preload)
        self._pool: Any = None
        self._lock = threading.Lock()

    def pool(self) -> Any:
        with self._lock:
            if self._pool is None:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                ctx = multiprocessing.get_context("forkserver")
                ctx.set_forkserver_preload(self.preload)
                self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=exit_with_parent,
                                                 initargs=(os.getpid(),))
            return self._pool

    def discard(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def map_unordered(self, fn: Callable[[T], Any], items: Iterable[T], *, window: int | None = None,
                      resources: TaskResources | None = None) -> Completions[T]:
        return _Processes(self, fn, items, window or self.default_window())

    def default_window(self) -> int:
        """Twice the workers: every worker busy, with its next call already pickled and queued."""
        return 2 * self.workers


# --- Ray ---------------------------------------------------------------------------------------
def _apply(fn: Callable[[Any], Any], item: Any) -> Any:
    """The Ray task: one call of ``fn`` on a worker (``fn`` arrives once per map, through the object store)."""
    return fn(item)


class _RayTasks(_Windowed[T]):
    def __init__(self, executor: "RayExecutor", fn: Callable[[T], Any], items: Iterable[T], window: int,
                 resources: TaskResources) -> None:
        super().__init__(fn, items, window)
        self._ray = executor.ray
        try:  # pickled here first: Ray's own error on failure is a page long
            executor.ray.cloudpickle.dumps(fn)
        except Exception as exc:  # a backend holding a lock, a socket or a secret does not pickle
            why = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
            raise ExecutionError(f"cannot send {_describe(fn)} to Ray workers ({why}); name the backend in "
                                 f"the run config instead of passing an object") from None
        self._fn_ref = self._ray.put(fn)
        self._task = executor.task.options(num_cpus=resources.num_cpus, num_gpus=resources.num_gpus)

    def _start(self, item: T) -> Any:
        return self._task.remote(self._fn_ref, item)

    def __next__(self) -> tuple[T, Outcome]:
        self._fill()
        if not self._running:
            raise StopIteration
        ready, _ = self._ray.wait(list(self._running), num_returns=1)
        ref = ready[0]
        item = self._running.pop(ref)
        exceptions = self._ray.exceptions
        try:
            return item, Outcome(self._ray.get(ref))
        except exceptions.RayTaskError as exc:  # the call raised: hand back its own exception
            cause = getattr(exc, "cause", None)
            return item, Outcome(error=cause if isinstance(cause, BaseException) else exc)
        except exceptions.RayError as exc:  # the worker died, the object was lost, ...
            return item, Outcome(error=TaskLost(f"a Ray worker was lost before it answered ({type(exc).__name__})"))

    def close(self) -> None:
        super().close()
        for ref in list(self._running):  # unread: let Ray stop them instead of finishing for nobody
            with contextlib.suppress(Exception):
                self._ray.cancel(ref)
        self._running.clear()


class RayExecutor(Executor):
    """Each call a Ray task. ``address``: None starts (or reuses) a Ray instance in this process
    with ``num_cpus`` / ``num_gpus``; ``"auto"`` or ``"ray://host:10001"`` joins a running cluster."""

    name = "ray"
    _init_lock = threading.Lock()

    def __init__(self, address: str | None = None, num_cpus: int | None = None, num_gpus: int | None = None) -> None:
        self.ray = require_package("ray", "ray")
        with self._init_lock:
            if not self.ray.is_initialized():
                kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING}
                if address:
                    kwargs["address"] = address
                else:
                    kwargs.update(num_cpus=num_cpus, num_gpus=num_gpus)
                try:
                    self.ray.init(**kwargs)
                except (ConnectionError, RuntimeError, ValueError) as exc:
                    where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
                    raise ExecutionError(f"cannot start or join {where}: {' '.join(str(exc).split())[:300]}") from None
        self.task = self.ray.remote(_apply)

    def map_unordered(self, fn: Callable[[T], Any], items: Iterable[T], *, window: int | None = None,
                      resources: TaskResources | None = None) -> Completions[T]:
        return _RayTasks(self, fn, items, window or self.default_window(), resources or TaskResources())

    def default_window(self) -> int:
        """Twice the cluster's CPUs: every worker busy, with the next call already on its way."""
        cpus = int(self.ray.cluster_resources().get("CPU", 1))
        return max(2, 2 * cpus)


def _describe(fn: Any) -> str:
    return getattr(fn, "describe", None) or getattr(fn, "__qualname__", None) or type(fn).__name__

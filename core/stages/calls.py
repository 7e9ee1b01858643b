"""How a stage's backend calls run: which executor, how many at once, what a worker is sent.

The rule, one for every stage (edit, critique, embed):

* a **remote** backend (``remote = True``: the HTTP editors and critics) runs on threads of this
  process, ``[editor] concurrency`` of them (default: its ``max_concurrency``), whatever
  ``[execution] backend`` says: its calls wait on a server, its API key is in this process's
  environment only, and one client paces every request (requests per minute, Retry-After);
* a **local** model (procedural, diffusers, heuristic, transformers, embedders) runs one call at a
  time in this process with ``backend = "local"`` (a model is not thread-safe), or as Ray tasks with ``backend = "ray"``, ``concurrency`` in flight (default: twice the cluster's
  CPUs), each asking Ray for ``execution.<stage>_gpus`` GPUs;
* except: a local editor *and* critic built from the config, with ``backend = "local"``, edit and
  judge each cell in one call on worker processes of this machine (:func:`worker_count`, one per
  core; ``$ROBOART_WORKERS`` = 1 turns them off), because editing and critique are CPU-bound
  numpy code that threads would run one at a time (core/stages/fused.py, ``EditAndJudge``).

A Ray worker builds a backend named in the config itself (:class:`BackendSpec`: the class, pickled
by reference, and its parameters; built once per worker process); a backend object passed to the
run is pickled and sent instead. Either way the worker only returns results: the run's
thread commits them to the run store.

Inputs: the config's ``[execution]`` table, the run's worker count, a stage's backend and its
config table. Outputs: the :class:`CallPlan` of the stage's calls (executor, window, resources).
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from ..cachekeys import canonical_json
from ..config import BackendConfig, ConfigError, ExecutionConfig
from ..execution import Completions, Executor, LocalExecutor, ProcessExecutor, RayExecutor, TaskResources

_BUILT: dict[str, Any] = {}  # in a worker: the backends built there, by class and parameters
_BUILT_LOCK = threading.Lock()


@dataclass(frozen=True)
class BackendSpec:
    """A backend a worker builds for itself: its class and its constructor's parameters."""

    cls: type
    params: Mapping[str, Any] = field(default_factory=dict)

    def build(self) -> Any:
        key = canonical_json([self.cls.__module__, self.cls.__qualname__, dict(self.params)])
        with _BUILT_LOCK:
            if key not in _BUILT:
                _BUILT[key] = self.cls(**self.params)
            return _BUILT[key]


@dataclass(frozen=True)
class BackendCall:
    """``backend.<method>(*args)`` for an executor; ``backend`` is the object or a BackendSpec."""

    backend: Any
    method: str
    describe: str = "a backend"

    def __call__(self, item: tuple[Any, tuple]) -> Any:
        """``item`` is (the caller's tag, the call's arguments); the tag stays with the caller."""
        backend = self.backend.build() if isinstance(self.backend, BackendSpec) else self.backend
        return getattr(backend, self.method)(*item[1])


@dataclass
class CallPlan:
    """One stage's calls: executor, function, calls in flight, resources per Ray task."""

    executor: Executor
    fn: BackendCall
    window: int
    resources: TaskResources

    def map(self, items: Iterable[tuple[Any, tuple]]) -> Completions:
        """(tag, args) items -> ((tag, args), Outcome) as the calls finish (core/execution.py)."""
        return self.executor.map_unordered(self.fn, items, window=self.window, resources=self.resources)


def is_remote(backend: Any) -> bool:
    return bool(getattr(backend, "remote", False))


def check_concurrency(where: str, what: str, backend: Any, cfg: BackendConfig, execution: ExecutionConfig) -> None:
    """Refuse ``concurrency`` / ``requests_per_minute`` a backend cannot use (``backend``: its class
    or object; ``where``: "editor" or "critic", the config table; ``what``: its name in messages)."""
    if is_remote(backend):
        return
    if cfg.requests_per_minute is not None:
        raise ConfigError(f"config field '{where}.requests_per_minute': {what} is a local model; it sends "
                          f"no requests to pace")
    if cfg.concurrency is not None and cfg.concurrency > 1 and execution.backend == "local":
        raise ConfigError(f"config field '{where}.concurrency': {what} is a local model, run one call at a "
                          f"time in this process (it is not thread-safe); concurrency is for remote (HTTP) "
                          f"backends, or set [execution] backend = \"ray\" to run it as Ray tasks")


def backend_params(cls: type, cfg: BackendConfig) -> dict[str, Any]:
    """The constructor parameters of a configured backend: its params, plus the table's
    ``concurrency`` / ``requests_per_minute`` for a remote backend (its max_concurrency / pace)."""
    params = dict(cfg.params)
    if is_remote(cls):
        if cfg.concurrency is not None:
            params["max_concurrency"] = cfg.concurrency
        if cfg.requests_per_minute is not None:
            params["requests_per_minute"] = cfg.requests_per_minute
    return params


def worker_count() -> int:
    """Worker processes for CPU-bound local editing and critique: ``$ROBOART_WORKERS`` if set
    (0 or 1: none, everything in this process), else the cores this process may use (a 2-core
    machine edits two cells at once; the GIL would run threads one at a time)."""
    raw = os.environ.get("ROBOART_WORKERS", "").strip()
    if raw:
        try:
            return max(0, int(raw))
        except ValueError:
            raise ConfigError(f"environment variable ROBOART_WORKERS must be an integer, got {raw!r}") from None
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


_POOLS: dict[int, ProcessExecutor] = {}  # one pool per worker count, kept for the process's later runs
_POOLS_LOCK = threading.Lock()


def shared_pool(workers: int) -> ProcessExecutor | None:
    """The process's pool of ``workers`` processes (started on first use), None for fewer than 2."""
    if workers < 2:
        return None
    with _POOLS_LOCK:
        if workers not in _POOLS:
            _POOLS[workers] = ProcessExecutor(workers, preload=["roboart.core.stages.fused"])
        return _POOLS[workers]


class Calls:
    """A run's executor and each stage's :class:`CallPlan` (``RunContext.calls``). Inputs: the
    config's ``[execution]`` table and the run's worker count (None: :func:`worker_count`)."""

    _LOCAL = LocalExecutor()

    def __init__(self, execution: ExecutionConfig, workers: int | None = None) -> None:
        self.execution, self.workers = execution, workers
        self._executor: Executor | None = None  # [execution]'s, made on first use

    def worker_pool(self) -> ProcessExecutor | None:
        """The worker processes that edit and judge cells (:func:`worker_count`), or None."""
        return shared_pool(worker_count() if self.workers is None else int(self.workers))

    @property
    def executor(self) -> Executor:
        """``[execution]``'s executor, made on first use (Ray is imported, started or joined then)."""
        if self._executor is None:
            ex = self.execution
            self._executor = (RayExecutor(ex.address, ex.num_cpus, ex.num_gpus) if ex.backend == "ray"
                              else self._LOCAL)
        return self._executor

    def call_plan(self, stage: str, backend: Any, method: str, spec: BackendSpec | None,
                  cfg: BackendConfig | None = None) -> CallPlan:
        """How ``backend.<method>`` calls of ``stage`` ("editor", "critic" or "embedder") run.
        ``spec``: how a worker builds it (None: send the object); ``cfg``: its config table."""
        execution = self.execution
        cfg = cfg or BackendConfig(getattr(backend, "name", stage))
        what = f"the {stage} {getattr(backend, 'name', type(backend).__name__)!r}"
        if stage in ("editor", "critic"):
            check_concurrency(stage, what, backend, cfg, execution)
        if is_remote(backend):
            window = cfg.concurrency or int(getattr(backend, "max_concurrency", 1) or 1)
            return CallPlan(self._LOCAL, BackendCall(backend, method, what), window, TaskResources())
        if execution.backend == "ray":
            executor = self.executor
            gpus = float(getattr(execution, f"{stage}_gpus"))
            return CallPlan(executor, BackendCall(spec or backend, method, what),
                            cfg.concurrency or executor.default_window(), TaskResources(num_gpus=gpus))
        return CallPlan(self._LOCAL, BackendCall(backend, method, what), 1, TaskResources())

"""Episodes and rollouts: a controller acting in the cell, success rates with Wilson intervals.

Controller protocol: ``reset(seed) -> None`` and ``act(obs) -> dict`` where the dict is

* ``{"type": "chunk", "actions": (T, 5) array}``: executed open loop for T env steps, then re-queried;
* ``{"type": "waypoint", "pose": (4,) [x, y, z, yaw], "gripper": float}``: the cell's planner moves
  there (at most ``config.waypoint_max_steps`` steps), applies the gripper command, then re-queries.

Either dict may carry ``"mode"`` (0 free space / 1 near the object), recorded in trajectories. A
controller with a ``bind(cell)`` method gets the cell before ``reset`` (the scripted demonstrator
reads privileged state through it). An episode ends at success, after ``config.max_queries``
queries (the paper's 30) or after ``config.max_steps`` env steps, whichever comes first.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol

import numpy as np

from roboart.core.errors import RoboartError
from roboart.core.observations import Observation
from roboart.core.predict import wilson_interval  # noqa: F401  (re-exported by roboart.sim)

from .config import CellConfig, SimError
from .planner import reached, waypoint_action

NEAR_XY, NEAR_Z = 0.06, 0.1  # closeness heuristic for the mode label of chunk actions


class Controller(Protocol):
    def reset(self, seed: int) -> None: ...

    def act(self, obs: Observation) -> dict: ...


@dataclass
class EpisodeResult:
    success: bool
    steps: int
    first_observation: Observation | None = None
    queries: int = 0
    trajectory: dict[str, Any] | None = None  # with record=True: the arrays of a training episode


def load_controller(spec: str) -> Controller:
    """``"scripted"`` -> the demonstrator; a path -> ``roboart.sim.policies.load_policy(path)``."""
    if spec == "scripted":
        from .demonstrator import ScriptedController

        return ScriptedController()
    if not spec or not Path(spec).exists():
        raise SimError(f"unknown policy {spec!r}: use 'scripted' or the path of a policy checkpoint")
    try:
        from roboart.sim.policies import load_policy
    except ModuleNotFoundError as exc:
        raise RoboartError(f"cannot load policy {spec!r}: the sample policies (roboart.sim.policies) are not "
                           f"installed ({exc.name} is missing)") from None
    return load_policy(spec)


def _mode_label(cell) -> int:
    tgt = cell.layout.target_object
    pos = cell.p.getBasePositionAndOrientation(tgt.body)[0]
    near = math.hypot(cell.pose[0] - pos[0], cell.pose[1] - pos[1]) <= NEAR_XY and \
        cell.pose[2] <= cell.target_top() + NEAR_Z
    return int(near or cell.attached is not None)


class _Recorder:
    def __init__(self) -> None:
        self.rows: dict[str, list] = {k: [] for k in ("overhead", "wrist", "proprio", "action", "waypoint", "mode")}

    def add(self, obs: Observation, action: np.ndarray, waypoint: np.ndarray, mode: int) -> None:
        self.rows["overhead"].append(obs.images["overhead"])
        self.rows["wrist"].append(obs.images["wrist"])
        self.rows["proprio"].append(obs.proprio.astype(np.float32))
        self.rows["action"].append(np.asarray(action, dtype=np.float32))
        self.rows["waypoint"].append(np.asarray(waypoint, dtype=np.float32))
        self.rows["mode"].append(mode)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"overhead": np.stack(self.rows["overhead"]).astype(np.uint8),
                "wrist": np.stack(self.rows["wrist"]).astype(np.uint8),
                "proprio": np.stack(self.rows["proprio"]).astype(np.float32),
                "action": np.stack(self.rows["action"]).astype(np.float32),
                "waypoint": np.stack(self.rows["waypoint"]).astype(np.float32),
                "mode": np.asarray(self.rows["mode"], dtype=np.int8)}


def run_episode(controller: Controller, factor: str, seed: int, config: CellConfig | None = None,
                save_first_frame: bool = False, cell=None, record: bool = False,
                realisations=None) -> EpisodeResult:
    """Run one episode of ``controller`` under ``factor`` with ``seed``; a cell may be reused."""
    own = cell is None
    if own:
        from .scene import Cell

        cell = Cell(config, realisations)
    try:
        return _run(cell, controller, factor, int(seed), save_first_frame, record)
    finally:
        if own:
            cell.close()


def _run(cell, controller: Controller, factor: str, seed: int, save_first_frame: bool, record: bool) -> EpisodeResult:
    c = cell.config
    obs = cell.reset(factor, seed)
    first = obs
    if hasattr(controller, "bind"):
        controller.bind(cell)
    controller.reset(seed)
    rec = _Recorder() if record else None
    queries = 0
    stale = False  # the cameras render only when an observation is used (a query, or a recorded step):
    # executing a 10-action chunk open loop needs one render, not ten (rendering does not touch physics)

    def current() -> Observation:
        nonlocal obs, stale
        if stale:
            obs, stale = cell.observe(), False
        return obs

    def do(action: np.ndarray, waypoint: np.ndarray, mode: int) -> None:
        nonlocal stale
        if rec is not None:
            rec.add(current(), cell.clip_action(action), waypoint, mode)
        cell.step(action, render=False)
        stale = True

    while not cell.success and queries < c.max_queries and cell.steps < c.max_steps:
        out = controller.act(current())
        queries += 1
        kind = out.get("type") if isinstance(out, dict) else None
        if kind == "chunk":
            actions = np.asarray(out.get("actions"), dtype=np.float64)
            if actions.ndim != 2 or actions.shape[1] != 5 or len(actions) == 0:
                raise SimError(f"controller returned a chunk of shape {actions.shape}; expected (T, 5) with T >= 1")
            for a in actions:
                if cell.success or cell.steps >= c.max_steps:
                    break
                mode = int(out["mode"]) if "mode" in out else _mode_label(cell)
                do(a, np.full(4, np.nan), mode)
        elif kind == "waypoint":
            pose = np.asarray(out.get("pose"), dtype=np.float64).reshape(-1)
            if pose.shape != (4,) or not np.all(np.isfinite(pose)):
                raise SimError(f"controller returned waypoint pose {pose.tolist()}; expected 4 finite numbers")
            grip = float(out.get("gripper", 1.0))
            for _ in range(c.waypoint_max_steps):
                if cell.success or cell.steps >= c.max_steps or reached(cell, pose, grip):
                    break
                mode = int(out["mode"]) if "mode" in out else _mode_label(cell)
                do(waypoint_action(cell, pose, grip), pose, mode)
        else:
            raise SimError(f"controller returned {out!r}; expected a dict with type 'chunk' or 'waypoint'")
    traj = None
    if rec is not None:
        traj = rec.arrays() if rec.rows["action"] else None
        if traj is not None:
            traj.update(keypoint=np.asarray(cell.keypoint, dtype=np.float32), success=bool(cell.success),
                        seed=int(seed), factor=factor, target=cell.layout.target_object.spec.name)
    return EpisodeResult(bool(cell.success), cell.steps, first if save_first_frame else None, queries, traj)



# --- parallel execution ---------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(config: CellConfig, factors_file: str | None, controller_spec: str | None,
                 spawned: bool = True) -> None:
    if spawned:  # policies: one thread per worker process (never changed in the caller's process)
        os.environ["OMP_NUM_THREADS"] = "1"
    from .scene import Cell

    _WORKER["cell"] = Cell(config, factors_file)
    _WORKER["controller"] = load_controller(controller_spec) if controller_spec else None
    if spawned and "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _rollout_task(args: tuple[str, int, bool]) -> tuple[int, bool, int, Observation | None]:
    factor, seed, save = args
    res = _run(_WORKER["cell"], _WORKER["controller"], factor, seed, save, False)
    return seed, res.success, res.steps, res.first_observation


class _CellTask:
    """``fn(task)`` on an executor's worker (core/execution.py, e.g. a Ray task): the worker process
    builds its cell from ``initargs`` once and keeps it for the next task with the same ones."""

    def __init__(self, fn: Callable, initargs: tuple) -> None:
        self.fn, self.initargs = fn, initargs

    def __call__(self, task: Any) -> Any:
        if _WORKER.get("initargs") != self.initargs:
            if "cell" in _WORKER:
                _WORKER.pop("cell").close()
            _init_worker(*self.initargs, spawned=True)
            _WORKER["initargs"] = self.initargs
        return self.fn(task)


def parallel_map(fn: Callable, tasks: list, workers: int, initargs: tuple, executor: Any = None) -> Iterable:
    """Yield fn(task) for each task, in completion order, over ``workers`` spawned processes
    (``workers <= 1``: in this process), or as tasks of ``executor`` (a core/execution.py Executor,
    e.g. Ray's: ``fn`` must return its result, not write it)."""
    if not tasks:
        return
    if executor is not None:
        with executor.map_unordered(_CellTask(fn, initargs), tasks, window=executor.default_window()) as calls:
            for _, outcome in calls:
                if not outcome.ok:
                    raise outcome.error
                yield outcome.value
        return
    if workers <= 1:
        _init_worker(*initargs, spawned=False)
        try:
            for t in tasks:
                yield fn(t)
        finally:
            _WORKER.pop("cell").close()
        return
    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no forked pybullet or torch state
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=initargs) as pool:
        yield from pool.imap_unordered(fn, tasks, chunksize=1)


def rollout(controller_spec: str, factor: str, episodes: int, seed: int = 0, workers: int = 1,
            config: CellConfig | None = None, factors_file: str | None = None,
            save_first_frames: str | Path | None = None, quiet: bool = True, executor: Any = None) -> dict:
    """Success rate of a controller under a factor over seeds ``seed .. seed + episodes - 1``.

    ``executor`` (core/execution.py, e.g. ``RayExecutor(address)``) runs the episodes as its tasks
    instead of ``workers`` processes here; the policy checkpoint must be at the same path on every
    worker. Episodes are seeded, so the result is the same either way."""
    from roboart.core.progress import progress

    from .factors import load_realisations

    config = config or CellConfig()
    lib = load_realisations(factors_file)
    lib[factor]  # unknown factor -> one clear line before any process starts
    if episodes < 1:
        raise SimError(f"episodes must be >= 1, got {episodes}")
    if controller_spec != "scripted":
        load_controller(controller_spec)  # fail fast on an unknown policy
    seeds = list(range(seed, seed + episodes))
    save = save_first_frames is not None
    results: dict[int, tuple[bool, int]] = {}
    firsts: dict[int, Observation] = {}
    tasks = [(factor, s, save) for s in seeds]
    episodes_done = parallel_map(_rollout_task, tasks, workers, (config, factors_file, controller_spec), executor)
    for s, ok, steps, first in progress(episodes_done, desc=f"rollout {factor}", total=len(tasks), quiet=quiet):
        results[s] = (ok, steps)
        if first is not None:
            firsts[s] = first
    if save:
        from roboart.core.observations import ObservationSetWriter

        writer = ObservationSetWriter(save_first_frames)
        for s in seeds:
            obs = firsts[s]
            obs.metadata["success"] = results[s][0]
            writer.add(obs)
        writer.close()
    successes = sum(int(results[s][0]) for s in seeds)
    lo, hi = wilson_interval(successes, episodes)
    return {"factor": factor, "episodes": episodes, "successes": successes, "success_rate": successes / episodes,
            "ci_low": lo, "ci_high": hi, "seeds": seeds, "policy": controller_spec,
            "steps": [results[s][1] for s in seeds]}

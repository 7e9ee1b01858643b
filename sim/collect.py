"""Demonstration collection: scripted episodes written as training trajectories (format in sim/README.md).

``DIR/episodes/ep_<seed:06d>.npz`` holds one episode (written atomically: a temporary file renamed
into place, so an interrupted run leaves finished episodes or none; a rerun skips the seeds whose
file exists). ``DIR/observations/`` is the ObservationSet of every episode's first observation,
rebuilt from the npz files at the end. ``DIR/collect.json`` summarises the run.

With ``fmt="lerobot"`` DIR is also a LeRobot v3.0 dataset (``meta/``, ``data/``, ``videos/``) of
the successful episodes, rebuilt from the npz files at the end instead of ``observations/``
(``write_lerobot``): a LeRobot policy can be trained on it and red-teamed here.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from roboart.core.observations import Instruction, Observation, ObservationSetWriter

from .config import CellConfig, SimError
from .rollout import _WORKER, _run, parallel_map, wilson_interval

EPISODE_KEYS = ("overhead", "wrist", "proprio", "action", "waypoint", "mode", "keypoint", "success", "seed", "factor")


def episode_path(out: str | Path, seed: int) -> Path:
    return Path(out) / "episodes" / f"ep_{seed:06d}.npz"


def _collect_task(args: tuple[str, int, str]) -> tuple[int, bool, int]:
    factor, seed, out = args
    cell = _WORKER["cell"]
    from .demonstrator import ScriptedController

    res = _run(cell, ScriptedController(), factor, seed, False, True)
    traj = res.trajectory
    if traj is None:  # cannot happen with the demonstrator; guard against an empty file
        raise SimError(f"seed {seed}: the demonstrator took no action")
    traj["factor"] = np.asarray(traj["factor"])
    traj["target"] = np.asarray(traj["target"])
    traj["objects"] = np.asarray([o.spec.name for o in cell.layout.objects])
    traj["resolution"] = np.asarray(cell.config.resolution)
    path = episode_path(Path(out), seed)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **traj)
    os.replace(tmp, path)
    return seed, res.success, res.steps


def load_episode(path: str | Path) -> dict:
    """One episode as a dict of arrays (strings and scalars as Python values)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise SimError(f"{path}: episode file is missing") from None
    except Exception as exc:  # zipfile / numpy raise many types for corrupt data
        raise SimError(f"{path}: corrupt episode file ({exc}); delete it and rerun collect") from None
    missing = [k for k in EPISODE_KEYS if k not in d]
    if missing:
        raise SimError(f"{path}: episode file lacks field(s) {', '.join(missing)}")
    for k in ("success", "seed", "factor", "target", "resolution"):
        if k in d:
            d[k] = d[k].item()
    return d


def observation_at(ep: dict, t: int) -> Observation:
    """The observation at timestep ``t`` of an episode (the instruction keypoint is the episode's:
    the target has not moved before the grasp)."""
    factor, seed = ep["factor"], int(ep["seed"])
    return Observation(f"{factor}-s{seed:06d}", t, {"overhead": ep["overhead"][t], "wrist": ep["wrist"][t]},
                       ep["proprio"][t], Instruction(camera="overhead", keypoint=tuple(float(v) for v in ep["keypoint"])),
                       {"factor": factor, "seed": seed, "target": ep.get("target"), "success": bool(ep["success"]),
                        "objects": [str(o) for o in ep.get("objects", [])], "source": "roboart.sim"})


def first_observation(ep: dict) -> Observation:
    return observation_at(ep, 0)


def observations_at(data: str | Path, out: str | Path, timesteps: list[int], episodes: int | None = None) -> dict:
    """An ObservationSet of the observations at ``timesteps`` of the successful episodes of a
    ``collect`` directory (the first ``episodes`` of them, by seed). A timestep past an episode's
    end is skipped for that episode. The paper's remedy for first-frame-only predictions: edit,
    embed and calibrate on observations from several time steps (build S_nom and S_val alike)."""
    if not timesteps or any(t < 0 for t in timesteps):
        raise SimError(f"--timesteps must be non-negative integers, got {timesteps}")
    files = sorted((Path(data) / "episodes").glob("ep_*.npz"))
    if not files:
        raise SimError(f"{data}: no episodes/ep_*.npz (a `roboart sim collect` directory?)")
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    writer = ObservationSetWriter(tmp)
    used = written = skipped = 0
    for f in files:
        if episodes is not None and used >= episodes:
            break
        ep = load_episode(f)
        if not ep["success"]:
            continue
        used += 1
        for t in timesteps:
            if t >= len(ep["overhead"]):
                skipped += 1
                continue
            writer.add(observation_at(ep, t))
            written += 1
    writer.close()
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return {"episodes": used, "observations": written, "skipped_past_end": skipped, "timesteps": list(timesteps)}


STATE_NAMES = ("x", "y", "z", "yaw", "gripper")  # the proprio (sim/README.md)
ACTION_NAMES = ("dx", "dy", "dz", "dyaw", "grip")
FORMATS = ("roboart", "lerobot")


def task_text(target: str) -> str:
    """The episode's instruction as text: ``"pick up the soup can"`` for the target ``soup_can``."""
    return f"pick up the {str(target).replace('_', ' ')}"


def write_lerobot(out: str | Path, seeds: list[int], config: CellConfig, codec: str = "av1") -> dict:
    """Rebuild the LeRobot v3.0 dataset in ``out`` (meta/, data/, videos/) from the successful
    episodes among ``seeds``, in seed order; written beside them, then moved in (meta/ last)."""
    from roboart.core.datasets.lerobot_write import LeRobotWriter

    out = Path(out)
    tmp = out / "lerobot.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    size = (config.resolution, config.resolution)
    writer = LeRobotWriter(tmp, config.control_hz, {"overhead": size, "wrist": size}, STATE_NAMES, ACTION_NAMES,
                           robot_type="kuka_iiwa", codec=codec)
    used = []
    for s in seeds:
        ep = load_episode(episode_path(out, s))
        if ep["success"]:
            writer.add_episode({"overhead": ep["overhead"], "wrist": ep["wrist"]}, ep["proprio"], ep["action"],
                               task_text(ep["target"]))
            used.append(s)
    if not used:
        shutil.rmtree(tmp)
        raise SimError(f"{out}: no successful episode to write as a LeRobot dataset")
    writer.close()
    for d in ("data", "videos", "meta"):
        if (out / d).exists():
            shutil.rmtree(out / d)
        if (tmp / d).exists():
            os.replace(tmp / d, out / d)
    shutil.rmtree(tmp)
    return {"episodes": len(used), "frames": writer.frames, "codec": codec, "seeds": used}


def collect(out: str | Path, episodes: int, factor: str = "nominal", workers: int = 1, seed_offset: int = 0,
            config: CellConfig | None = None, factors_file: str | None = None, quiet: bool = True,
            fmt: str = "roboart", codec: str = "av1") -> dict:
    """Collect demonstrations for seeds ``seed_offset .. seed_offset + episodes - 1`` (resumable);
    ``fmt`` "lerobot" also writes them as a LeRobot v3.0 dataset (``codec``: av1, h264 or png)."""
    from roboart.core.progress import progress

    from .factors import load_realisations

    config = config or CellConfig()
    load_realisations(factors_file)[factor]  # unknown factor: one clear line before any work
    if fmt not in FORMATS:
        raise SimError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "lerobot":
        from roboart.core.datasets.lerobot_write import CODECS

        if codec not in CODECS:
            raise SimError(f"--codec must be one of {', '.join(CODECS)}, got {codec!r}")
    if episodes < 1:
        raise SimError(f"--episodes must be >= 1, got {episodes}")
    out = Path(out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    seeds = list(range(seed_offset, seed_offset + episodes))
    for s in seeds:  # a resumed run must match the resolution of the episodes already there
        p = episode_path(out, s)
        if p.exists():
            ep = load_episode(p)
            if ep["overhead"].shape[1] != config.resolution or ep["factor"] != factor:
                raise SimError(f"{p}: holds factor {ep['factor']!r} at resolution {ep['overhead'].shape[1]}; "
                               f"this run asks for {factor!r} at {config.resolution} (use another --out)")
            break
    todo = [(factor, s, str(out)) for s in seeds if not episode_path(out, s).exists()]
    for _ in progress(parallel_map(_collect_task, todo, workers, (config, factors_file, None)),
                      desc=f"collect {factor}", total=len(todo), quiet=quiet):
        pass
    # rebuild the first-frame observation set (or the LeRobot dataset) from every episode file
    tmp = out / "observations.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    writer = ObservationSetWriter(tmp) if fmt == "roboart" else None
    successes, steps = 0, []
    for s in seeds:
        ep = load_episode(episode_path(out, s))
        successes += int(ep["success"])
        steps.append(int(len(ep["action"])))
        if writer is not None:
            writer.add(first_observation(ep))
    if writer is not None:
        writer.close()
        final = out / "observations"
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    lerobot = write_lerobot(out, seeds, config, codec) if fmt == "lerobot" else None
    lo, hi = wilson_interval(successes, len(seeds))
    summary = {"factor": factor, "episodes": len(seeds), "successes": successes, "success_rate": successes / len(seeds),
               "ci_low": lo, "ci_high": hi, "collected": len(todo), "skipped": len(seeds) - len(todo),
               "seeds": [seeds[0], seeds[-1]], "mean_steps": float(np.mean(steps)), "config": config.to_json(),
               "format": fmt}
    if lerobot is not None:
        summary["lerobot"] = lerobot
    (out / "collect.json").write_text(json.dumps(summary, indent=2))
    return summary

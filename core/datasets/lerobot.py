"""LeRobot v3.0 datasets read as observations, without the ``lerobot`` package.

A v3.0 dataset is a folder::

    meta/info.json       codebase_version "v3.0", fps, features {key: {dtype, shape, names, info}},
                         data_path / video_path (format strings), splits {"train": "0:N"}
    meta/tasks.parquet   task_index and the task string (pandas' index column)
    meta/episodes/chunk-*/file-*.parquet
                         one row per episode: episode_index, length, data/chunk_index, data/file_index,
                         and per video key videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp}
    data/chunk-*/file-*.parquet
                         one row per frame: episode_index, frame_index, timestamp, index, task_index,
                         observation.state, action, and image features as {bytes, path} (PNG)
    videos/<key>/chunk-*/file-*.mp4
                         one video per camera shared by many episodes: an episode's frame with
                         ``timestamp`` is the video's frame at from_timestamp + timestamp

An observation is one frame: its camera images (video decoded by PyAV to RGB as LeRobot's ``pyav``
backend does; image features from the parquet), ``observation.state`` as proprio (its dtype kept),
the task string as the instruction text, LeRobot's indices as metadata and every other
``observation.*`` feature that is not a camera (``observation.environment_state``, velocities,
efforts, ...) in ``metadata["features"]`` (feature key -> its numbers: what the LeRobot preprocess
hands the policy under that key). ``LeRobotOptions``
choose the cameras (feature key -> camera name; default every image and video feature,
``observation.images.<name>`` -> ``<name>``), the timesteps of each episode and the episodes.

pyarrow and PyAV are imported on first use (the ``lerobot`` extra). Every error a user can cause
is one ``LeRobotError`` line naming the file (or option) and the key.

A dataset is untrusted input: every file it names stays inside its folder (``lerobot_meta``), its
camera keys and names are checked before anything is written, and so are every chosen episode's
length, files and video times. ``import_lerobot`` writes into a new folder beside ``--out``, marks
it with ``MARKER`` and renames it into place; it replaces only an earlier import (a folder holding
the marker) or an empty folder, never the dataset or anything else.

This module builds the observations (``LeRobotReader``) and the ObservationSet (``import_lerobot``)
from the parts, each a module of this package::

    lerobot_meta     LeRobotError; meta/info.json, the episode table, the tasks; parquet tables
    lerobot_options  LeRobotOptions: the cameras, timesteps and episodes to read
    lerobot_frames   video frames by timestamp (PyAV), image features (PNG)

and keeps their public names importable from here.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..observations import Instruction, Observation, ObservationSet, ObservationSetWriter
from .lerobot_frames import VideoCursor, png_rgb
from .lerobot_meta import (CAMERA_PREFIX, EXTRA, STATE_KEY, LeRobotDataset, LeRobotError, as_index,
                           check_feature_key, column_matrix, read_parquet)
from .lerobot_options import (Episodes, LeRobotOptions, Timesteps, check_camera_name, default_camera_name,
                              parse_cameras)

OBSERVATION_PREFIX = "observation."
FEATURES_META = "features"  # an observation's metadata: its other observation.* features, key -> numbers
MARKER = ".roboart-import.json"  # in every import's output: only a folder holding it is ever replaced

__all__ = ["CAMERA_PREFIX", "EXTRA", "STATE_KEY", "Episodes", "LeRobotDataset", "LeRobotError", "LeRobotOptions",
           "LeRobotReader", "Timesteps", "default_camera_name", "import_lerobot", "parse_cameras"]


class LeRobotReader:
    """The observations of a dataset chosen by ``options``, streamed one episode at a time.

    ``skipped`` counts the asked timesteps that lay past an episode's end (after iterating)."""

    def __init__(self, root: str | os.PathLike, options: LeRobotOptions | None = None,
                 confine: str | os.PathLike | None = None) -> None:
        self.options = options or LeRobotOptions()
        self.dataset = ds = LeRobotDataset(root, confine)
        have = ds.image_keys()
        pairs = self.options.cameras or tuple((k, default_camera_name(k)) for k in have)
        if not pairs:
            raise LeRobotError(f"{ds.info_path}: field 'features' holds no image or video feature")
        for key, name in pairs:
            if key not in have:
                raise LeRobotError(f"{ds.info_path}: field 'features' has no image or video feature {key!r} "
                                   f"(it has: {', '.join(have) or 'none'})")
            check_feature_key(key, f"{ds.info_path}: field 'features'")
            check_camera_name(name, f"{ds.info_path}: feature {key!r}")
        if len({n for _, n in pairs}) != len(pairs):
            raise LeRobotError(f"{ds.info_path}: two features map to one camera name {[n for _, n in pairs]}; "
                               f"name them (cameras = key=name,...)")
        self.cameras: list[tuple[str, str]] = list(pairs)
        self.episodes = self.options.episodes.select(list(ds.episodes), ds.splits, str(ds.root / "meta" / "episodes"),
                                                     str(ds.info_path))
        self.has_state = STATE_KEY in ds.features
        # every other observation.* feature that is not a camera (environment_state, velocities, efforts, ...)
        self.extra_features = [k for k, f in ds.features.items() if k.startswith(OBSERVATION_PREFIX)
                               and k != STATE_KEY and f.get("dtype") not in ("image", "video")]
        for key in self.extra_features:
            check_feature_key(key, f"{ds.info_path}: field 'features'")
        self.skipped = 0
        self._check_episodes()

    def _check_episodes(self) -> None:
        """Every chosen episode's length, files and video times, before anything is decoded or written."""
        ds = self.dataset
        for ep in self.episodes:
            ds.episode_index(ep, "length")
            ds.data_file(ep)
            for key, _ in self.cameras:
                if ds.features[key]["dtype"] == "video":
                    ds.video_file(ep, key)
                    ds.episode_time(ep, f"videos/{key}/from_timestamp")

    def __len__(self) -> int:
        """How many observations iterating yields (from the episode lengths; nothing is decoded)."""
        return sum(len(self.options.timesteps.frames(self.dataset.episode_index(e, "length"))[0])
                   for e in self.episodes)

    def __iter__(self) -> Iterator[Observation]:
        ds, videos = self.dataset, {}
        table_cache: dict[Path, Any] = {}
        self.skipped = 0
        try:
            for ep in self.episodes:
                frames, skipped = self.options.timesteps.frames(ds.episode_index(ep, "length"))
                self.skipped += skipped
                if frames:
                    yield from self._episode(ep, frames, table_cache, videos)
        finally:
            for cursor in videos.values():
                cursor.close()

    def _table(self, path: Path, cache: dict[Path, Any]):
        """One data file's columns this reader uses (the last file read is kept: episodes are in order)."""
        if path not in cache:
            cache.clear()
            feats = self.dataset.features
            cols = ["episode_index", "frame_index"]
            cols += [c for c in ("timestamp", "index", "task_index") if c in feats]
            cols += [STATE_KEY] if self.has_state else []
            cols += self.extra_features
            cols += [k for k, _ in self.cameras if feats[k]["dtype"] == "image"]
            cache[path] = read_parquet(path, cols, "the frame table")
        return cache[path]

    def _episode(self, ep: int, frames: list[int], cache: dict[Path, Any], videos: dict[str, VideoCursor]):
        ds = self.dataset
        path = ds.data_file(ep)
        table = self._table(path, cache)
        rows_of_ep = np.flatnonzero(_index_column(table, "episode_index", path) == ep)
        frame_col = _index_column(table, "frame_index", path)[rows_of_ep]
        row_of = {int(f): int(r) for f, r in zip(frame_col, rows_of_ep)}
        if len(frames) > len(row_of) or any(f not in row_of for f in frames):
            missing = next(f for f in frames if f not in row_of)  # within len(row_of) + 1 steps
            raise LeRobotError(f"{path}: episode {ep} has no row with 'frame_index' {missing} "
                               f"(meta/episodes says its length is {ds.episode_column(ep, 'length')})")
        rows = [row_of[f] for f in frames]
        sub = table.take(rows)
        names = sub.column_names
        if "timestamp" in names:
            stamps = column_matrix(sub, "timestamp", path).reshape(-1).astype(np.float64)
            if not np.isfinite(stamps).all():
                raise LeRobotError(f"{path}: column 'timestamp' holds a value that is not a finite number "
                                   f"(episode {ep})")
        else:
            stamps = np.asarray(frames, np.float64) / ds.fps
        index = ([as_index(v, f"{path}: column 'index' (episode {ep})") for v in sub.column("index").to_pylist()]
                 if "index" in names else [None] * len(rows))
        task_idx = ([as_index(v, f"{path}: column 'task_index' (episode {ep})")
                     for v in sub.column("task_index").to_pylist()] if "task_index" in names else [None] * len(rows))
        state = column_matrix(sub, STATE_KEY, path) if self.has_state else None
        extra = {}
        for key in self.extra_features:
            m = column_matrix(sub, key, path)
            if m.dtype.kind == "f" and not np.isfinite(m).all():
                raise LeRobotError(f"{path}: column {key!r} holds a value that is not a finite number (episode {ep})")
            extra[key] = m
        images: dict[str, list[np.ndarray]] = {}
        for key, name in self.cameras:
            if ds.features[key]["dtype"] == "image":
                cells = sub.column(key).to_pylist()
                images[name] = [png_rgb(c, ds, path, key, f"episode {ep} frame {f}") for c, f in zip(cells, frames)]
                continue
            vpath = ds.video_file(ep, key)
            if key not in videos or videos[key].path != vpath:
                if key in videos:
                    videos.pop(key).close()
                videos[key] = VideoCursor(vpath, key)
            start = ds.episode_time(ep, f"videos/{key}/from_timestamp")
            images[name] = [videos[key].frame_at(start + float(ts), f"episode {ep} frame {f}")
                            for ts, f in zip(stamps, frames)]
        tasks_of_ep = ds.episodes[ep].get("tasks")
        tasks_of_ep = tasks_of_ep if isinstance(tasks_of_ep, list) else []
        for j, f in enumerate(frames):
            task = ds.tasks.get(task_idx[j]) if task_idx[j] is not None else None
            if task is None and task_idx[j] is not None and ds.tasks:
                raise LeRobotError(f"{ds.root / 'meta' / 'tasks.parquet'}: no task with 'task_index' {task_idx[j]} "
                                   f"(episode {ep} frame {f})")
            task = task if task is not None else (tasks_of_ep[0] if tasks_of_ep else None)
            meta = {"source": "lerobot", "episode_index": ep, "frame_index": f, "index": index[j],
                    "task_index": task_idx[j], "timestamp": float(stamps[j])}
            if extra:  # read by the LeRobot preprocess (core/embedders/lerobot_preprocess.py)
                meta[FEATURES_META] = {k: m[j].tolist() for k, m in extra.items()}
            yield Observation(f"episode_{ep:06d}", f, {name: images[name][j] for _, name in self.cameras},
                              None if state is None else state[j],
                              None if task is None else Instruction(text=str(task)), meta)


def _index_column(table, key: str, path: Path) -> np.ndarray:
    """An integer column without missing values as an int64 array."""
    import pyarrow as pa

    col = table.column(key)
    if not pa.types.is_integer(col.type) or col.null_count:
        what = f"has type {col.type}, not integers" if not pa.types.is_integer(col.type) else \
            f"has {col.null_count} missing value(s)"
        raise LeRobotError(f"{path}: column {key!r} {what} (the frame table)")
    return col.to_numpy().astype(np.int64, copy=False)


def import_lerobot(root: str | os.PathLike, out: str | os.PathLike, options: LeRobotOptions | None = None,
                   quiet: bool = True, confine: str | os.PathLike | None = None) -> dict[str, Any]:
    """Write the chosen observations of a dataset as an ObservationSet at ``out``. Returns a summary.

    The dataset, the options and ``out`` are checked before anything is written. The set is
    written into a new folder beside ``out`` (removed if the import fails), marked with ``MARKER``,
    then renamed into place. An existing ``out`` is replaced only when it is an earlier import (it
    holds the marker) or an empty folder; anything else, the dataset itself, a folder holding it or
    one inside it is refused."""
    from ..progress import progress

    reader = LeRobotReader(root, options, confine)
    out = Path(out)
    check_out(out, reader.dataset.root)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.import-{os.getpid()}-", dir=out.parent))
    try:
        (tmp / MARKER).write_text(json.dumps({"format": "roboart.lerobot-import", "dataset": str(reader.dataset.root),
                                              "options": reader.options.to_json()}))
        writer = ObservationSetWriter(tmp)
        n = 0
        for obs in progress(reader, desc=f"import {Path(root).name}", total=len(reader), quiet=quiet):
            writer.add(obs)
            n += 1
        if n == 0:
            raise LeRobotError(f"{reader.dataset.root}: no frame at timesteps {reader.options.timesteps.spec!r} in "
                               f"the {len(reader.episodes)} episode(s) chosen")
        writer.close()
        _replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    ObservationSet(out)
    return {"observations": n, "episodes": len(reader.episodes), "skipped_past_end": reader.skipped,
            "cameras": {name: key for key, name in reader.cameras}, "timesteps": reader.options.timesteps.spec,
            "proprio": reader.has_state, "features": list(reader.extra_features)}


def is_import(folder: Path) -> bool:
    """Whether ``folder`` is an earlier import's output (a real folder holding the marker file)."""
    return folder.is_dir() and not folder.is_symlink() and (folder / MARKER).is_file()


def check_out(out: Path, dataset: Path) -> None:
    """Refuse an ``out`` an import may not replace (see ``import_lerobot``), before anything is written."""
    real_out, real_ds = out.resolve(), dataset.resolve()
    if real_out == real_ds or real_out.is_relative_to(real_ds) or real_ds.is_relative_to(real_out):
        where = "is the dataset" if real_out == real_ds else \
            "lies inside the dataset" if real_out.is_relative_to(real_ds) else "holds the dataset"
        raise LeRobotError(f"{out}: the output folder {where} {dataset}; choose another --out")
    if out.is_symlink():
        raise LeRobotError(f"{out}: the output folder is a symlink; name a folder (the import replaces it whole)")
    if not out.exists():
        return
    if not out.is_dir():
        raise LeRobotError(f"{out}: exists and is not a folder; choose another --out")
    if not is_import(out) and any(out.iterdir()):
        raise LeRobotError(f"{out}: exists and is not an earlier import (it has no {MARKER}); the import replaces "
                           f"only its own output: choose another --out, or remove the folder yourself")


def remove_stale(out: Path) -> None:
    """Remove what imports into ``out`` left when they were killed: ``.OUT.import-PID-*`` and
    ``.OUT.old-PID-*`` folders of a process no longer running that hold the marker."""
    from ..runstore import pid_alive

    prefix = f".{out.name}."
    for p in out.parent.iterdir():
        if not p.name.startswith(prefix):
            continue
        kind, _, rest = p.name[len(prefix):].partition("-")
        pid = rest.partition("-")[0]
        if kind in ("import", "old") and pid.isdigit() and not pid_alive(int(pid)) and is_import(p):
            shutil.rmtree(p, ignore_errors=True)


def _replace(tmp: Path, out: Path) -> None:
    """Rename ``tmp`` to ``out``; an earlier import there (or an empty folder) is moved aside first
    and then removed."""
    if not out.exists():
        os.replace(tmp, out)
        return
    check_out(out, Path(json.loads((tmp / MARKER).read_text())["dataset"]))  # unchanged since it was checked
    if not is_import(out):
        out.rmdir()  # the empty folder check_out allowed
        os.replace(tmp, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
    (old / MARKER).write_text("{}")  # a kill from here on leaves a folder remove_stale takes away
    os.replace(out, old / out.name)
    os.replace(tmp, out)
    shutil.rmtree(old, ignore_errors=True)

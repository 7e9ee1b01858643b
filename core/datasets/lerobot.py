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
the task string as the instruction text, and LeRobot's indices as metadata. ``LeRobotOptions``
choose the cameras (feature key -> camera name; default every image and video feature,
``observation.images.<name>`` -> ``<name>``), the timesteps of each episode and the episodes.

pyarrow and PyAV are imported on first use (the ``lerobot`` extra). Every error a user can cause
is one ``LeRobotError`` line naming the file (or option) and the key.

This module builds the observations (``LeRobotReader``) and the ObservationSet (``import_lerobot``)
from the parts, each a module of this package::

    lerobot_meta     LeRobotError; meta/info.json, the episode table, the tasks; parquet tables
    lerobot_options  LeRobotOptions: the cameras, timesteps and episodes to read
    lerobot_frames   video frames by timestamp (PyAV), image features (PNG)

and keeps their public names importable from here.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..observations import Instruction, Observation, ObservationSet, ObservationSetWriter
from .lerobot_frames import VideoCursor, png_rgb
from .lerobot_meta import (CAMERA_PREFIX, EXTRA, STATE_KEY, LeRobotDataset, LeRobotError, column_matrix,
                           read_parquet)
from .lerobot_options import Episodes, LeRobotOptions, Timesteps, default_camera_name, parse_cameras

__all__ = ["CAMERA_PREFIX", "EXTRA", "STATE_KEY", "Episodes", "LeRobotDataset", "LeRobotError", "LeRobotOptions",
           "LeRobotReader", "Timesteps", "default_camera_name", "import_lerobot", "parse_cameras"]


class LeRobotReader:
    """The observations of a dataset chosen by ``options``, streamed one episode at a time.

    ``skipped`` counts the asked timesteps that lay past an episode's end (after iterating)."""

    def __init__(self, root: str | os.PathLike, options: LeRobotOptions | None = None) -> None:
        self.options = options or LeRobotOptions()
        self.dataset = ds = LeRobotDataset(root)
        have = ds.image_keys()
        pairs = self.options.cameras or tuple((k, default_camera_name(k)) for k in have)
        if not pairs:
            raise LeRobotError(f"{ds.info_path}: field 'features' holds no image or video feature")
        for key, _ in pairs:
            if key not in have:
                raise LeRobotError(f"{ds.info_path}: field 'features' has no image or video feature {key!r} "
                                   f"(it has: {', '.join(have) or 'none'})")
        if len({n for _, n in pairs}) != len(pairs):
            raise LeRobotError(f"{ds.info_path}: two features map to one camera name {[n for _, n in pairs]}; "
                               f"name them (cameras = key=name,...)")
        self.cameras: list[tuple[str, str]] = list(pairs)
        self.episodes = self.options.episodes.select(list(ds.episodes), ds.splits, str(ds.root / "meta" / "episodes"),
                                                     str(ds.info_path))
        self.has_state = STATE_KEY in ds.features
        self.skipped = 0

    def __len__(self) -> int:
        """How many observations iterating yields (from the episode lengths; nothing is decoded)."""
        return sum(len(self.options.timesteps.frames(int(self.dataset.episode_column(e, "length")))[0])
                   for e in self.episodes)

    def __iter__(self) -> Iterator[Observation]:
        ds, videos = self.dataset, {}
        table_cache: dict[Path, Any] = {}
        self.skipped = 0
        try:
            for ep in self.episodes:
                frames, skipped = self.options.timesteps.frames(int(ds.episode_column(ep, "length")))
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
            cols += [k for k, _ in self.cameras if feats[k]["dtype"] == "image"]
            cache[path] = read_parquet(path, cols, "the frame table")
        return cache[path]

    def _episode(self, ep: int, frames: list[int], cache: dict[Path, Any], videos: dict[str, VideoCursor]):
        ds = self.dataset
        path = ds.data_file(ep)
        table = self._table(path, cache)
        rows_of_ep = np.flatnonzero(table.column("episode_index").to_numpy() == ep)
        frame_col = table.column("frame_index").to_numpy()[rows_of_ep]
        row_of = {int(f): int(r) for f, r in zip(frame_col, rows_of_ep)}
        missing = [f for f in frames if f not in row_of]
        if missing:
            raise LeRobotError(f"{path}: episode {ep} has no row with 'frame_index' {missing[0]} "
                               f"(meta/episodes says its length is {ds.episode_column(ep, 'length')})")
        rows = [row_of[f] for f in frames]
        sub = table.take(rows)
        names = sub.column_names
        stamps = (sub.column("timestamp").to_numpy().astype(np.float64) if "timestamp" in names
                  else np.asarray(frames, np.float64) / ds.fps)
        index = sub.column("index").to_pylist() if "index" in names else [None] * len(rows)
        task_idx = sub.column("task_index").to_pylist() if "task_index" in names else [None] * len(rows)
        state = column_matrix(sub, STATE_KEY, path) if self.has_state else None
        images: dict[str, list[np.ndarray]] = {}
        for key, name in self.cameras:
            if ds.features[key]["dtype"] == "image":
                cells = sub.column(key).to_pylist()
                images[name] = [png_rgb(c, ds.root, path, key, f"episode {ep} frame {f}") for c, f in zip(cells, frames)]
                continue
            vpath = ds.video_file(ep, key)
            if key not in videos or videos[key].path != vpath:
                if key in videos:
                    videos.pop(key).close()
                videos[key] = VideoCursor(vpath, key)
            start = float(ds.episode_column(ep, f"videos/{key}/from_timestamp"))
            images[name] = [videos[key].frame_at(start + float(ts), f"episode {ep} frame {f}")
                            for ts, f in zip(stamps, frames)]
        tasks_of_ep = ds.episodes[ep].get("tasks") or []
        for j, f in enumerate(frames):
            task = ds.tasks.get(int(task_idx[j])) if task_idx[j] is not None else None
            if task is None and task_idx[j] is not None and ds.tasks:
                raise LeRobotError(f"{ds.root / 'meta' / 'tasks.parquet'}: no task with 'task_index' {task_idx[j]} "
                                   f"(episode {ep} frame {f})")
            task = task if task is not None else (tasks_of_ep[0] if tasks_of_ep else None)
            meta = {"source": "lerobot", "episode_index": ep, "frame_index": f, "index": index[j],
                    "task_index": task_idx[j], "timestamp": float(stamps[j])}
            yield Observation(f"episode_{ep:06d}", f, {name: images[name][j] for _, name in self.cameras},
                              None if state is None else state[j],
                              None if task is None else Instruction(text=str(task)), meta)


def import_lerobot(root: str | os.PathLike, out: str | os.PathLike, options: LeRobotOptions | None = None,
                   quiet: bool = True) -> dict[str, Any]:
    """Write the chosen observations of a dataset as an ObservationSet at ``out`` (replaced whole:
    written beside it, then renamed into place). Returns a summary."""
    from ..progress import progress

    reader = LeRobotReader(root, options)
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    writer = ObservationSetWriter(tmp)
    n = 0
    for obs in progress(reader, desc=f"import {Path(root).name}", total=len(reader), quiet=quiet):
        writer.add(obs)
        n += 1
    if n == 0:
        shutil.rmtree(tmp)
        raise LeRobotError(f"{reader.dataset.root}: no frame at timesteps {reader.options.timesteps.spec!r} in the "
                           f"{len(reader.episodes)} episode(s) chosen")
    writer.close()
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    ObservationSet(out)
    return {"observations": n, "episodes": len(reader.episodes), "skipped_past_end": reader.skipped,
            "cameras": {name: key for key, name in reader.cameras}, "timesteps": reader.options.timesteps.spec,
            "proprio": reader.has_state}

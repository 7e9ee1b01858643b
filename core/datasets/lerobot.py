"""LeRobot v3.0 datasets read as observations, without the ``lerobot`` package (issue 15).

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
"""
from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ..errors import RoboartError
from ..observations import Instruction, Observation, ObservationSet, ObservationSetWriter
from ..registry import require_package

EXTRA = "lerobot"
CAMERA_PREFIX = "observation.images."
STATE_KEY = "observation.state"
IMAGE_DTYPES = ("video", "image")
TOLERANCE_S = 1e-4  # LeRobot's default tolerance between a frame's timestamp and the video's frame
SEEK_GAP_S = 5.0  # decode forward over a shorter gap to the next wanted frame, seek over a longer one
_CAMERA_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


class LeRobotError(RoboartError, ValueError):
    """A LeRobot dataset or option this reader cannot use; the message names the file and key."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# --- options ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Timesteps:
    """Which frames of each episode: indices (negative ones count from the end), every N-th, or all.

    ``spec`` is canonical: ``"0"``, ``"0,5,-1"``, ``"every:5"`` or ``"all"``."""

    spec: str = "0"

    @classmethod
    def parse(cls, value: Any, where: str = "timesteps") -> "Timesteps":
        bad = LeRobotError(f"{where} must be 'all', 'every:N', or frame indices such as 0 or '0,5,-1' "
                           f"(negative ones count from the episode's end), got {value!r}")
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            return cls(str(value))
        if isinstance(value, (list, tuple)):
            if not value or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise bad
            return cls(",".join(str(v) for v in value))
        if not isinstance(value, str):
            raise bad
        text = value.strip().lower().replace(" ", "")
        named = {"all": "all", "first": "0", "last": "-1"}
        if text in named:
            return cls(named[text])
        m = re.fullmatch(r"every:?(\d+)", text)
        if m:
            n = int(m.group(1))
            if n < 1:
                raise bad
            return cls("all" if n == 1 else f"every:{n}")
        try:
            steps = [int(p) for p in text.split(",")]
        except ValueError:
            raise bad from None
        return cls(",".join(str(t) for t in steps))

    def frames(self, length: int) -> tuple[list[int], int]:
        """(the frame indices of an episode of ``length`` frames, in order; how many fell outside it)."""
        if self.spec == "all":
            return list(range(length)), 0
        if self.spec.startswith("every:"):
            return list(range(0, length, int(self.spec[6:]))), 0
        asked = [int(t) for t in self.spec.split(",")]
        inside = {t if t >= 0 else length + t for t in asked if -length <= t < length}
        return sorted(inside), len(asked) - sum(-length <= t < length for t in asked)


@dataclass(frozen=True)
class Episodes:
    """Which episodes: ``"all"``, a split of info.json (``"train"``), or indices and half-open
    ranges (``"0:8"``, ``"0,3,7:10"``)."""

    spec: str = "all"

    @classmethod
    def parse(cls, value: Any, where: str = "episodes") -> "Episodes":
        bad = LeRobotError(f"{where} must be 'all', a split name of meta/info.json, or episode indices and "
                           f"ranges such as '0:8' or '0,3,7:10', got {value!r}")
        if value is None:
            return cls("all")
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            value = str(value)
        elif isinstance(value, (list, tuple)):
            if not value or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise bad
            value = ",".join(str(v) for v in value)
        if not isinstance(value, str) or not value.strip():
            raise bad
        text = value.strip().replace(" ", "")
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", text):
            return cls(text)  # "all" or a split name (checked against the dataset when read)
        if not re.fullmatch(r"\d+(:\d+)?(,\d+(:\d+)?)*", text):
            raise bad
        return cls(text)

    def select(self, available: Sequence[int], splits: Mapping[str, Any], where: str, info_where: str) -> list[int]:
        """The chosen episode indices, in dataset order; an unknown one raises LeRobotError naming
        ``where`` (the episode table), an unknown split naming ``info_where`` (info.json)."""
        if self.spec == "all":
            return list(available)
        spec = self.spec
        if spec[0].isalpha() or spec[0] == "_":
            if spec not in splits:
                raise LeRobotError(f"{info_where}: no split {spec!r} in its field 'splits' "
                                   f"(it has: {', '.join(splits) or 'none'})")
            spec = str(splits[spec])
        wanted: set[int] = set()
        for part in spec.split(","):
            lo, _, hi = part.partition(":")
            wanted.update(range(int(lo), int(hi)) if hi else [int(lo)])
        have = set(available)
        missing = sorted(wanted - have)
        if missing:
            raise LeRobotError(f"{where}: no episode {missing[0]} (field 'episode_index' holds "
                               f"{min(have)}..{max(have)}, {len(have)} episodes)")
        return [e for e in available if e in wanted]


def default_camera_name(key: str) -> str:
    """``observation.images.<name>`` -> ``<name>``; any other key -> its dots as underscores."""
    return key[len(CAMERA_PREFIX):] if key.startswith(CAMERA_PREFIX) else key.replace(".", "_")


def parse_cameras(value: Any, where: str = "cameras") -> tuple[tuple[str, str], ...] | None:
    """Camera choice as ((feature key, camera name), ...), or None for every image/video feature.

    Accepts a mapping {key: name}, a list of ``key`` or ``key=name``, or that list comma-separated."""
    if value is None:
        return None
    if isinstance(value, str):
        value = [p for p in value.split(",") if p.strip()]
    if isinstance(value, Mapping):
        pairs = list(value.items())
    elif isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        pairs = []
        for item in value:
            key, _, name = item.strip().partition("=")
            pairs.append((key.strip(), name.strip() or default_camera_name(key.strip())))
    else:
        raise LeRobotError(f"{where} must map feature keys to camera names, or list keys "
                           f"('observation.images.top' or 'observation.images.top=overhead'), got {value!r}")
    if not pairs:
        raise LeRobotError(f"{where}: name at least one camera key")
    names = []
    for key, name in pairs:
        if not isinstance(key, str) or not key or not isinstance(name, str) or not _CAMERA_NAME.match(name):
            raise LeRobotError(f"{where}: {key!r} -> {name!r}: camera names use letters, digits, '_' and '-'")
        names.append(name)
    if len(set(names)) != len(names) or len({k for k, _ in pairs}) != len(pairs):
        raise LeRobotError(f"{where} names a camera or a key twice: {pairs}")
    return tuple((str(k), str(n)) for k, n in pairs)


@dataclass(frozen=True)
class LeRobotOptions:
    """Which cameras (None: every image/video feature), timesteps and episodes to read."""

    cameras: tuple[tuple[str, str], ...] | None = None
    timesteps: Timesteps = Timesteps()
    episodes: Episodes = Episodes()

    @classmethod
    def parse(cls, cameras: Any = None, timesteps: Any = "0", episodes: Any = None,
              where: str = "") -> "LeRobotOptions":
        """From user values; errors name ``<where>cameras`` etc. (e.g. where = "--", or a config field)."""
        return cls(parse_cameras(cameras, f"{where}cameras"), Timesteps.parse(timesteps, f"{where}timesteps"),
                   Episodes.parse(episodes, f"{where}episodes"))

    def to_json(self) -> dict[str, Any]:
        return {"cameras": None if self.cameras is None else dict(self.cameras),
                "timesteps": self.timesteps.spec, "episodes": self.episodes.spec}


# --- parquet ------------------------------------------------------------------------------------
def read_parquet(path: Path, columns: Sequence[str] | None, what: str):
    """A pyarrow Table of ``columns`` (None: all); a missing or truncated file or a missing column
    is one LeRobotError line naming the file and the key."""
    pq = require_package("pyarrow.parquet", EXTRA, "pyarrow")
    if not path.is_file():
        raise LeRobotError(f"{path}: {what} file is missing")
    try:
        pf = pq.ParquetFile(path)
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ... for corrupt data
        raise LeRobotError(f"{path}: corrupt or truncated parquet file, {what} ({_one_line(exc)})") from None
    if columns is not None:
        missing = [c for c in columns if c not in pf.schema_arrow.names]
        if missing:
            raise LeRobotError(f"{path}: column {missing[0]!r} is missing ({what})")
    try:
        return pf.read(columns=None if columns is None else list(columns))
    except Exception as exc:
        keys = "all columns" if columns is None else ", ".join(repr(c) for c in columns)
        raise LeRobotError(f"{path}: corrupt or truncated parquet file reading {keys} ({_one_line(exc)})") from None


def column_matrix(table, key: str, path: Path) -> np.ndarray:
    """A (N, D) array of a fixed-size-list (or list, or scalar) column, in the column's own dtype."""
    import pyarrow as pa

    arr = table.column(key).combine_chunks()
    if arr.null_count:
        raise LeRobotError(f"{path}: column {key!r} has {arr.null_count} missing value(s)")
    t = arr.type
    if pa.types.is_fixed_size_list(t):
        flat = arr.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(arr), t.list_size)
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        rows = arr.to_pylist()
        if len({len(r) for r in rows}) > 1:
            raise LeRobotError(f"{path}: column {key!r} holds lists of different lengths")
        return np.asarray(rows, dtype=t.value_type.to_pandas_dtype()).reshape(len(rows), -1)
    if pa.types.is_integer(t) or pa.types.is_floating(t):
        return arr.to_numpy(zero_copy_only=False).reshape(-1, 1)
    raise LeRobotError(f"{path}: column {key!r} has type {t}, not numbers")


# --- metadata -----------------------------------------------------------------------------------
class LeRobotDataset:
    """The metadata of one v3.0 dataset: info.json, the episode table and the tasks."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.info_path = self.root / "meta" / "info.json"
        if not self.root.is_dir():
            raise LeRobotError(f"{self.root}: LeRobot dataset folder not found")
        if not self.info_path.is_file():
            raise LeRobotError(f"{self.info_path}: not a LeRobot dataset (meta/info.json is missing)")
        try:
            info = json.loads(self.info_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LeRobotError(f"{self.info_path}: invalid JSON ({_one_line(exc)})") from None
        if not isinstance(info, dict):
            raise LeRobotError(f"{self.info_path}: must hold a JSON object")
        version = info.get("codebase_version")
        if not isinstance(version, str) or not version.startswith("v3."):
            raise LeRobotError(f"{self.info_path}: field 'codebase_version' is {version!r}; this reader reads "
                               f"LeRobot v3.0 datasets (LeRobot converts older ones to v3.0)")
        self.info = info
        self.fps = self._field("fps", (int, float))
        if not self.fps > 0:
            raise LeRobotError(f"{self.info_path}: field 'fps' must be positive, got {self.fps!r}")
        self.features: dict[str, dict[str, Any]] = self._field("features", dict)
        self.data_path: str = self._field("data_path", str)
        self.video_path: str | None = info.get("video_path")
        self.splits: dict[str, Any] = info.get("splits") or {}
        self.episodes = self._read_episodes()
        self.tasks = self._read_tasks()

    def _field(self, key: str, kind) -> Any:
        v = self.info.get(key)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise LeRobotError(f"{self.info_path}: field {key!r} is missing or not a {getattr(kind, '__name__', 'number')}")
        return v

    def image_keys(self) -> list[str]:
        """The features that are camera images (dtype video or image), in info.json's order."""
        return [k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") in IMAGE_DTYPES]

    def _read_episodes(self) -> dict[int, dict[str, Any]]:
        """episode_index -> its row (stats columns left out), with ``_file`` = the parquet it came from."""
        pq = require_package("pyarrow.parquet", EXTRA, "pyarrow")
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise LeRobotError(f"{self.root / 'meta' / 'episodes'}: no chunk-*/file-*.parquet (the episode table)")
        rows: dict[int, dict[str, Any]] = {}
        for path in files:
            try:
                names = pq.read_schema(path).names
            except Exception as exc:
                raise LeRobotError(f"{path}: corrupt or truncated parquet file, the episode table "
                                   f"({_one_line(exc)})") from None
            cols = [c for c in names if not c.startswith("stats/")]
            for key in ("episode_index", "length", "data/chunk_index", "data/file_index"):
                if key not in cols:
                    raise LeRobotError(f"{path}: column {key!r} is missing (the episode table)")
            for row in read_parquet(path, cols, "the episode table").to_pylist():
                row["_file"] = path
                rows[int(row["episode_index"])] = row
        return dict(sorted(rows.items()))

    def _read_tasks(self) -> dict[int, str]:
        path = self.root / "meta" / "tasks.parquet"
        if not path.is_file():
            return {}
        table = read_parquet(path, None, "the task table")
        pandas_meta = table.schema.pandas_metadata or {}
        text_cols = [c for c in (pandas_meta.get("index_columns") or []) if isinstance(c, str)] + ["task"]
        text_col = next((c for c in text_cols if c in table.column_names), None)
        if "task_index" not in table.column_names or text_col is None:
            raise LeRobotError(f"{path}: needs the columns 'task_index' and 'task' (or the task as pandas' index)")
        return {int(i): str(t) for i, t in zip(table.column("task_index").to_pylist(),
                                                table.column(text_col).to_pylist())}

    def episode_column(self, episode: int, key: str) -> Any:
        row = self.episodes[episode]
        if row.get(key) is None:
            raise LeRobotError(f"{row['_file']}: column {key!r} is missing or empty for episode {episode}")
        return row[key]

    def data_file(self, episode: int) -> Path:
        return self.root / self.data_path.format(chunk_index=int(self.episode_column(episode, "data/chunk_index")),
                                                 file_index=int(self.episode_column(episode, "data/file_index")))

    def video_file(self, episode: int, key: str) -> Path:
        if not isinstance(self.video_path, str):
            raise LeRobotError(f"{self.info_path}: field 'video_path' is missing, but feature {key!r} is a video")
        return self.root / self.video_path.format(
            video_key=key, chunk_index=int(self.episode_column(episode, f"videos/{key}/chunk_index")),
            file_index=int(self.episode_column(episode, f"videos/{key}/file_index")))


# --- video --------------------------------------------------------------------------------------
class _VideoCursor:
    """Frames of one MP4 by timestamp: decodes forward, seeks back or over a long gap."""

    def __init__(self, path: Path, key: str) -> None:
        av = require_package("av", EXTRA, "av")
        self.path, self.key = path, key
        if not path.is_file():
            raise LeRobotError(f"{path}: video file is missing (feature {key!r})")
        try:
            self.container = av.open(str(path))
            self.stream = self.container.streams.video[0]
        except (av.error.FFmpegError, IndexError) as exc:
            raise LeRobotError(f"{path}: not a readable video (feature {key!r}: {_one_line(exc)})") from None
        self._frames: Iterator | None = None
        self._cur = None  # the decoded frame not yet passed

    def close(self) -> None:
        self.container.close()

    def _seek(self, t: float) -> None:
        self.container.seek(max(0, int((t - TOLERANCE_S) / self.stream.time_base)), stream=self.stream,
                            backward=True, any_frame=False)
        self._frames, self._cur = self.container.decode(self.stream), None
        self._next()

    def _next(self) -> None:
        import av

        try:
            self._cur = next(self._frames)
        except StopIteration:
            self._cur = None
        except av.error.FFmpegError as exc:
            raise LeRobotError(f"{self.path}: corrupt video (feature {self.key!r}: {_one_line(exc)})") from None

    def frame_at(self, t: float, where: str) -> np.ndarray:
        """The RGB frame at ``t`` seconds (within TOLERANCE_S, as LeRobot requires)."""
        cur = self._cur
        if self._frames is None or cur is None or cur.time > t + TOLERANCE_S or t - cur.time > SEEK_GAP_S:
            self._seek(t)
            if self._cur is not None and self._cur.time > t + TOLERANCE_S:
                self._seek(0.0)  # the seek landed past t: decode from the start
        while self._cur is not None and self._cur.time < t - TOLERANCE_S:
            self._next()
        if self._cur is None or abs(self._cur.time - t) > TOLERANCE_S:
            near = "the video ends before it" if self._cur is None else f"the next frame is at {self._cur.time:.4f} s"
            raise LeRobotError(f"{self.path}: no frame at {t:.4f} s for {where} (feature {self.key!r}; {near})")
        return self._cur.to_ndarray(format="rgb24")


def _png_rgb(value: Mapping[str, Any] | None, root: Path, path: Path, key: str, where: str) -> np.ndarray:
    """An image feature's {bytes, path} cell as an (H, W, 3) uint8 array."""
    from ..png import ImageDecodeError, decode_image

    data = (value or {}).get("bytes")
    if data is None and (value or {}).get("path"):
        file = root / str(value["path"])
        try:
            data = file.read_bytes()
        except OSError:
            raise LeRobotError(f"{file}: image file is missing ({path} column {key!r}, {where})") from None
    if data is None:
        raise LeRobotError(f"{path}: column {key!r} holds no image for {where}")
    try:
        return decode_image(data)
    except ImageDecodeError as exc:
        raise LeRobotError(f"{path}: column {key!r}: corrupt image for {where} ({_one_line(exc)})") from None


# --- observations -------------------------------------------------------------------------------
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

    def _episode(self, ep: int, frames: list[int], cache: dict[Path, Any], videos: dict[str, _VideoCursor]):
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
                images[name] = [_png_rgb(c, ds.root, path, key, f"episode {ep} frame {f}") for c, f in zip(cells, frames)]
                continue
            vpath = ds.video_file(ep, key)
            if key not in videos or videos[key].path != vpath:
                if key in videos:
                    videos.pop(key).close()
                videos[key] = _VideoCursor(vpath, key)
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

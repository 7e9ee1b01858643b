"""The metadata and tables of a LeRobot v3.0 dataset (the layout: ``lerobot.py``): meta/info.json,
the episode table and the tasks (``LeRobotDataset``; a v2.1 dataset too: its meta/episodes.jsonl
and meta/tasks.jsonl, one data file and one video per camera per episode, named by
``episode_chunk`` and ``episode_index``), and parquet files read as pyarrow tables and
number columns (``read_parquet``, ``column_matrix``). Also the error every reader module raises.

A dataset is untrusted input. Every file it names (``data_path``, ``video_path``, an image cell's
``path``, the parquet files found by pattern) is confined to the dataset folder: a relative path
without ``..``, whose real location (symlinks resolved) lies inside the folder's real location,
and a regular file (never a FIFO or a device). A symlink is followed when its target lies inside
the folder, so a dataset may share files between its own parts; one that leads outside it is
refused. (``confine`` widens the folder for a layout whose files are symlinks to a sibling store,
as a Hugging Face hub snapshot's are to its repository's ``blobs/``.) ``data_path`` and
``video_path`` are format templates checked when info.json is read: only the fields LeRobot fills
(``FIELDS``), integer specs such as ``03d`` no wider than ``MAX_FORMAT_WIDTH``. Indices and
lengths are integers in 0..``MAX_INDEX``; times are finite numbers.

pyarrow is imported on first use (the ``lerobot`` extra).
"""
from __future__ import annotations

import json
import math
import os
import re
import stat
import string
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import RoboartError
from ..regularfile import FileProblem, read_regular
from ..registry import require_package

EXTRA = "lerobot"
CAMERA_PREFIX = "observation.images."
STATE_KEY = "observation.state"
IMAGE_DTYPES = ("video", "image")
FIELDS = {"chunk_index": int, "file_index": int, "video_key": str}  # what data_path / video_path may name
# a v2.1 dataset names its files by episode (one data file and one video per camera per episode)
FIELDS_V2 = {"episode_chunk": int, "episode_index": int, "video_key": str}
MAX_JSONL_BYTES = 256 * 2**20  # meta/episodes.jsonl of a v2.1 dataset: ~100 bytes an episode
MAX_FORMAT_WIDTH = 20  # a zero-padded index field wider than this is no LeRobot layout (they use 03d)
MAX_INDEX = 10**9  # an episode, chunk, file, frame or task index, or an episode length, above this is refused
MAX_INFO_BYTES = 16 * 2**20  # meta/info.json is a few kB; a larger one is refused before it is parsed
MAX_FPS = 1e6
_INT_SPEC = re.compile(r"0?(\d{1,2})?d?")
_FEATURE_KEY = re.compile(r"[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*")  # dot-separated names: no '/', no '..'


class LeRobotError(RoboartError, ValueError):
    """A LeRobot dataset or option this reader cannot use; the message names the file and key."""


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (its type when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


# --- values and paths a dataset names -----------------------------------------------------------
def as_index(value: Any, where: str) -> int:
    """``value`` as an index in 0..MAX_INDEX (an integral float is accepted, as pandas writes them);
    anything else (None, NaN, a string, a negative or huge number) is one LeRobotError naming ``where``."""
    v = None
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        v = int(value)
    elif isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
        v = int(value)
    if v is None or not 0 <= v <= MAX_INDEX:
        raise LeRobotError(f"{where} must be an integer in 0..{MAX_INDEX}, got {_short(value)}")
    return v


def as_time(value: Any, where: str) -> float:
    """``value`` as a finite number of seconds (one LeRobotError naming ``where`` otherwise)."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)):
        try:
            v = float(value)
        except OverflowError:
            v = math.inf
        if math.isfinite(v) and abs(v) <= 1e12:
            return v
    raise LeRobotError(f"{where} must be a finite number of seconds, got {_short(value)}")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_feature_key(key: str, where: str) -> str:
    """An image or video feature key (it names a folder of the dataset): dot-separated names of
    letters, digits, '_' and '-' (``observation.images.top``)."""
    if not isinstance(key, str) or len(key) > 200 or not _FEATURE_KEY.fullmatch(key):
        raise LeRobotError(f"{where}: feature key {_short(key)} must be dot-separated names of letters, digits, "
                           f"'_' and '-' (such as 'observation.images.top')")
    return key


class PathTemplate:
    """A ``data_path`` / ``video_path`` of info.json, checked once: literal text and the fields of
    ``fields`` (name -> int or str), an int field with a spec such as ``03d`` at most
    MAX_FORMAT_WIDTH wide, a str field without a spec; no attribute, index or conversion."""

    def __init__(self, text: str, fields: Mapping[str, type], where: str) -> None:
        self.text, self.where = text, where
        allowed = ", ".join("{" + f + "}" for f in fields)
        try:
            parts = list(string.Formatter().parse(text))
        except ValueError as exc:
            raise LeRobotError(f"{where}: {_short(text)} is not a path template ({one_line(exc)})") from None
        for _, name, spec, conv in parts:
            if name is None:
                continue
            if name not in fields:
                raise LeRobotError(f"{where}: {_short(text)} names {{{_short(name)[1:-1]}}}; a path template "
                                   f"may name only {allowed}")
            if conv is not None:
                raise LeRobotError(f"{where}: {_short(text)}: field {{{name}}} has the conversion !{conv}; "
                                   f"a path template takes none")
            m = _INT_SPEC.fullmatch(spec or "")
            if spec and (fields[name] is not int or m is None or int(m.group(1) or 0) > MAX_FORMAT_WIDTH):
                raise LeRobotError(f"{where}: {_short(text)}: field {{{name}}} has the format {_short(spec)}; "
                                   f"use an integer format such as 03d, at most {MAX_FORMAT_WIDTH} wide")
        self.fields = fields

    def fill(self, **values: Any) -> str:
        return self.text.format(**values)


def is_inside(real: Path, root_real: Path) -> bool:
    return real == root_real or real.is_relative_to(root_real)


def open_regular(path: Path, what: str, limit: int | None = None) -> bytes:
    """The bytes of a regular file (a FIFO, a device or a folder is refused without blocking);
    more than ``limit`` bytes is refused before reading them."""
    try:
        return read_regular(path, limit)
    except FileProblem as exc:
        why = {"missing": f"{what} is missing", "unreadable": f"cannot read {what} ({exc.detail})",
               "not regular": f"{what} is not a regular file",
               "too large": f"{what} is {exc.size} bytes, more than the {limit} this reader reads",
               "grew": f"{what} is more than the {limit} bytes this reader reads"}[exc.reason]
        raise LeRobotError(f"{path}: {why}") from None


def check_regular(path: Path, what: str) -> Path:
    """``path`` if it is a regular file (followed symlinks included); missing or not regular: LeRobotError."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise LeRobotError(f"{path}: {what} file is missing") from None
    except OSError as exc:
        raise LeRobotError(f"{path}: cannot read {what} ({exc.strerror or type(exc).__name__})") from None
    if not stat.S_ISREG(st.st_mode):
        raise LeRobotError(f"{path}: {what} is not a regular file")
    return path


# --- parquet ------------------------------------------------------------------------------------
def read_parquet(path: Path, columns: Sequence[str] | None, what: str):
    """A pyarrow Table of ``columns`` (None: all); a missing or truncated file or a missing column
    is one LeRobotError line naming the file and the key."""
    pq = require_package("pyarrow.parquet", EXTRA, "pyarrow")
    check_regular(path, what)
    try:
        pf = pq.ParquetFile(path)
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ... for corrupt data
        raise LeRobotError(f"{path}: corrupt or truncated parquet file, {what} ({one_line(exc)})") from None
    if columns is not None:
        missing = [c for c in columns if c not in pf.schema_arrow.names]
        if missing:
            raise LeRobotError(f"{path}: column {missing[0]!r} is missing ({what})")
    try:
        return pf.read(columns=None if columns is None else list(columns))
    except Exception as exc:
        keys = "all columns" if columns is None else ", ".join(repr(c) for c in columns)
        raise LeRobotError(f"{path}: corrupt or truncated parquet file reading {keys} ({one_line(exc)})") from None


def column_matrix(table, key: str, path: Path) -> np.ndarray:
    """A (N, D) array of a fixed-size-list (or list, or scalar) column, in the column's own dtype."""
    import pyarrow as pa

    arr = table.column(key).combine_chunks()
    if arr.null_count:
        raise LeRobotError(f"{path}: column {key!r} has {arr.null_count} missing value(s)")
    t = arr.type
    number = (lambda v: pa.types.is_integer(v) or pa.types.is_floating(v))
    if pa.types.is_fixed_size_list(t) and number(t.value_type):
        flat = arr.flatten()
        if flat.null_count:
            raise LeRobotError(f"{path}: column {key!r} has {flat.null_count} missing value(s)")
        return flat.to_numpy(zero_copy_only=False).reshape(len(arr), t.list_size)
    if (pa.types.is_list(t) or pa.types.is_large_list(t)) and number(t.value_type):
        rows = arr.to_pylist()
        if len({len(r) for r in rows}) > 1:
            raise LeRobotError(f"{path}: column {key!r} holds lists of different lengths")
        if any(v is None for r in rows for v in r):
            raise LeRobotError(f"{path}: column {key!r} has missing value(s)")
        return np.asarray(rows, dtype=t.value_type.to_pandas_dtype()).reshape(len(rows), -1)
    if number(t):
        return arr.to_numpy(zero_copy_only=False).reshape(-1, 1)
    raise LeRobotError(f"{path}: column {key!r} has type {t}, not numbers")


# --- metadata -----------------------------------------------------------------------------------
_NOTICED: set[str] = set()


def _notice_v2(root: Path, version: str) -> None:
    """One line, once per dataset and process: a v2.1 dataset is read as it is."""
    import logging

    if str(root) not in _NOTICED:
        _NOTICED.add(str(root))
        logging.getLogger("roboart.datasets").warning(
            "%s: a LeRobot %s dataset, read in its own layout (LeRobot 0.7 reads only v3.0: convert it with "
            "python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=...)", root, version)


class LeRobotDataset:
    """The metadata of one v3.0 dataset: info.json, the episode table and the tasks.

    ``confine``: the folder every file must lie in (default the dataset folder; see the module
    docstring)."""

    def __init__(self, root: str | os.PathLike, confine: str | os.PathLike | None = None) -> None:
        self.root = Path(root)
        self.info_path = self.root / "meta" / "info.json"
        if not self.root.is_dir():
            raise LeRobotError(f"{self.root}: LeRobot dataset folder not found")
        self.real_root = Path(confine if confine is not None else self.root).resolve()
        if not is_inside(self.root.resolve(), self.real_root):
            raise LeRobotError(f"{self.root}: the dataset folder lies outside {confine}")
        if not self.info_path.exists():
            raise LeRobotError(f"{self.info_path}: not a LeRobot dataset (meta/info.json is missing)")
        data = open_regular(self.confined(self.info_path, "meta/info.json"), "meta/info.json", MAX_INFO_BYTES)
        try:
            info = json.loads(data.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LeRobotError(f"{self.info_path}: invalid JSON ({one_line(exc)})") from None
        except RecursionError:
            raise LeRobotError(f"{self.info_path}: invalid JSON (nested too deeply)") from None
        if not isinstance(info, dict):
            raise LeRobotError(f"{self.info_path}: must hold a JSON object")
        version = info.get("codebase_version")
        if not isinstance(version, str) or not version.startswith(("v3.", "v2.0", "v2.1")):
            raise LeRobotError(f"{self.info_path}: field 'codebase_version' is {_short(version)}; this reader reads "
                               f"LeRobot v3.0 and v2.1 datasets (LeRobot converts older ones)")
        self.version = 2 if version.startswith("v2.") else 3
        self.info = info
        self.fps = self._field("fps", (int, float))
        if not 0 < self.fps <= MAX_FPS:
            raise LeRobotError(f"{self.info_path}: field 'fps' must be a number in (0, {MAX_FPS:g}], "
                               f"got {_short(self.fps)}")
        self.fps = float(self.fps)
        self.features: dict[str, dict[str, Any]] = self._field("features", dict)
        self.data_path: str = self._field("data_path", str)
        fields = FIELDS if self.version == 3 else FIELDS_V2
        self.chunks_size = 1000
        if self.version == 2:  # one file per episode, in chunks of chunks_size episodes
            self.chunks_size = self._field("chunks_size", int)
            if not 1 <= self.chunks_size <= MAX_INDEX:
                raise LeRobotError(f"{self.info_path}: field 'chunks_size' must be an integer in 1..{MAX_INDEX}")
            _notice_v2(self.root, version)
        self.data_template = PathTemplate(self.data_path, {k: v for k, v in fields.items() if k != "video_key"},
                                          f"{self.info_path}: field 'data_path'")
        self.video_path: str | None = info.get("video_path")
        if self.video_path is not None and not isinstance(self.video_path, str):
            raise LeRobotError(f"{self.info_path}: field 'video_path' must be a path template or null")
        self.video_template = None if self.video_path is None else PathTemplate(
            self.video_path, fields, f"{self.info_path}: field 'video_path'")
        self.splits: dict[str, Any] = info.get("splits") or {}
        if not isinstance(self.splits, dict):
            raise LeRobotError(f"{self.info_path}: field 'splits' must map split names to episode ranges")
        self.episodes = self._read_episodes()
        self.tasks = self._read_tasks()

    def _field(self, key: str, kind) -> Any:
        v = self.info.get(key)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise LeRobotError(f"{self.info_path}: field {key!r} is missing or not a {getattr(kind, '__name__', 'number')}")
        return v

    # --- paths ----------------------------------------------------------------------------------
    def confined(self, path: Path, what: str) -> Path:
        """``path`` (under the dataset folder) if its real location lies inside the confined folder."""
        try:
            real = path.resolve()
        except (OSError, RuntimeError) as exc:  # a symlink loop
            raise LeRobotError(f"{path}: cannot resolve {what} ({one_line(exc)})") from None
        if not is_inside(real, self.real_root):
            raise LeRobotError(f"{path}: {what} is a symlink leading outside the dataset folder {self.root} "
                               f"(to {real})")
        return path

    def file(self, rel: Any, what: str, where: str) -> Path:
        """The dataset's file at the relative path ``rel`` a dataset names: no absolute path, no
        ``..``, no symlink leading outside (``where`` names the field that named it)."""
        if not isinstance(rel, str) or not rel or "\0" in rel or len(rel) > 4096:
            raise LeRobotError(f"{where}: {_short(rel)} is not a file path inside the dataset folder")
        p = PurePosixPath(rel.replace("\\", "/"))
        if p.is_absolute() or ".." in p.parts or PureWindowsPath(rel).drive:
            raise LeRobotError(f"{where}: {_short(rel)} leads outside the dataset folder {self.root}; paths in a "
                               f"dataset are relative to it, without '..'")
        return self.confined(self.root / p, what)

    def image_keys(self) -> list[str]:
        """The features that are camera images (dtype video or image), in info.json's order."""
        return [k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") in IMAGE_DTYPES]

    def _jsonl(self, name: str, keys: Sequence[str]) -> list[dict[str, Any]]:
        """The rows of a v2.1 ``meta/<name>`` (one JSON object a line), each with ``keys``."""
        path = self.confined(self.root / "meta" / name, f"meta/{name}")
        rows = []
        text = open_regular(path, f"meta/{name}", MAX_JSONL_BYTES).decode("utf-8", errors="replace")
        for n, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except (json.JSONDecodeError, RecursionError) as exc:
                raise LeRobotError(f"{path}: line {n} is not JSON ({one_line(exc)})") from None
            if not isinstance(row, dict) or any(k not in row for k in keys):
                raise LeRobotError(f"{path}: line {n} must be an object with {', '.join(keys)}")
            row["_file"] = path
            rows.append(row)
        return rows

    def _read_episodes_v2(self) -> dict[int, dict[str, Any]]:
        """v2.1's meta/episodes.jsonl, as rows shaped like v3.0's episode table (a video starts at 0)."""
        rows: dict[int, dict[str, Any]] = {}
        for row in self._jsonl("episodes.jsonl", ("episode_index", "length")):
            ep = as_index(row["episode_index"], f"{row['_file']}: field 'episode_index'")
            for key in self.image_keys():
                if self.features[key].get("dtype") == "video":
                    row[f"videos/{key}/from_timestamp"] = 0.0  # one video file per episode
            rows[ep] = row
        return dict(sorted(rows.items()))

    def _read_episodes(self) -> dict[int, dict[str, Any]]:
        """episode_index -> its row (stats columns left out), with ``_file`` = the parquet it came from."""
        if self.version == 2:
            return self._read_episodes_v2()
        pq = require_package("pyarrow.parquet", EXTRA, "pyarrow")
        folder = self.root / "meta" / "episodes"
        files = sorted(folder.glob("chunk-*/file-*.parquet")) if folder.is_dir() else []
        if not files:
            raise LeRobotError(f"{folder}: no chunk-*/file-*.parquet (the episode table)")
        rows: dict[int, dict[str, Any]] = {}
        for path in files:
            check_regular(self.confined(path, "the episode table"), "the episode table")
            try:
                names = pq.read_schema(path).names
            except Exception as exc:
                raise LeRobotError(f"{path}: corrupt or truncated parquet file, the episode table "
                                   f"({one_line(exc)})") from None
            cols = [c for c in names if not c.startswith("stats/")]
            for key in ("episode_index", "length", "data/chunk_index", "data/file_index"):
                if key not in cols:
                    raise LeRobotError(f"{path}: column {key!r} is missing (the episode table)")
            for row in read_parquet(path, cols, "the episode table").to_pylist():
                row["_file"] = path
                rows[as_index(row["episode_index"], f"{path}: column 'episode_index'")] = row
        return dict(sorted(rows.items()))

    def _read_tasks(self) -> dict[int, str]:
        if self.version == 2:
            if not (self.root / "meta" / "tasks.jsonl").exists():
                return {}
            return {as_index(r["task_index"], f"{r['_file']}: field 'task_index'"): str(r["task"])
                    for r in self._jsonl("tasks.jsonl", ("task_index", "task"))}
        path = self.root / "meta" / "tasks.parquet"
        if not path.exists() and not path.is_symlink():
            return {}
        table = read_parquet(self.confined(path, "the task table"), None, "the task table")
        pandas_meta = table.schema.pandas_metadata or {}
        text_cols = [c for c in (pandas_meta.get("index_columns") or []) if isinstance(c, str)] + ["task"]
        text_col = next((c for c in text_cols if c in table.column_names), None)
        if "task_index" not in table.column_names or text_col is None:
            raise LeRobotError(f"{path}: needs the columns 'task_index' and 'task' (or the task as pandas' index)")
        return {as_index(i, f"{path}: column 'task_index'"): str(t)
                for i, t in zip(table.column("task_index").to_pylist(), table.column(text_col).to_pylist())}

    def episode_column(self, episode: int, key: str) -> Any:
        row = self.episodes[episode]
        if row.get(key) is None:
            raise LeRobotError(f"{row['_file']}: column {key!r} is missing or empty for episode {episode}")
        return row[key]

    def episode_index(self, episode: int, key: str) -> int:
        """An index column of the episode table (a length, chunk or file index) as a checked int."""
        return as_index(self.episode_column(episode, key),
                        f"{self.episodes[episode]['_file']}: column {key!r} of episode {episode}")

    def episode_time(self, episode: int, key: str) -> float:
        return as_time(self.episode_column(episode, key),
                       f"{self.episodes[episode]['_file']}: column {key!r} of episode {episode}")

    def data_file(self, episode: int) -> Path:
        if self.version == 2:
            rel = self.data_template.fill(episode_chunk=episode // self.chunks_size, episode_index=episode)
            return self.file(rel, "the frame table", f"{self.info_path}: field 'data_path' for episode {episode}")
        rel = self.data_template.fill(chunk_index=self.episode_index(episode, "data/chunk_index"),
                                      file_index=self.episode_index(episode, "data/file_index"))
        return self.file(rel, "the frame table", f"{self.info_path}: field 'data_path' for episode {episode}")

    def video_file(self, episode: int, key: str) -> Path:
        if self.video_template is None:
            raise LeRobotError(f"{self.info_path}: field 'video_path' is missing, but feature {key!r} is a video")
        if self.version == 2:
            rel = self.video_template.fill(video_key=check_feature_key(key, str(self.info_path)),
                                           episode_chunk=episode // self.chunks_size, episode_index=episode)
            return self.file(rel, f"the video of feature {key!r}",
                             f"{self.info_path}: field 'video_path' for episode {episode}")
        rel = self.video_template.fill(video_key=check_feature_key(key, str(self.info_path)),
                                       chunk_index=self.episode_index(episode, f"videos/{key}/chunk_index"),
                                       file_index=self.episode_index(episode, f"videos/{key}/file_index"))
        return self.file(rel, f"the video of feature {key!r}",
                         f"{self.info_path}: field 'video_path' for episode {episode}")

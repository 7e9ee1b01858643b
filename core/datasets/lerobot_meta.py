"""The metadata and tables of a LeRobot v3.0 dataset (the layout: ``lerobot.py``): meta/info.json,
the episode table and the tasks (``LeRobotDataset``), and parquet files read as pyarrow tables and
number columns (``read_parquet``, ``column_matrix``). Also the error every reader module raises.

pyarrow is imported on first use (the ``lerobot`` extra).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import RoboartError
from ..registry import require_package

EXTRA = "lerobot"
CAMERA_PREFIX = "observation.images."
STATE_KEY = "observation.state"
IMAGE_DTYPES = ("video", "image")


class LeRobotError(RoboartError, ValueError):
    """A LeRobot dataset or option this reader cannot use; the message names the file and key."""


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (its type when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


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
            raise LeRobotError(f"{self.info_path}: invalid JSON ({one_line(exc)})") from None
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
                                   f"({one_line(exc)})") from None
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

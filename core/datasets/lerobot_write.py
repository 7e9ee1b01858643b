"""A LeRobot v3.0 dataset written from episodes: parquet through pyarrow, MP4 through PyAV.

::

    writer = LeRobotWriter(root, fps=10, cameras={"overhead": (96, 96)}, state_names=[...],
                           action_names=[...], robot_type="kuka_iiwa", codec="av1")
    writer.add_episode({"overhead": frames}, state, action, task="pick up the plum")  # (T, H, W, 3), (T, P), (T, A)
    writer.close()  # the episode table, tasks, stats and, last, meta/info.json

``camera_keys`` names a camera's feature otherwise (``{"image": "observation.image"}``), and
``features`` adds float32 vector features (``{"observation.environment_state": ["x", "y"]}``), given
per episode as ``add_episode(..., features={key: (T, D)})``.

The layout is LeRobot 0.4's own (``lerobot.py`` describes it; the test fixture was written by
LeRobot): camera ``<name>`` is the feature ``observation.images.<name>``, the state
``observation.state``, the action ``action``. ``codec`` "av1" (libsvtav1 with LeRobot's defaults:
crf 30, a keyframe every 2 frames) or "h264" (libx264, crf 23, the same keyframes) stores cameras as
video, yuv420p, one MP4 per camera shared by consecutive episodes (an episode is the time range
from_timestamp .. to_timestamp in it); "png" stores them as image features in the parquet
(lossless). Video loses detail to the chroma subsampling and the codec (tests/core/test_lerobot_write.py
measures it). A data file is closed after the episode that brings it to ``data_files_size_in_mb``, a
video file after the episode whose packets bring it to ``video_files_size_in_mb`` (the encoder holds
a few frames back, so a file may run over by them); a chunk holds ``chunks_size`` files. Per-episode statistics (the episode table) and their aggregate
(meta/stats.json) are what LeRobot's normalisation reads: min, max, mean, std, count, q01 .. q99
for every feature (cameras per channel in [0, 1]; state, action, timestamp and the indices), computed
and aggregated as LeRobot 0.7 does (``feature_stats``, ``aggregate_stats``).
"""
from __future__ import annotations

import contextlib
import json
import os
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ..registry import require_package
from .lerobot_meta import CAMERA_PREFIX, EXTRA, STATE_KEY, LeRobotError

CODECS: dict[str, tuple[str, dict[str, str]] | None] = {
    "av1": ("libsvtav1", {"crf": "30", "g": "2"}),  # LeRobot's default encoder and settings
    "h264": ("libx264", {"crf": "23", "g": "2"}),
    "png": None,  # image features in the parquet
}
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
INDEX_KEYS = ("frame_index", "episode_index", "index", "task_index")


def _next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    return (chunk, file + 1) if file + 1 < chunks_size else (chunk + 1, 0)


QUANTILE_BINS = 5000  # LeRobot 0.7's histogram resolution for quantiles


def histogram_quantile(column: np.ndarray, q: float, bins: int = QUANTILE_BINS) -> float:
    """One quantile of one column as LeRobot 0.7 estimates it: a histogram of ``bins`` equal bins
    from min - 1e-10 to max + 1e-10, the bin where the cumulative count first reaches q * N, and a
    linear interpolation inside it (the first bin gives its lower edge, an empty bin its edge)."""
    lo, hi = float(column.min()), float(column.max())
    edges = np.linspace(lo - 1e-10, hi + 1e-10, bins + 1)
    cum = np.cumsum(np.histogram(column, bins=edges)[0])
    target = q * len(column)
    i = int(np.searchsorted(cum, target))
    if i == 0:
        return float(edges[0])
    if i >= len(cum):
        return float(edges[-1])
    before, inside = cum[i - 1], cum[i] - cum[i - 1]
    if inside == 0:
        return float(edges[i])
    return float(edges[i] + (target - before) / inside * (edges[i + 1] - edges[i]))


def image_sample(n: int) -> np.ndarray:
    """The frames of an n-frame episode whose pixels enter its image statistics, as LeRobot 0.7
    picks them: every frame up to 100, else max(100, n ** 0.75) evenly spaced (capped at 10,000)."""
    k = n if n < 100 else max(100, min(int(n ** 0.75), 10_000))
    return np.round(np.linspace(0, n - 1, k)).astype(int)


def feature_stats(values: np.ndarray, image: bool = False) -> dict[str, np.ndarray]:
    """min, max, mean, std, count and quantiles over the first axis (frames), as LeRobot 0.7 computes
    an episode's: quantiles by ``histogram_quantile`` (a single frame: the mean); an image's
    (T, H, W, 3) uint8 per channel over the frames ``image_sample`` picks (count: every frame; a frame
    300 pixels or more across strided down to about 150, as LeRobot's), in
    [0, 1], shaped (3, 1, 1). The std is computed in float64 (LeRobot 0.4.4's writer squared the
    uint8 pixels and got image stds wrong; LeRobot 0.7 and this writer do not)."""
    count = len(values)
    if image:
        sub = values[image_sample(count)] if count else values
        h, w = sub.shape[1:3]
        if max(h, w) >= 300:  # LeRobot 0.7 keeps every k-th row and column of a large frame (about 150 left)
            k = int(w / 150) if w > h else int(h / 150)
            sub = sub[:, ::k, ::k]
        x = sub.reshape(-1, 3).astype(np.float64)
    else:
        x = values.reshape(len(values), -1).astype(np.float64)
    st = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x.mean(axis=0), "std": x.std(axis=0),
          "count": np.array([count])}
    for q in QUANTILES:
        st[f"q{round(q * 100):02d}"] = (np.array([histogram_quantile(x[:, j], q) for j in range(x.shape[1])])
                                        if len(x) >= 2 else st["mean"].copy())
    if image:
        st = {k: (v if k == "count" else (v / 255.0).reshape(3, 1, 1)) for k, v in st.items()}
    elif values.dtype.kind == "f":
        st = {k: (v if k == "count" else v.astype(np.float64)) for k, v in st.items()}
    return st


def aggregate_stats(per_episode: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The dataset's statistics from its episodes', as LeRobot 0.7 aggregates them: exact min, max,
    count-weighted mean and std; each quantile the envelope of the episodes' (the smallest for q01 ..
    q50, the largest for q90, q99: bounds, not a global quantile, which summaries cannot give)."""
    n = np.array([float(s["count"][0]) for s in per_episode])
    w = (n / n.sum()).reshape(-1, *([1] * np.ndim(per_episode[0]["mean"])))
    means = np.stack([s["mean"] for s in per_episode])
    mean = (w * means).sum(axis=0)
    var = (w * (np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2)).sum(axis=0)
    out = {"min": np.min([s["min"] for s in per_episode], axis=0), "max": np.max([s["max"] for s in per_episode], axis=0),
           "mean": mean, "std": np.sqrt(np.maximum(var, 0.0)), "count": np.array([int(n.sum())])}
    for k in per_episode[0]:
        if k.startswith("q") and k[1:].isdigit():
            stack = np.stack([s[k] for s in per_episode])
            out[k] = stack.min(axis=0) if int(k[1:]) <= 50 else stack.max(axis=0)
    return out


@contextlib.contextmanager
def _own_scheduling() -> Iterator[None]:
    """Keep the calling thread's scheduling policy across an encoder call. SVT-AV1 (libsvtav1, the
    AV1 encoder) switches the thread that opens it to SCHED_FIFO priority 99 when the process runs
    as root: every process started from it afterwards (worker pools, a browser) would then run
    real-time, and on two cores a real-time task spinning in the kernel starves what it waits for
    (it hung Chromium's zygote in the tests). Measured with PyAV 18.1.1 on 2026-12-18."""
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
            try:
                os.sched_setscheduler(0, policy, param)
            except OSError:  # pragma: no cover - lowering a policy needs no privilege
                pass


class _VideoFile:
    """One MP4 being written: frames in, packets muxed, bytes counted for the file-size limit."""

    def __init__(self, path: Path, codec: str, size: tuple[int, int], fps: float) -> None:
        av = require_package("av", EXTRA, "av")
        encoder, options = CODECS[codec]  # type: ignore[misc]
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr otherwise
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.frames, self.bytes = path, 0, 0
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(encoder, rate=Fraction(fps).limit_denominator(1001))
        self.stream.height, self.stream.width = size
        self.stream.pix_fmt = "yuv420p"
        self.stream.options = dict(options)

    def _mux(self, packets) -> None:
        for p in packets:
            self.bytes += p.size
            self.container.mux(p)

    def add(self, rgb: np.ndarray) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.frames
        with _own_scheduling():  # the encoder opens on the first frame
            self._mux(self.stream.encode(frame))
        self.frames += 1

    def close(self) -> None:
        with _own_scheduling():
            self._mux(self.stream.encode(None))
            self.container.close()


class LeRobotWriter:
    """Writes a v3.0 dataset at ``root`` (which must not hold one yet); see the module docstring."""

    def __init__(self, root: str | os.PathLike, fps: float, cameras: Mapping[str, tuple[int, int]],
                 state_names: Sequence[str] | None = None, action_names: Sequence[str] | None = None,
                 robot_type: str | None = None, codec: str = "av1", chunks_size: int = 1000,
                 data_files_size_in_mb: float = 100, video_files_size_in_mb: float = 200,
                 camera_keys: Mapping[str, str] | None = None,
                 features: Mapping[str, Sequence[str]] | None = None) -> None:
        self.pa = require_package("pyarrow", EXTRA, "pyarrow")
        self.pq = require_package("pyarrow.parquet", EXTRA, "pyarrow")
        if codec not in CODECS:
            raise LeRobotError(f"codec must be one of {', '.join(CODECS)}, got {codec!r}")
        if codec != "png":
            require_package("av", EXTRA, "av")
        self.root = Path(root)
        if (self.root / "meta").exists():
            raise LeRobotError(f"{self.root / 'meta'}: the folder already holds a LeRobot dataset; write into a new one")
        if not cameras:
            raise LeRobotError("a LeRobot dataset needs at least one camera")
        for name, (h, w) in cameras.items():
            if codec == "h264" and (h % 2 or w % 2):
                raise LeRobotError(f"camera {name!r} is {h}x{w}: h264 (yuv420p) needs an even width and height")
        self.fps = int(fps) if float(fps).is_integer() else float(fps)
        self.cameras = {str(k): (int(h), int(w)) for k, (h, w) in cameras.items()}
        self.camera_keys = {name: str((camera_keys or {}).get(name, CAMERA_PREFIX + name)) for name in self.cameras}
        unknown = set(camera_keys or {}) - set(self.cameras)
        if unknown:
            raise LeRobotError(f"camera_keys names camera(s) {sorted(unknown)} not in cameras {sorted(self.cameras)}")
        self.extra = {str(k): list(v) for k, v in (features or {}).items()}
        taken = set(self.camera_keys.values()) | {STATE_KEY, "action", "timestamp", *INDEX_KEYS}
        clash = sorted(taken & set(self.extra)) + sorted({k for k in self.camera_keys.values()
                                                          if list(self.camera_keys.values()).count(k) > 1})
        if clash:
            raise LeRobotError(f"feature key(s) {clash} given twice (camera_keys, features, state, action, indices)")
        self.state_names = None if state_names is None else list(state_names)
        self.action_names = None if action_names is None else list(action_names)
        self.robot_type, self.codec, self.chunks_size = robot_type, codec, int(chunks_size)
        self.data_limit = data_files_size_in_mb * 1024 * 1024
        self.video_limit = video_files_size_in_mb * 1024 * 1024
        self.data_size_mb, self.video_size_mb = data_files_size_in_mb, video_files_size_in_mb
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict[str, Any]] = []
        self.frames = 0
        self._data_at, self._data_rows, self._data_bytes = (0, 0), [], 0
        self._videos: dict[str, _VideoFile] = {}
        self._video_at = {name: (0, 0) for name in self.cameras}

    # --- features --------------------------------------------------------------------------------
    def key(self, camera: str) -> str:
        return self.camera_keys[camera]

    def features(self) -> dict[str, dict[str, Any]]:
        """info.json's features, in the order of the data file's columns."""
        feats: dict[str, dict[str, Any]] = {}
        for name, (h, w) in self.cameras.items():
            f: dict[str, Any] = {"dtype": "image" if self.codec == "png" else "video", "shape": [h, w, 3],
                                 "names": ["height", "width", "channels"]}
            if self.codec != "png":
                f["info"] = {"video.height": h, "video.width": w, "video.codec": self.codec,
                             "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": self.fps,
                             "video.channels": 3, "has_audio": False}
            feats[self.key(name)] = f
        for key, names in ((STATE_KEY, self.state_names), *self.extra.items(), ("action", self.action_names)):
            if names is not None:
                feats[key] = {"dtype": "float32", "shape": [len(names)], "names": list(names)}
        feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
        for key in INDEX_KEYS:
            feats[key] = {"dtype": "int64", "shape": [1], "names": None}
        return feats

    def _schema(self):
        pa = self.pa
        fields, hf = [], {}
        for key, f in self.features().items():
            if f["dtype"] == "image":
                fields.append(pa.field(key, pa.struct([("bytes", pa.binary()), ("path", pa.string())])))
                hf[key] = {"_type": "Image"}
            elif f["dtype"] == "video":
                continue  # videos live in the MP4 files
            elif key in (STATE_KEY, "action", *self.extra):
                fields.append(pa.field(key, pa.list_(pa.float32(), f["shape"][0])))
                hf[key] = {"feature": {"dtype": "float32", "_type": "Value"}, "length": f["shape"][0], "_type": "List"}
            else:
                fields.append(pa.field(key, pa.float32() if f["dtype"] == "float32" else pa.int64()))
                hf[key] = {"dtype": f["dtype"], "_type": "Value"}
        return pa.schema(fields, metadata={"huggingface": json.dumps({"info": {"features": hf}})})

    # --- episodes --------------------------------------------------------------------------------
    def add_episode(self, images: Mapping[str, np.ndarray], state: np.ndarray | None = None,
                    action: np.ndarray | None = None, task: str = "",
                    features: Mapping[str, np.ndarray] | None = None) -> int:
        """Append one episode (T frames); returns its episode_index."""
        from ..png import encode_png

        ep = len(self.episodes)
        if set(images) != set(self.cameras):
            raise LeRobotError(f"episode {ep}: cameras {sorted(images)}, the dataset's are {sorted(self.cameras)}")
        lengths = {len(v) for v in images.values()}
        features = dict(features or {})
        if set(features) != set(self.extra):
            raise LeRobotError(f"episode {ep}: features {sorted(features)}, the dataset's are {sorted(self.extra)}")
        vectors = {STATE_KEY: (state, self.state_names), "action": (action, self.action_names),
                   **{k: (features[k], names) for k, names in self.extra.items()}}
        for key, (arr, names) in vectors.items():
            if (arr is None) != (names is None):
                raise LeRobotError(f"episode {ep}: {key!r} is {'missing' if arr is None else 'not a feature of this dataset'}")
            if arr is not None:
                arr = np.asarray(arr)
                if arr.ndim != 2 or arr.shape[1] != len(names):
                    raise LeRobotError(f"episode {ep}: {key!r} has shape {arr.shape}, expected (T, {len(names)})")
                lengths.add(len(arr))
        if len(lengths) != 1 or not next(iter(lengths)):
            raise LeRobotError(f"episode {ep}: cameras, state and action must have the same number (>= 1) of frames")
        T = lengths.pop()
        for name, frames in images.items():
            if frames.shape[1:] != (*self.cameras[name], 3) or frames.dtype != np.uint8:
                raise LeRobotError(f"episode {ep}: camera {name!r} has {frames.dtype} {frames.shape[1:]}, expected "
                                   f"uint8 {(*self.cameras[name], 3)}")
        task_index = self.tasks.setdefault(str(task), len(self.tasks))
        cols: dict[str, Any] = {}
        stats: dict[str, dict[str, np.ndarray]] = {}
        row: dict[str, Any] = {"episode_index": ep, "tasks": [str(task)], "length": T}
        for name, frames in images.items():
            key = self.key(name)
            stats[key] = feature_stats(frames, image=True)
            if self.codec == "png":
                cols[key] = [{"bytes": encode_png(f), "path": None} for f in frames]
        for key, (arr, _) in vectors.items():
            if arr is not None:
                cols[key] = np.asarray(arr, np.float32)
                stats[key] = feature_stats(cols[key])
        cols["timestamp"] = (np.arange(T) / self.fps).astype(np.float32)
        cols["frame_index"] = np.arange(T, dtype=np.int64)
        cols["episode_index"] = np.full(T, ep, np.int64)
        cols["index"] = np.arange(self.frames, self.frames + T, dtype=np.int64)
        cols["task_index"] = np.full(T, task_index, np.int64)
        for key in ("timestamp", *INDEX_KEYS):
            stats[key] = feature_stats(cols[key])
        row.update(self._write_data(cols, T))
        if self.codec != "png":
            for name, frames in images.items():
                row.update(self._write_video(name, frames))
        row["stats"] = stats
        self.episodes.append(row)
        self.frames += T
        return ep

    def _write_data(self, cols: dict[str, Any], T: int) -> dict[str, Any]:
        pa = self.pa
        schema = self._schema()
        arrays = []
        for f in schema:
            v = cols[f.name]
            if isinstance(f.type, pa.FixedSizeListType):
                arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(v.ravel(), pa.float32()), f.type.list_size))
            else:
                arrays.append(pa.array(v, f.type))
        table = pa.Table.from_arrays(arrays, schema=schema)
        chunk, file = self._data_at
        self._data_rows.append(table)
        self._data_bytes += table.nbytes
        where = {"data/chunk_index": chunk, "data/file_index": file,
                 "dataset_from_index": self.frames, "dataset_to_index": self.frames + T}
        if self._data_bytes >= self.data_limit:
            self._flush_data()
        return where

    def _flush_data(self) -> None:
        if not self._data_rows:
            return
        chunk, file = self._data_at
        path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pq.write_table(self.pa.concat_tables(self._data_rows), path)
        self._data_rows, self._data_bytes = [], 0
        self._data_at = _next_file(chunk, file, self.chunks_size)

    def _write_video(self, name: str, frames: np.ndarray) -> dict[str, Any]:
        key = self.key(name)
        chunk, file = self._video_at[name]
        if name not in self._videos:
            path = self.root / VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
            self._videos[name] = _VideoFile(path, self.codec, self.cameras[name], self.fps)
        video = self._videos[name]
        start = video.frames
        for f in frames:
            video.add(f)
        where = {f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                 f"videos/{key}/from_timestamp": start / self.fps,
                 f"videos/{key}/to_timestamp": video.frames / self.fps}
        if video.bytes >= self.video_limit:
            self._videos.pop(name).close()
            self._video_at[name] = _next_file(chunk, file, self.chunks_size)
        return where

    # --- metadata --------------------------------------------------------------------------------
    def _stats_columns(self, stats: Mapping[str, np.ndarray], key: str, dtype: str) -> dict[str, Any]:
        out = {}
        for name, v in stats.items():
            exact_int = dtype == "int64" and name in ("min", "max")
            out[f"stats/{key}/{name}"] = (v.astype(np.int64) if exact_int or name == "count" else v.astype(np.float64)).tolist()
        return out

    def _write_episodes(self) -> None:
        feats = self.features()
        rows = []
        for ep in self.episodes:
            row = {k: v for k, v in ep.items() if k != "stats"}
            for key, st in ep["stats"].items():
                row.update(self._stats_columns(st, key, feats[key]["dtype"]))
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
            rows.append(row)
        path = self.root / EPISODES_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pq.write_table(self.pa.Table.from_pylist(rows), path)

    def _write_tasks(self) -> None:
        """task_index with the task as pandas' index column, as LeRobot reads it (pandas.read_parquet)."""
        pa = self.pa
        pandas_meta = {"index_columns": ["__index_level_0__"],
                       "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                           "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                       "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                    "numpy_type": "int64", "metadata": None},
                                   {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                    "numpy_type": "object", "metadata": None}],
                       "creator": {"library": "pyarrow", "version": pa.__version__}}
        schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.large_string())],
                           metadata={"pandas": json.dumps(pandas_meta)})
        table = pa.Table.from_pydict({"task_index": list(self.tasks.values()), "__index_level_0__": list(self.tasks)},
                                     schema=schema)
        self.pq.write_table(table, self.root / "meta" / "tasks.parquet")

    def _write_stats(self) -> None:
        keys = self.episodes[0]["stats"]
        stats = {k: {n: v.tolist() for n, v in aggregate_stats([e["stats"][k] for e in self.episodes]).items()}
                 for k in keys}
        (self.root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))

    def close(self) -> Path:
        """Finish every file; meta/info.json comes last (a dataset without it is not one)."""
        if not self.episodes:
            raise LeRobotError(f"{self.root}: cannot write a LeRobot dataset without episodes")
        self._flush_data()
        for video in self._videos.values():
            video.close()
        self._videos.clear()
        self._write_episodes()
        self._write_tasks()
        self._write_stats()
        info = {"codebase_version": "v3.0", "robot_type": self.robot_type, "total_episodes": len(self.episodes),
                "total_frames": self.frames, "total_tasks": len(self.tasks), "chunks_size": self.chunks_size,
                "data_files_size_in_mb": self.data_size_mb, "video_files_size_in_mb": self.video_size_mb,
                "fps": self.fps, "splits": {"train": f"0:{len(self.episodes)}"}, "data_path": DATA_PATH,
                "video_path": None if self.codec == "png" else VIDEO_PATH, "features": self.features()}
        (self.root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        return self.root

"""The LeRobot v3.0 writer: LeRobot's own layout (compared with the fixture LeRobot wrote), read back
by the reader, per codec (AV1 and H.264 lossy within a stated bound, PNG exact), over several
files and chunks and with other camera names."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

import pyarrow.parquet as pq

from roboart.core.datasets.lerobot import LeRobotDataset, LeRobotError, LeRobotOptions, LeRobotReader
from roboart.core.datasets.lerobot_write import LeRobotWriter

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"
STATE = ["x", "y", "z", "yaw", "gripper"]
ACTION = ["dx", "dy", "dz", "dyaw", "grip"]
# mean absolute difference (levels of 255) between frames written and read back, on the
# fixture's 96x96 frames; measured 2.3 (AV1) and 2.3 (H.264): yuv420p chroma alone costs 1.4
VIDEO_LOSS = {"av1": 3.0, "h264": 3.0}


@pytest.fixture(scope="module")
def episodes():
    """The fixture's episodes as the writer takes them: images, state, action (from its parquet), task."""
    frames = list(LeRobotReader(FIXTURE, LeRobotOptions.parse(timesteps="all")))
    data = pq.read_table(FIXTURE / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    out = []
    for ep in sorted({o.metadata["episode_index"] for o in frames}):
        obs = [o for o in frames if o.metadata["episode_index"] == ep]
        rows = [i for i, e in enumerate(data["episode_index"]) if e == ep]
        out.append({"images": {c: np.stack([o.images[c] for o in obs]) for c in ("overhead", "wrist")},
                    "state": np.stack([o.proprio for o in obs]),
                    "action": np.asarray([data["action"][i] for i in rows], np.float32),
                    "task": obs[0].instruction.text})
    return out


def _write(root, episodes, codec="av1", **kw):
    w = LeRobotWriter(root, 10, {"overhead": (96, 96), "wrist": (96, 96)}, STATE, ACTION, "kuka_iiwa", codec, **kw)
    for e in episodes:
        w.add_episode(e["images"], e["state"], e["action"], e["task"])
    return w.close()


def _read_back(root):
    return list(LeRobotReader(root, LeRobotOptions.parse(timesteps="all")))


@pytest.mark.parametrize("codec", ["av1", "h264", "png"])
def test_round_trip_per_codec(tmp_path, episodes, codec):
    root = _write(tmp_path / codec, episodes[:4], codec)
    back = _read_back(root)
    assert len(back) == sum(len(e["state"]) for e in episodes[:4])
    i = 0
    for ep, e in enumerate(episodes[:4]):
        for t in range(len(e["state"])):
            o = back[i]
            i += 1
            assert (o.metadata["episode_index"], o.timestep, o.instruction.text) == (ep, t, e["task"])
            assert o.proprio.dtype == np.float32 and np.array_equal(o.proprio, e["state"][t])
    for cam in ("overhead", "wrist"):
        src = np.concatenate([e["images"][cam] for e in episodes[:4]]).astype(int)
        got = np.stack([o.images[cam] for o in back])
        loss = np.abs(src - got).mean()
        assert loss == 0 if codec == "png" else 1.0 < loss <= VIDEO_LOSS[codec], (cam, loss)
    action = np.asarray(pq.read_table(root / "data" / "chunk-000" / "file-000.parquet")["action"].to_pylist(), np.float32)
    assert np.array_equal(action, np.concatenate([e["action"] for e in episodes[:4]]))
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.wrist"]["dtype"] == ("image" if codec == "png" else "video")
    if codec != "png":
        assert info["features"]["observation.images.wrist"]["info"]["video.codec"] == codec
        import av

        with av.open(str(root / "videos" / "observation.images.wrist" / "chunk-000" / "file-000.mp4")) as c:
            assert c.streams.video[0].codec_context.name in ({"av1": ("libdav1d", "av1"), "h264": ("h264",)}[codec])
            assert c.streams.video[0].format.name == "yuv420p"


def _schema(path):
    return [(f.name, str(f.type)) for f in pq.read_schema(path)]


def test_the_layout_is_lerobots(tmp_path, episodes):
    """Written from the fixture's own content, every file, column and type is the one LeRobot wrote."""
    root = _write(tmp_path / "ds", episodes)
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(FIXTURE).as_posix() for p in FIXTURE.rglob("*")
                           if p.is_file() and p.name not in ("README.md", "reference_frames.npz"))
    mine, theirs = (json.loads((r / "meta" / "info.json").read_text()) for r in (root, FIXTURE))
    assert mine == theirs  # every field, features included
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        assert _schema(root / rel) == _schema(FIXTURE / rel), rel
    assert pq.read_schema(root / "meta" / "tasks.parquet").pandas_metadata["index_columns"] == ["__index_level_0__"]
    assert pq.read_table(root / "meta" / "tasks.parquet").to_pylist() == \
        pq.read_table(FIXTURE / "meta" / "tasks.parquet").to_pylist()
    cols = [c for c in pq.read_schema(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").names
            if not c.startswith("stats/") and "timestamp" not in c]
    ep_mine, ep_theirs = (pq.read_table(r / "meta" / "episodes" / "chunk-000" / "file-000.parquet") for r in (root, FIXTURE))
    assert ep_mine.select(cols).to_pylist() == ep_theirs.select(cols).to_pylist()
    for c in ("videos/observation.images.wrist/from_timestamp", "videos/observation.images.wrist/to_timestamp"):
        np.testing.assert_allclose(ep_mine[c].to_pylist(), ep_theirs[c].to_pylist(), atol=1e-9)
    data_cols = ["observation.state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index"]
    assert pq.read_table(root / "data" / "chunk-000" / "file-000.parquet").select(data_cols).to_pylist() == \
        pq.read_table(FIXTURE / "data" / "chunk-000" / "file-000.parquet").select(data_cols).to_pylist()
    stats_mine, stats_theirs = (json.loads((r / "meta" / "stats.json").read_text()) for r in (root, FIXTURE))
    assert set(stats_mine) == set(stats_theirs)
    assert all(list(stats_mine[k]) == list(stats_theirs[k]) for k in stats_mine)
    for k in ("observation.state", "action", "frame_index", "index"):  # exact statistics of the same numbers
        for s in ("min", "max", "mean", "count"):
            np.testing.assert_allclose(stats_mine[k][s], stats_theirs[k][s], rtol=1e-6, atol=1e-7)
    assert np.array(stats_mine["observation.images.overhead"]["mean"]).shape == (3, 1, 1)


def _synthetic(rng, T, h, w):
    """Frames with a gradient and a block that moves, a 3-D state."""
    yy, xx = np.mgrid[:h, :w]
    frames = np.empty((T, h, w, 3), np.uint8)
    for t in range(T):
        img = np.stack([xx * 255 // w, yy * 255 // h, np.full_like(xx, 90)], axis=-1)
        y, x = (5 + 2 * t) % (h - 10), (7 + 3 * t) % (w - 10)
        img[y:y + 10, x:x + 10] = rng.integers(0, 255, 3)
        frames[t] = img
    return frames


@pytest.mark.parametrize("codec", ["png", "av1", "h264"])
def test_several_files_and_chunks_and_other_camera_names(tmp_path, codec):
    rng = np.random.default_rng(0)
    cams = {"top": (48, 64), "gripper_cam": (48, 64)}
    eps = [{"images": {c: _synthetic(rng, T, *cams[c]) for c in cams}, "state": rng.normal(size=(T, 3)).astype(np.float32),
            "task": f"task {T % 2}"} for T in (5, 7, 3, 6, 4)]
    w = LeRobotWriter(tmp_path / "ds", 15, cams, ["a", "b", "c"], None, codec=codec, chunks_size=2,
                      data_files_size_in_mb=1e-6, video_files_size_in_mb=1e-6)  # one episode per file
    for e in eps:
        w.add_episode(e["images"], e["state"], None, e["task"])
    root = w.close()
    data = sorted(p.relative_to(root).as_posix() for p in (root / "data").rglob("*.parquet"))
    assert data == ["data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet",
                    "data/chunk-001/file-000.parquet", "data/chunk-001/file-001.parquet", "data/chunk-002/file-000.parquet"]
    ds = LeRobotDataset(root)
    videos = {p for p in root.rglob("*.mp4")}
    used = {ds.video_file(e, f"observation.images.{c}") for e in ds.episodes for c in cams} if codec != "png" else set()
    # the encoder holds a few frames back, so a video file closes an episode or two after its limit
    assert videos == used and (codec == "png" or len(used) >= 2 * len(cams))
    assert ds.fps == 15 and "action" not in ds.features and ds.tasks == {0: "task 1", 1: "task 0"}
    back = _read_back(root)
    assert [o.cameras for o in back][0] == ["top", "gripper_cam"]
    assert [(o.metadata["episode_index"], o.timestep) for o in back] == \
        [(i, t) for i, e in enumerate(eps) for t in range(len(e["state"]))]
    for o in back:
        e = eps[o.metadata["episode_index"]]
        assert np.array_equal(o.proprio, e["state"][o.timestep]) and o.instruction.text == e["task"]
        for c in cams:
            loss = np.abs(o.images[c].astype(int) - e["images"][c][o.timestep]).mean()
            assert loss == 0 if codec == "png" else loss < 6, loss
    # the first and last frame of each episode only: the reader moves between files and chunks
    firsts = list(LeRobotReader(root, LeRobotOptions.parse(timesteps="0,-1", episodes="1,3:5")))
    assert [(o.metadata["episode_index"], o.timestep) for o in firsts] == [(1, 0), (1, 6), (3, 0), (3, 5), (4, 0), (4, 3)]


def test_writer_errors_are_one_line(tmp_path):
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    w = LeRobotWriter(tmp_path / "a", 10, {"cam": (8, 8)}, ["s"], codec="png")
    with pytest.raises(LeRobotError, match=r"^episode 0: cameras \['x'\], the dataset's are \['cam'\]$"):
        w.add_episode({"x": frames}, np.zeros((2, 1)))
    with pytest.raises(LeRobotError, match=r"^episode 0: camera 'cam' has uint8 \(8, 8, 3\)|expected"):
        w.add_episode({"cam": np.zeros((2, 6, 8, 3), np.uint8)}, np.zeros((2, 1)))
    with pytest.raises(LeRobotError, match=r"^episode 0: 'observation.state' has shape \(2, 2\), expected \(T, 1\)$"):
        w.add_episode({"cam": frames}, np.zeros((2, 2)))
    with pytest.raises(LeRobotError, match="same number"):
        w.add_episode({"cam": frames}, np.zeros((3, 1)))
    with pytest.raises(LeRobotError, match=r"without episodes$"):
        w.close()
    w.add_episode({"cam": frames}, np.zeros((2, 1)), task="t")
    w.close()
    with pytest.raises(LeRobotError, match="already holds a LeRobot dataset"):
        LeRobotWriter(tmp_path / "a", 10, {"cam": (8, 8)})
    with pytest.raises(LeRobotError, match=r"^camera 'cam' is 9x8: h264 \(yuv420p\) needs an even width and height$"):
        LeRobotWriter(tmp_path / "b", 10, {"cam": (9, 8)}, codec="h264")
    with pytest.raises(LeRobotError, match="^codec must be one of av1, h264, png, got 'vp9'$"):
        LeRobotWriter(tmp_path / "b", 10, {"cam": (8, 8)}, codec="vp9")


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="POSIX scheduling only")
def test_writing_av1_leaves_the_process_scheduling_as_it_was(tmp_path, episodes):
    """SVT-AV1 makes the thread that opens it SCHED_FIFO 99 when run as root; the writer puts the
    policy back, so that nothing started afterwards runs real-time."""
    before = (os.sched_getscheduler(0), os.sched_getparam(0))
    _write(tmp_path / "d", episodes[:1], codec="av1")
    assert (os.sched_getscheduler(0), os.sched_getparam(0)) == before

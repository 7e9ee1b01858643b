"""The LeRobot v3.0 reader on a dataset written by LeRobot itself: its frames match what LeRobot
returns, its options choose cameras, timesteps and episodes, and bad input is one line naming the
file and the key."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from roboart.cli import main
from roboart.core.datasets import lerobot_frames
from roboart.core.datasets.lerobot import (Episodes, LeRobotError, LeRobotOptions, LeRobotReader, Timesteps,
                                           import_lerobot, parse_cameras)
from roboart.core.observations import ObservationSet

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"


@pytest.fixture(scope="module")
def all_frames():
    """Every frame of the fixture, by (episode, frame)."""
    return {(o.metadata["episode_index"], o.timestep): o
            for o in LeRobotReader(FIXTURE, LeRobotOptions.parse(timesteps="all"))}


def test_the_fixture_matches_lerobots_own_frames(all_frames):
    ref = np.load(FIXTURE / "reference_frames.npz")
    keys = list(zip(ref["episode_index"].tolist(), ref["frame_index"].tolist()))
    assert len(keys) == 36 and len(all_frames) == 175
    for cam in ("overhead", "wrist"):
        got = np.stack([all_frames[k].images[cam] for k in keys]).astype(int)
        diff = np.abs(got - ref[cam]).mean(axis=(1, 2, 3))
        assert diff.max() <= 2.0, (cam, diff.max())  # measured: 0.0, LeRobot's pyav path exactly
        assert diff.mean() == 0.0
    state = np.stack([all_frames[k].proprio for k in keys])
    assert state.dtype == np.float32 and np.array_equal(state, ref["state"])  # states exactly
    assert [all_frames[k].instruction.text for k in keys] == [str(t) for t in ref["task"]]
    assert [all_frames[k].metadata["index"] for k in keys] == ref["index"].tolist()
    o = all_frames[(3, 0)]
    assert o.id == "episode_000003-t0000" and o.episode_id == "episode_000003" and o.cameras == ["overhead", "wrist"]
    assert o.instruction.camera is None and o.instruction.keypoint is None


def test_import_writes_the_chosen_frames_as_an_observation_set(tmp_path, all_frames):
    res = import_lerobot(FIXTURE, tmp_path / "obs", LeRobotOptions.parse(timesteps="0,-1", episodes="2:5"))
    assert res == {"observations": 6, "episodes": 3, "skipped_past_end": 0, "timesteps": "0,-1", "proprio": True, "features": [],
                   "cameras": {"overhead": "observation.images.overhead", "wrist": "observation.images.wrist"}}
    s = ObservationSet(tmp_path / "obs")
    assert s.manifest["proprio_dtype"] == "float32" and s.camera_shapes == {"overhead": (96, 96), "wrist": (96, 96)}
    lengths = {e: max(f for (ep, f) in all_frames if ep == e) for e in (2, 3, 4)}
    assert [(o.metadata["episode_index"], o.timestep) for o in s] == \
        [(e, f) for e in (2, 3, 4) for f in (0, lengths[e])]
    for o in s:  # PNG is lossless: the set holds exactly what the reader decoded
        ref = all_frames[(o.metadata["episode_index"], o.timestep)]
        assert all(np.array_equal(o.images[c], ref.images[c]) for c in o.cameras)
        assert np.array_equal(o.proprio, ref.proprio) and o.instruction == ref.instruction


def test_seeking_gives_the_frames_decoding_forward_does(monkeypatch, all_frames):
    monkeypatch.setattr(lerobot_frames, "SEEK_GAP_S", 0.0)  # seek before every frame
    for o in LeRobotReader(FIXTURE, LeRobotOptions.parse(timesteps="every:4")):
        ref = all_frames[(o.metadata["episode_index"], o.timestep)]
        assert all(np.array_equal(o.images[c], ref.images[c]) for c in o.cameras)


def test_cameras_are_chosen_and_renamed():
    r = LeRobotReader(FIXTURE, LeRobotOptions.parse(cameras="observation.images.wrist=gripper", episodes="0"))
    [o] = list(r)
    assert o.cameras == ["gripper"] and len(r) == 1
    opts = LeRobotOptions.parse(cameras={"observation.images.overhead": "top", "observation.images.wrist": "hand"})
    assert [o.cameras for o in LeRobotReader(FIXTURE, opts)][0] == ["top", "hand"]
    assert parse_cameras(["observation.images.top", "observation.image"]) == \
        (("observation.images.top", "top"), ("observation.image", "image"))
    with pytest.raises(LeRobotError, match="names a camera or a key twice"):
        parse_cameras("a=x,b=x")
    with pytest.raises(LeRobotError, match="camera names use letters"):
        parse_cameras({"observation.images.top": "a/b"})


@pytest.mark.parametrize("spec, length, frames, skipped", [
    ("0", 14, [0], 0), (0, 14, [0], 0), ("first", 5, [0], 0), ("last", 5, [4], 0), ("0,5,-1", 14, [0, 5, 13], 0),
    ([0, 20], 14, [0], 1), ("every:5", 12, [0, 5, 10], 0), ("every 1", 3, [0, 1, 2], 0), ("ALL", 3, [0, 1, 2], 0),
    ("-1,-1,13", 14, [13], 0),
])
def test_timesteps(spec, length, frames, skipped):
    got, n_skipped = Timesteps.parse(spec).frames(length)
    assert (list(got), n_skipped) == (frames, skipped)


@pytest.mark.parametrize("bad", ["x", "every:0", "", "1.5", True, [], [1, "a"], 2.0])
def test_bad_timesteps_name_the_option(bad):
    with pytest.raises(LeRobotError, match=r"^--timesteps must be 'all', 'every:N', or frame indices"):
        Timesteps.parse(bad, "--timesteps")


def test_episodes():
    splits = {"train": "0:3", "val": "3:5"}
    have = list(range(6))
    assert Episodes.parse(None).select(have, splits, "E", "I") == have
    assert Episodes.parse("1:3,5").select(have, splits, "E", "I") == [1, 2, 5]
    assert Episodes.parse([4, 0]).select(have, splits, "E", "I") == [0, 4]
    assert Episodes.parse("val").select(have, splits, "E", "I") == [3, 4]
    with pytest.raises(LeRobotError, match=r"^E: no episode 6 \(field 'episode_index' holds 0\.\.5, 6 episodes\)"):
        Episodes.parse("4:7").select(have, splits, "E", "I")
    with pytest.raises(LeRobotError, match=r"^I: no split 'test' in its field 'splits' \(it has: train, val\)"):
        Episodes.parse("test").select(have, splits, "E", "I")
    with pytest.raises(LeRobotError, match="^--episodes must be"):
        Episodes.parse("0:-1", "--episodes")


def test_episode_ranges_are_never_expanded():
    have = list(range(6))
    assert Episodes.parse("0:3,2:5,1").select(have, {}, "E", "I") == [0, 1, 2, 3, 4]  # overlapping ranges
    assert Episodes.parse("5:3,1").select(have, {}, "E", "I") == [1]  # an empty range names nothing
    with pytest.raises(LeRobotError, match=r"^E: no episode 6 "):
        Episodes.parse("0:100000000").select(have, {}, "E", "I")  # answered from the 6 episodes, at once
    with pytest.raises(LeRobotError, match=r"^E: no episode 3 "):
        Episodes.parse("4,0:4,7").select([0, 1, 2, 4, 7], {}, "E", "I")  # the first one missing is named
    with pytest.raises(LeRobotError, match=r"past the largest index"):
        Episodes.parse("0:100000000000").select(have, {}, "E", "I")
    with pytest.raises(LeRobotError, match=r"^I: field 'splits': split 'train' is 'a:b'"):
        Episodes.parse("train").select(have, {"train": "a:b"}, "E", "I")


def test_the_command_imports_and_prints_a_summary(tmp_path, capsys):
    out = tmp_path / "obs"
    assert main(["observations", "import-lerobot", str(FIXTURE), "--out", str(out), "--episodes", "train",
                 "--cameras", "observation.images.overhead"]) == 0
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"{out}: 12 observations from 12 episodes at timesteps 0")
    assert "cameras overhead (observation.images.overhead)" in err
    s = ObservationSet(out)
    assert len(s) == 12 and s.cameras == ["overhead"]
    assert [o.instruction.text for o in s][:2] == ["pick up the plum", "pick up the soup can"]
    # rerun into the same folder: replaced whole
    assert main(["observations", "import-lerobot", str(FIXTURE), "--out", str(out), "--timesteps", "all", "-q"]) == 0
    assert len(ObservationSet(out)) == 175 and capsys.readouterr().err == ""


# --- bad input: one line naming the file and the key ------------------------------------------
@pytest.fixture
def copy(tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(FIXTURE, dst)
    return dst


def _error(capsys, dataset, *extra):
    code = main(["observations", "import-lerobot", str(dataset), "--out", str(dataset.parent / "obs"), "-q", *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("roboart: error: "), err
    return err.strip()[len("roboart: error: "):]


def _edit_info(root, **changes):
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info))


def test_not_v3(copy, capsys):
    _edit_info(copy, codebase_version="v1.6")
    assert _error(capsys, copy) == (f"{copy}/meta/info.json: field 'codebase_version' is 'v1.6'; this reader reads "
                                    f"LeRobot v3.0 and v2.1 datasets (LeRobot converts older ones)")


def _v21(tmp_path, episodes=3, codec="av1"):
    """A LeRobot v2.1 dataset: one data file and one video per camera per episode, meta/*.jsonl.
    Each episode is written alone by the v3.0 writer (its files then hold that episode only, its
    video from time 0) and moved into v2.1's places."""
    from roboart.core.datasets.lerobot_write import LeRobotWriter

    rng = np.random.default_rng(1)
    root = tmp_path / "v21"
    (root / "meta").mkdir(parents=True)
    eps, frames_of = [], {}
    for ep in range(episodes):
        T = 4 + ep
        yy, xx = np.mgrid[0:32, 0:32]
        frames = np.stack([np.stack([(xx * 8 + 60 * ep) % 256, (yy * 8 + 30 * t) % 256, np.full_like(xx, 70 * ep)], -1)
                           for t in range(T)]).astype(np.uint8)  # smooth: what a video codec keeps
        frames_of[ep] = frames
        w = LeRobotWriter(tmp_path / f"one{ep}", fps=10, cameras={"top": (32, 32)}, state_names=["a", "b"],
                          action_names=["a", "b"], codec=codec)
        w.add_episode({"top": frames}, rng.normal(size=(T, 2)), rng.normal(size=(T, 2)), task=f"task {ep % 2}")
        one = w.close()
        info = json.loads((one / "meta" / "info.json").read_text())
        table = pq.read_table(one / "data" / "chunk-000" / "file-000.parquet")
        table = table.set_column(table.column_names.index("episode_index"), "episode_index",
                                 pa.array([ep] * T, pa.int64()))
        table = table.set_column(table.column_names.index("task_index"), "task_index", pa.array([ep % 2] * T, pa.int64()))
        (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{ep:06d}.parquet")
        if codec != "png":
            video = root / "videos" / "chunk-000" / "observation.images.top" / f"episode_{ep:06d}.mp4"
            video.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(one / "videos" / "observation.images.top" / "chunk-000" / "file-000.mp4", video)
        eps.append({"episode_index": ep, "tasks": [f"task {ep % 2}"], "length": T})
    info.update(codebase_version="v2.1", total_episodes=episodes, chunks_size=1000,
                data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                video_path=None if codec == "png" else
                "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
                splits={"train": f"0:{episodes}"})
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    (root / "meta" / "tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": f"task {i}"}) + "\n"
                                                       for i in range(2)))
    return root, frames_of


pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")


@pytest.mark.parametrize("codec", ["png", "av1"])
def test_a_v21_dataset_is_read_in_its_own_layout_with_a_notice(tmp_path, codec, caplog):
    root, frames_of = _v21(tmp_path, codec=codec)
    with caplog.at_level("WARNING", logger="roboart.datasets"):
        obs = list(LeRobotReader(root, LeRobotOptions.parse(timesteps="all")))
    notices = [r.getMessage() for r in caplog.records if "v2.1 dataset" in r.getMessage()]
    assert len(notices) == 1 and "convert_dataset_v21_to_v30" in notices[0]
    assert [(o.metadata["episode_index"], o.timestep) for o in obs] == [(e, t) for e in range(3) for t in range(4 + e)]
    assert [o.instruction.text for o in obs if o.timestep == 0] == ["task 0", "task 1", "task 0"]
    for o in obs:
        want = frames_of[o.metadata["episode_index"]][o.timestep]
        diffs = [np.abs(o.images["top"].astype(int) - f).mean() for f in frames_of[o.metadata["episode_index"]]]
        diff = np.abs(o.images["top"].astype(int) - want).mean()
        # AV1 is lossy (32x32 frames with sharp edges: ~10 levels off), but the frame is the right one
        assert diff == 0 if codec == "png" else (diff < 12 and diff == min(diffs))
    # each video frame is its own episode's (a frame of another episode would differ as much as noise)
    if codec != "png":
        other = np.abs(obs[0].images["top"].astype(int) - frames_of[1][0]).mean()
        assert other > np.abs(obs[0].images["top"].astype(int) - frames_of[0][0]).mean() + 20
    (root / "meta" / "episodes.jsonl").write_text("{not json\n")
    with pytest.raises(LeRobotError, match=r"episodes.jsonl: line 1 is not JSON"):
        LeRobotReader(root)


def test_not_a_dataset(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert _error(capsys, tmp_path / "empty") == f"{tmp_path}/empty/meta/info.json: not a LeRobot dataset " \
                                                 f"(meta/info.json is missing)"
    assert _error(capsys, tmp_path / "nowhere") == f"{tmp_path}/nowhere: LeRobot dataset folder not found"


def test_missing_video_file(copy, capsys):
    video = copy / "videos" / "observation.images.wrist" / "chunk-000" / "file-000.mp4"
    video.unlink()
    assert _error(capsys, copy) == f"{video}: video file is missing (feature 'observation.images.wrist')"


def test_corrupt_video_file(copy, capsys):
    video = copy / "videos" / "observation.images.overhead" / "chunk-000" / "file-000.mp4"
    video.write_bytes(b"\0" * 1000)
    err = _error(capsys, copy)
    assert err.startswith(f"{video}: not a readable video (feature 'observation.images.overhead': ")


def _edit_episode(root, episode, column, value):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(path)
    values = t[column].to_pylist()
    values[episode] = value
    i = t.schema.get_field_index(column)
    pq.write_table(t.set_column(i, t.schema.field(i), pa.array(values, t.schema.field(i).type)), path)


def test_a_time_range_outside_the_video_names_the_frame(copy, capsys):
    video = copy / "videos" / "observation.images.overhead" / "chunk-000" / "file-000.mp4"
    _edit_episode(copy, 2, "videos/observation.images.overhead/from_timestamp", 30.0)  # the video is 17.5 s
    assert _error(capsys, copy, "--episodes", "2") == (
        f"{video}: no frame at 30.0000 s for episode 2 frame 0 (feature 'observation.images.overhead'; "
        f"the video ends before it)")
    _edit_episode(copy, 2, "videos/observation.images.overhead/from_timestamp", 3.05)  # half a frame off
    assert _error(capsys, copy, "--episodes", "2") == (
        f"{video}: no frame at 3.0500 s for episode 2 frame 0 (feature 'observation.images.overhead'; "
        f"the next frame is at 3.1000 s)")


def test_unknown_camera_key(capsys):
    assert _error(capsys, FIXTURE, "--cameras", "observation.images.top") == (
        f"{FIXTURE}/meta/info.json: field 'features' has no image or video feature 'observation.images.top' "
        f"(it has: observation.images.overhead, observation.images.wrist)")


@pytest.mark.parametrize("which, what", [("data/chunk-000/file-000.parquet", "the frame table"),
                                         ("meta/episodes/chunk-000/file-000.parquet", "the episode table"),
                                         ("meta/tasks.parquet", "the task table")])
def test_truncated_parquet(copy, capsys, which, what):
    path = copy / which
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    err = _error(capsys, copy)
    assert err.startswith(f"{path}: corrupt or truncated parquet file, {what} (")


def test_missing_column_and_data_file(copy, capsys):
    import pyarrow.parquet as pq

    path = copy / "data" / "chunk-000" / "file-000.parquet"
    pq.write_table(pq.read_table(path).drop_columns(["frame_index"]), path)
    assert _error(capsys, copy) == f"{path}: column 'frame_index' is missing (the frame table)"
    path.unlink()
    assert _error(capsys, copy) == f"{path}: the frame table file is missing"


def test_a_frame_missing_from_the_data(copy, capsys):
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    path = copy / "data" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(path)
    pq.write_table(t.filter(pc.invert(pc.and_(pc.equal(t["episode_index"], 1), pc.equal(t["frame_index"], 3)))), path)
    assert _error(capsys, copy, "--timesteps", "all") == (
        f"{path}: episode 1 has no row with 'frame_index' 3 (meta/episodes says its length is 16)")


def test_no_frame_at_the_timesteps(capsys):
    assert _error(capsys, FIXTURE, "--timesteps", "100") == (
        f"{FIXTURE}: no frame at timesteps '100' in the 12 episode(s) chosen")


def test_a_missing_extra_is_one_line_naming_it(monkeypatch, capsys):
    import importlib

    real = importlib.import_module

    def no_av(name, *a, **k):
        if name == "av":
            raise ImportError("No module named 'av'")
        return real(name, *a, **k)

    monkeypatch.setattr(importlib, "import_module", no_av)
    err = _error(capsys, FIXTURE)
    assert err == "this backend needs the package 'av': install it with pip install 'roboart[lerobot]'"


def test_a_hub_snapshots_symlinks_are_followed_only_inside_the_folder_named_to_confine(tmp_path):
    """A Hugging Face hub snapshot's files are symlinks into its repository's blobs/: outside the
    snapshot folder, so refused by default, read when ``confine`` names the repository."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from hf_cache import put

    snapshot = put(tmp_path / "hub", "org/kuka", FIXTURE, "a" * 40)
    with pytest.raises(LeRobotError, match="a symlink leading outside the dataset folder"):
        LeRobotReader(snapshot)
    repo = snapshot.parents[1]
    [o] = list(LeRobotReader(snapshot, LeRobotOptions.parse(episodes="3"), confine=repo))
    assert o.id == "episode_000003-t0000" and o.cameras == ["overhead", "wrist"]
    with pytest.raises(LeRobotError, match="lies outside"):
        LeRobotReader(snapshot, confine=tmp_path / "elsewhere")


def test_an_import_killed_midway_is_cleaned_up_by_the_next_one(tmp_path):
    """What a killed import leaves beside --out (a marked folder named by its pid) goes when that
    process is gone; a live one's stays, and so does anything without the marker."""
    import subprocess
    import sys

    out = tmp_path / "obs"
    dead = tmp_path / ".obs.import-4194000-abc"
    unmarked = tmp_path / ".obs.import-4194001-abc"
    live_proc = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.readline()"], stdin=subprocess.PIPE)
    live = tmp_path / f".obs.import-{live_proc.pid}-abc"
    try:
        for d in (dead, live):
            d.mkdir()
            (d / ".roboart-import.json").write_text("{}")
        unmarked.mkdir()
        (unmarked / "keep.txt").write_text("mine")
        import_lerobot(FIXTURE, out, LeRobotOptions.parse(episodes="0"))
        assert not dead.exists() and live.exists() and (unmarked / "keep.txt").is_file()
        assert (out / ".roboart-import.json").is_file() and len(ObservationSet(out)) == 1
    finally:
        live_proc.communicate(b"\n", timeout=30)

"""`roboart sim collect --format lerobot`: the cell's demonstrations as a LeRobot v3.0 dataset.

The fixture tests/data/lerobot_v3_kuka_pick_sim was written by LeRobot 0.4.4 from the cell's
seeds 500000-500011, so a collection of the same seeds must give the same dataset: the same
states, actions, tasks and episode table exactly, and frames within the codec's loss."""
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")
pytest.importorskip("pyarrow")
pytest.importorskip("av")

import pyarrow.parquet as pq

from roboart.cli import main
from roboart.core.datasets.lerobot import LeRobotOptions, LeRobotReader
from roboart.sim.collect import episode_path, load_episode

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"
SEEDS = [500000, 500001, 500002]
# mean absolute difference (levels of 255) of the frames read back from the renders collected:
# measured 3.58 / 3.42 (AV1, overhead / wrist): LeRobot's own writer loses 3.58 / 3.59 on them
AV1_LOSS = 4.5


def _collect(out, *extra):
    return main(["sim", "collect", "--episodes", str(len(SEEDS)), "--seed-offset", str(SEEDS[0]), "--out", str(out),
                 "--format", "lerobot", "-q", *extra])


def _all(root, episodes=None):
    return list(LeRobotReader(root, LeRobotOptions.parse(timesteps="all", episodes=episodes)))


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "demos"
    assert _collect(out) == 0
    return out


def test_collect_writes_the_dataset_lerobot_writes(collected):
    summary = json.loads((collected / "collect.json").read_text())
    assert summary["format"] == "lerobot" and summary["lerobot"]["seeds"] == SEEDS
    assert not (collected / "observations").exists()  # the reader makes observation sets from the dataset
    mine, theirs = (json.loads((r / "meta" / "info.json").read_text()) for r in (collected, FIXTURE))
    assert {k: v for k, v in mine.items() if not k.startswith("total") and k != "splits"} == \
        {k: v for k, v in theirs.items() if not k.startswith("total") and k != "splits"}
    assert (mine["total_episodes"], mine["total_frames"]) == (3, 45)
    ep = "meta/episodes/chunk-000/file-000.parquet"
    cols = ["episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index"]
    assert pq.read_table(collected / ep).select(cols).to_pylist() == pq.read_table(FIXTURE / ep).select(cols).slice(0, 3).to_pylist()
    data = "data/chunk-000/file-000.parquet"
    cols = ["observation.state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index"]
    assert pq.read_table(collected / data).select(cols).to_pylist() == \
        pq.read_table(FIXTURE / data).select(cols).slice(0, 45).to_pylist()  # states and actions exactly


def test_collect_reads_back_up_to_the_codec_loss(collected):
    back, theirs = _all(collected), _all(FIXTURE, "0:3")
    renders = [load_episode(episode_path(collected, s)) for s in SEEDS]
    assert [(o.episode_id, o.timestep, o.instruction.text) for o in back] == \
        [(o.episode_id, o.timestep, o.instruction.text) for o in theirs]
    assert np.array_equal(np.stack([o.proprio for o in back]), np.concatenate([e["proprio"] for e in renders]))
    for cam in ("overhead", "wrist"):
        src = np.concatenate([e[cam] for e in renders]).astype(int)
        got = np.stack([o.images[cam] for o in back])
        lerobots = np.stack([o.images[cam] for o in theirs])
        assert 1.0 < np.abs(src - got).mean() <= AV1_LOSS
        assert np.abs(lerobots.astype(int) - got).mean() <= 3.0  # two encodes of the same renders


def test_png_is_exact_and_a_rerun_rebuilds(tmp_path):
    out = tmp_path / "demos"
    assert _collect(out, "--codec", "png") == 0
    assert not (out / "videos").exists()
    back = _all(out)
    renders = [load_episode(episode_path(out, s)) for s in SEEDS]
    for cam in ("overhead", "wrist"):
        assert np.array_equal(np.stack([o.images[cam] for o in back]), np.concatenate([e[cam] for e in renders]))
    # one more seed: the three collected are reused and the dataset is rebuilt with four episodes, as video
    assert main(["sim", "collect", "--episodes", "4", "--seed-offset", str(SEEDS[0]), "--out", str(out),
                 "--format", "lerobot", "--codec", "h264", "-q"]) == 0
    summary = json.loads((out / "collect.json").read_text())
    assert summary["collected"] == 1 and summary["lerobot"]["episodes"] == 4
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 4 and info["features"]["observation.images.wrist"]["info"]["video.codec"] == "h264"
    assert len(_all(out)) == info["total_frames"] and not (out / "lerobot.tmp").exists()

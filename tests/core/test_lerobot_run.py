"""`roboart run` with LeRobot datasets as S_nom and S_val: the config's table, the content-keyed
import cache, and the run store's record of the sets."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from pipeline_doubles import register_doubles, write_config
from roboart.cli import main
from roboart.core.config import ConfigError, RunConfig
from roboart.core.datasets import lerobot
from roboart.core.datasets.sources import LeRobotSource, import_key, open_observations
from roboart.core.observations import ObservationSet
from roboart.core.runstore import RunStore

register_doubles()

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"
NOMINAL = '{ lerobot = "%s", timesteps = "all", episodes = "0:8" }'
VAL = '{ lerobot = "%s", timesteps = "0,-1", episodes = "8:12" }'


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOART_DATASET_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _config(root, nominal=NOMINAL % FIXTURE, val=VAL % FIXTURE, **kw):
    cfg = write_config(root, {"nominal": root / "NOM", "val": root / "VAL"}, n_per_factor=4, **kw)
    text = cfg.read_text().replace('nominal = "NOM"', f"nominal = {nominal}").replace('val = "VAL"', f"val = {val}")
    cfg.write_text(text)
    return cfg


def test_roboart_run_takes_lerobot_datasets_as_s_nom_and_s_val(tmp_path, cache, monkeypatch, capsys):
    cfg = _config(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    pred = json.loads((out / "predictions.json").read_text())["policies"]["toy"]
    assert pred["n_val"] == 8 and set(pred["factors"]) == {"light_red", "mat_blue"}
    store = RunStore.open(out)
    assert store.config["observations"]["nominal"] == {"lerobot": str(FIXTURE), "cameras": None,
                                                       "timesteps": "all", "episodes": "0:8"}
    lengths = [14, 16, 15, 13, 13, 13, 13, 16]  # episodes 0..7 (meta/episodes)
    assert len(store.observation_ids("nominal")) == sum(lengths)
    assert store.observation_ids("val")[:2] == ["episode_000008-t0000", "episode_000008-t0013"]
    store.close()
    imports = sorted(p.name for p in cache.iterdir())
    assert len(imports) == 2 and all(n.startswith("lerobot-") for n in imports)

    # a rerun (and a rescore from the stored config) decodes nothing: the imports are cached
    calls = []
    real = lerobot.import_lerobot
    monkeypatch.setattr(lerobot, "import_lerobot", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    assert main(["rescore", str(out), "--r-nom", "0.6", "-q"]) == 0
    assert calls == [] and sorted(p.name for p in cache.iterdir()) == imports

    # the cached import is the set `roboart observations import-lerobot` writes: same image bytes,
    # so the run's content-keyed caches are the same for either
    folder = tmp_path / "val_folder"
    assert main(["observations", "import-lerobot", str(FIXTURE), "--out", str(folder), "--timesteps", "0,-1",
                 "--episodes", "8:12", "-q"]) == 0
    a, b = ObservationSet(folder), open_observations(RunConfig.load(cfg).observations.val)
    assert a.ids == b.ids and all(a.image_bytes(i, c) == b.image_bytes(i, c) for i in range(len(a)) for c in a.cameras)
    assert all(np.array_equal(a.proprio_row(i), b.proprio_row(i)) for i in range(len(a)))


def test_the_cache_key_follows_content_and_options(tmp_path):
    copy = tmp_path / "ds"
    shutil.copytree(FIXTURE, copy)
    opts = lerobot.LeRobotOptions.parse(timesteps="0")
    key = import_key(LeRobotSource(FIXTURE, opts))
    assert import_key(LeRobotSource(copy, opts)) == key  # the same files elsewhere: the same import
    assert import_key(LeRobotSource(FIXTURE, lerobot.LeRobotOptions.parse(timesteps="0", episodes="0:3"))) != key
    tasks = copy / "meta" / "tasks.parquet"
    import pyarrow.parquet as pq

    t = pq.read_table(tasks)
    import pyarrow as pa

    field = t.schema.field(1)
    pq.write_table(t.set_column(1, field, pa.array([f"{s}!" for s in t.column(1).to_pylist()], field.type)), tasks)
    assert import_key(LeRobotSource(copy, opts)) != key
    assert open_observations(LeRobotSource(copy, opts))[0].instruction.text == "pick up the plum!"


def test_the_config_table_round_trips_and_its_errors_name_the_field(tmp_path):
    cfg = _config(tmp_path, val='{ lerobot = "%s", cameras = { "observation.images.wrist" = "wrist" } }' % FIXTURE)
    c = RunConfig.load(cfg)
    assert c.observations.val == LeRobotSource(FIXTURE, lerobot.LeRobotOptions.parse(
        cameras={"observation.images.wrist": "wrist"}))
    assert c.observations.edit_dir == c.observations.val
    assert RunConfig.from_json(c.to_json()).observations == c.observations
    rel = _config(tmp_path, nominal='{ lerobot = "ds", episodes = "train" }')
    (tmp_path / "ds").mkdir()
    assert RunConfig.load(rel).observations.nominal.path == (tmp_path / "ds").resolve()  # relative to the config

    for nominal, message in [
        ('{ lerobot = "%s", timesteps = "x" }' % FIXTURE,
         "config field 'observations.nominal.timesteps' must be 'all', 'every:N', or frame indices"),
        ('{ lerobot = "%s", episodes = "a-b:c" }' % FIXTURE, "config field 'observations.nominal.episodes' must be"),
        ('{ lerobot = "%s", cameras = 3 }' % FIXTURE, "config field 'observations.nominal.cameras' must be a string or a table or a list, got 3"),
        ('{ lerobot = "%s", frames = "0" }' % FIXTURE, "config field 'observations.nominal.frames' is not a known field"),
        ('{ lerobot = "nowhere" }', "config field 'observations.nominal.lerobot': directory not found"),
        ('{ path = "x" }', "config field 'observations.nominal.path' is not a known field"),
    ]:
        with pytest.raises(ConfigError) as e:
            RunConfig.load(_config(tmp_path, nominal=nominal))
        assert message in str(e.value) and "\n" not in str(e.value)


def test_run_errors_from_the_dataset_are_one_line(tmp_path, capsys):
    copy = tmp_path / "ds"
    shutil.copytree(FIXTURE, copy)
    info = json.loads((copy / "meta" / "info.json").read_text())
    (copy / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v1.6"}))
    assert main(["run", str(_config(tmp_path, nominal=NOMINAL % copy)), "--out", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{copy}/meta/info.json: field 'codebase_version' is 'v1.6'" in err
    assert not (tmp_path / "run").exists()  # refused before the run directory is made
    cfg = _config(tmp_path, val='{ lerobot = "%s", cameras = ["observation.images.top"] }' % FIXTURE)
    assert main(["run", str(cfg), "--out", str(tmp_path / "run"), "-q"]) == 2
    assert "no image or video feature 'observation.images.top'" in capsys.readouterr().err
    # S_val inside S_nom is refused as for folders
    cfg = _config(tmp_path, val='{ lerobot = "%s", timesteps = "0", episodes = "0:4" }' % FIXTURE)
    assert main(["run", str(cfg), "--out", str(tmp_path / "run2"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "share 4 of 4 observation(s)" in err and "lerobot-" not in err  # the datasets, not their cache folders
    assert f"S_val ({FIXTURE} (LeRobot, timesteps 0, episodes 0:4))" in err and "episode_000000-t0000" in err


def _hub_snapshot(cache, repo_id, commit="89abcdef" * 5):
    """The fixture as huggingface_hub lays a downloaded dataset out: datasets--ORG--NAME/snapshots/<commit>."""
    repo = cache / ("datasets--" + repo_id.replace("/", "--"))
    shutil.copytree(FIXTURE, repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    return repo / "snapshots" / commit


def test_a_dataset_named_by_repo_id_is_found_where_lerobot_keeps_it(tmp_path, monkeypatch):
    home = tmp_path / "hf" / "lerobot"
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_LEROBOT_HOME", raising=False)
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    nominal = '{ lerobot = "me/kuka_pick", episodes = "0:2" }'
    with pytest.raises(ConfigError, match=r"dataset 'me/kuka_pick': no folder of that name beside the config, and not "
                                          r"in LeRobot's or the Hugging Face cache .*hf download me/kuka_pick "
                                          r"--repo-type dataset"):
        RunConfig.load(_config(tmp_path, nominal=nominal))
    # the hub cache (huggingface_hub's layout under $HF_HOME/hub)
    snap = _hub_snapshot(tmp_path / "hf" / "hub", "me/kuka_pick")
    c = RunConfig.load(_config(tmp_path, nominal=nominal))
    assert c.observations.nominal.path == snap and c.observations.nominal.repo_id == "me/kuka_pick"
    assert c.observations.nominal.to_json()["lerobot"] == "me/kuka_pick"
    assert RunConfig.from_json(c.to_json()).observations.nominal == c.observations.nominal
    # LeRobot 0.7's own download cache wins over the hub's, and its local root over both
    snap2 = _hub_snapshot(home / "hub", "me/kuka_pick", commit="12345678" * 5)
    assert RunConfig.load(_config(tmp_path, nominal=nominal)).observations.nominal.path == snap2
    shutil.copytree(FIXTURE, home / "me" / "kuka_pick")
    assert RunConfig.load(_config(tmp_path, nominal=nominal)).observations.nominal.path == home / "me" / "kuka_pick"
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "elsewhere"))  # $HF_LEROBOT_HOME moves LeRobot's root
    assert RunConfig.load(_config(tmp_path, nominal=nominal)).observations.nominal.path == snap
    # a revision picks the snapshot its ref names; a folder of that name beside the config wins
    (tmp_path / "hf" / "hub" / "datasets--me--kuka_pick" / "refs" / "v3.0").write_text("89abcdef" * 5)
    pinned = RunConfig.load(_config(tmp_path, nominal='{ lerobot = "me/kuka_pick", revision = "v3.0" }'))
    assert pinned.observations.nominal.path == snap and pinned.observations.nominal.revision == "v3.0"
    shutil.copytree(FIXTURE, tmp_path / "me" / "kuka_pick")
    assert RunConfig.load(_config(tmp_path, nominal=nominal)).observations.nominal.repo_id is None
    obs = open_observations(c.observations.nominal)
    assert len(obs) == 2 and obs.cameras == ["overhead", "wrist"]


def test_old_imports_are_evicted_least_recently_used_first(tmp_path, cache, monkeypatch):
    import os
    import time

    from roboart.core.datasets.sources import evict

    sources = [LeRobotSource(FIXTURE, lerobot.LeRobotOptions.parse(episodes=str(i))) for i in range(3)]
    folders = []
    for s in sources:
        open_observations(s)
        folders.append(max(cache.glob("lerobot-*"), key=lambda p: (p / "manifest.json").stat().st_mtime))
    assert len(set(folders)) == 3
    old = time.time() - 3600
    for i, f in enumerate(folders):  # used an hour ago, in order 0, 1, 2
        os.utime(f / "manifest.json", (old + i, old + i))
    size = sum(p.stat().st_size for p in folders[0].rglob("*") if p.is_file())
    removed = evict(cache, keep=folders[0], limit_gb=1.5 * size / 1024 ** 3)  # room for one and a half
    assert removed == [folders[1], folders[2]] and folders[0].exists()  # the kept one though it is the oldest
    # the default cap keeps everything small; opening an import marks it used
    open_observations(sources[0])
    assert time.time() - (folders[0] / "manifest.json").stat().st_mtime < 60
    monkeypatch.setenv("ROBOART_DATASET_CACHE_GB", "0")
    open_observations(sources[1])  # re-imported; the cap of 0 removes every other import not used in the last minute
    assert folders[0].exists()  # used seconds ago: kept

"""A LeRobot dataset with one camera, ``observation.image``, and an ``observation.environment_state``
feature, through ``roboart run`` with the default factor library and no camera map anywhere: the
camera is ``image`` (the reader's default name), the library's prompts fall back for it (one
notice), the LeRobot preprocess hands the policy ``observation.image`` and the environment state
under their own keys, normalised by the checkpoint's statistics."""
import json
import logging
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from lerobot_mimic import MimicACTPolicy, write_preprocessor
from pipeline_doubles import register_doubles, write_config
from roboart.cli import main
from roboart.core.config import RunConfig
from roboart.core.datasets.lerobot import LeRobotOptions, LeRobotReader
from roboart.core.datasets.lerobot_write import LeRobotWriter
from roboart.core.datasets.sources import open_observations
from roboart.core.embedders.lerobot_preprocess import LeRobotPreprocess
from roboart.core.factors import FactorLibrary
from roboart.core.registry import BackendError
from roboart.core.runstore import RunStore
from roboart.core.stages.edit import with_camera_prompts

ENV = "observation.environment_state"
FEATURES = {"observation.image": {"type": "VISUAL", "shape": [3, 64, 64]},
            "observation.state": {"type": "STATE", "shape": [4]},
            ENV: {"type": "ENV", "shape": [3]}}
NORM = {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ENV": "MEAN_STD", "ACTION": "MEAN_STD"}


def _dataset(root: Path, episodes=6, length=6, seed=0) -> Path:
    rng = np.random.default_rng(seed)
    w = LeRobotWriter(root, fps=10, cameras={"image": (64, 64)}, camera_keys={"image": "observation.image"},
                      state_names=[f"j{i}" for i in range(4)], action_names=[f"a{i}" for i in range(4)],
                      features={ENV: ["x", "y", "z"]}, codec="png")
    yy, xx = np.mgrid[0:64, 0:64]
    for ep in range(episodes):
        frames = np.stack([np.stack([(xx * 3 + t * 9 + ep * 20) % 256, (yy * 2 + ep * 30) % 256,
                                     np.full_like(xx, 40 * t)], -1) for t in range(length)]).astype(np.uint8)
        w.add_episode({"image": frames}, rng.normal(size=(length, 4)), rng.normal(size=(length, 4)),
                      task="push the block", features={ENV: rng.normal(size=(length, 3))})
    return w.close()


def _stats(root: Path) -> dict:
    raw = json.loads((root / "meta" / "stats.json").read_text())
    return {k: {s: np.asarray(v, np.float32) for s, v in sub.items()} for k, sub in raw.items() if k in FEATURES}


def _by_hand(observations, stats, eps=1e-8):
    """The batch the policy should get, computed here with numpy from the observations."""
    import torch

    img = np.stack([o.images["image"] for o in observations]).transpose(0, 3, 1, 2).astype(np.float32) / 255.0
    s = stats["observation.image"]
    out = {"observation.image": (img - s["mean"]) / (s["std"] + eps)}
    for key, value in (("observation.state", np.stack([o.proprio for o in observations])),
                       (ENV, np.stack([o.metadata["features"][ENV] for o in observations]))):
        out[key] = (value.astype(np.float32) - stats[key]["mean"]) / (stats[key]["std"] + eps)
    return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in out.items()}


def test_the_reader_names_the_camera_image_and_keeps_the_environment_state(tmp_path):
    root = _dataset(tmp_path / "ds")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.image"]["dtype"] == "image" and info["features"][ENV]["shape"] == [3]
    reader = LeRobotReader(root, LeRobotOptions.parse(timesteps="all"))
    obs = list(reader)
    assert reader.cameras == [("observation.image", "image")] and len(obs) == 36
    table = __import__("pyarrow.parquet", fromlist=["x"]).read_table(root / "data/chunk-000/file-000.parquet")
    want = np.asarray(table.column(ENV).to_pylist(), np.float32)
    np.testing.assert_array_equal(np.asarray([o.metadata["features"][ENV] for o in obs], np.float32), want)
    assert obs[0].proprio.shape == (4,) and set(obs[0].metadata["features"]) == {ENV}


def test_the_preprocess_hands_every_feature_under_its_key_and_checks_shapes(tmp_path):
    root = _dataset(tmp_path / "ds")
    ckpt = MimicACTPolicy.make(FEATURES, action_dim=4).save_pretrained(tmp_path / "pretrained_model")
    write_preprocessor(ckpt, dict(FEATURES, action={"type": "ACTION", "shape": [4]}), NORM, _stats(root))
    obs = list(LeRobotReader(root, LeRobotOptions.parse(timesteps="all")))[:5]
    batch = LeRobotPreprocess(checkpoint=ckpt, pipeline="builtin")(obs)[0]
    want = _by_hand(obs, _stats(root))
    assert sorted(batch) == sorted(want) + ["task"]
    for key in want:
        np.testing.assert_allclose(batch[key].numpy(), want[key].numpy(), rtol=1e-5, atol=1e-4, err_msg=key)
    # a policy that reads a 4-D environment state: the 3-D one is refused by name
    bad = MimicACTPolicy.make(dict(FEATURES, **{ENV: {"type": "ENV", "shape": [4]}}), action_dim=4)
    bad_ckpt = bad.save_pretrained(tmp_path / "bad")
    with pytest.raises(BackendError, match=r"'observation.environment_state' is \(3,\), the policy's config.json says \(4,\)"):
        LeRobotPreprocess(checkpoint=bad_ckpt, pipeline="builtin")(obs)
    # a policy reading an environment state the dataset lacks
    obs_without = list(LeRobotReader(_dataset(tmp_path / "plain", episodes=1)))[:2]
    for o in obs_without:
        o.metadata.pop("features")
    with pytest.raises(BackendError, match="the policy reads 'observation.environment_state'"):
        LeRobotPreprocess(checkpoint=ckpt, pipeline="builtin")(obs_without)


def test_camera_prompts_fall_back_for_cameras_the_library_does_not_name():
    lib = FactorLibrary.load(None)
    light = lib["light_red"]
    full, missing = with_camera_prompts(light, ["image"])
    assert missing == ["image"] and full.prompts["image"] == light.prompts["overhead"]  # the first camera's
    assert full.prompts["overhead"] == light.prompts["overhead"] and full.prompt("image")
    same, none = with_camera_prompts(light, ["overhead", "wrist"])
    assert same is light and none == []
    from roboart.core.factors import make_factor
    program = make_factor({"name": "dim", "ops": [{"op": "relight", "intensity": 0.5}]}, lib.cameras)
    full, _ = with_camera_prompts(program, ["image"])
    from roboart.core.programs import Program
    assert full.prompts["image"] == program.program.prompt("image")


def test_done_when_roboart_run_with_the_default_library_and_no_camera_maps(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("ROBOART_DATASET_CACHE", str(tmp_path / "cache"))
    register_doubles()
    root = _dataset(tmp_path / "ds", episodes=8)
    ckpt = MimicACTPolicy.make(FEATURES, action_dim=4).save_pretrained(tmp_path / "pretrained_model")
    write_preprocessor(ckpt, dict(FEATURES, action={"type": "ACTION", "shape": [4]}), NORM, _stats(root))
    policy = f"""[[policies]]
name = "act"
embedder = "torch-hook"
[policies.params]
factory = "lerobot_mimic:MimicACTPolicy.from_pretrained"
factory_args = ["{ckpt}"]
method = "predict_action_chunk"
preprocess = "lerobot"
layer = "model.encoder"
batch_dim = 1
reduce = "mean"
"""
    cfg = write_config(tmp_path, {"nominal": tmp_path / "NOM", "val": tmp_path / "VAL"}, n_per_factor=4,
                       policies=policy)
    text = cfg.read_text().replace('library = "library.toml"', 'names = ["light_red", "mat_blue"]')
    text = text.replace('nominal = "NOM"', f'nominal = {{ lerobot = "{root}", timesteps = "every:2", episodes = "0:5" }}')
    text = text.replace('val = "VAL"', f'val = {{ lerobot = "{root}", timesteps = "0,-1", episodes = "5:8" }}')
    cfg.write_text(text)
    out = tmp_path / "run"
    with caplog.at_level(logging.WARNING, logger="roboart.pipeline"):
        assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    notices = [r.getMessage() for r in caplog.records if "no prompt for them" in r.getMessage()]
    assert len(notices) == 1 and notices[0].startswith("camera(s) image:")
    pred = json.loads((out / "predictions.json").read_text())["policies"]["act"]
    assert pred["n_val"] == 6 and set(pred["factors"]) == {"light_red", "mat_blue"}
    store = RunStore.open(out)
    ids, X = store.embeddings("act", "nominal")
    store.close()
    nominal = open_observations(RunConfig.load(cfg).observations.nominal)
    obs = [nominal[i] for i in range(len(nominal))]
    assert nominal.cameras == ["image"] and [o.id for o in obs] == list(ids) and len(obs) == 15
    model = MimicACTPolicy.from_pretrained(str(ckpt))
    import torch
    seen = []
    handle = model.model.encoder.register_forward_hook(lambda m, i, o: seen.append(o))
    with torch.no_grad():
        model.predict_action_chunk(_by_hand(obs, _stats(root)))
    handle.remove()
    np.testing.assert_allclose(np.asarray(X), seen[0].mean(0).numpy(), rtol=1e-4, atol=1e-4)


def test_the_environment_state_is_part_of_an_observations_identity():
    """Embeddings are cached by an observation's fingerprint: two frames that differ only in their
    environment state must not share one; observations without features keep their old keys."""
    from roboart.core.stages.sets import fingerprint

    imgs, proprio = {"image": "ab" * 32}, np.zeros(4, np.float32)
    a = fingerprint(imgs, proprio, None, {ENV: [0.0, 1.0, 2.0]})
    assert a != fingerprint(imgs, proprio, None, {ENV: [0.0, 1.0, 2.5]})
    assert fingerprint(imgs, proprio, None, None) == fingerprint(imgs, proprio, None) != a

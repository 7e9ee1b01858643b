"""The "your own LeRobot policy" recipe: torch-hook with a factory, LeRobot's batch and normalisation
from the checkpoint's saved statistics, end to end through `roboart run` on a LeRobot dataset.

Without the lerobot package (Python 3.11: lerobot 0.7 needs 3.12), the policy is
``lerobot_mimic.MimicACTPolicy``: LeRobot's policy API and checkpoint layout on a tiny module. The
test against lerobot itself is marked ``lerobot`` and runs where ``import lerobot`` works:
scripts/test_lerobot.sh runs it (and tests/core/test_lerobot_real.py) in a Python 3.12 venv."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_mimic import STATE_FILE, MimicACTPolicy, write_preprocessor
from pipeline_doubles import register_doubles, write_config
from roboart.core.embedders import EMBEDDERS
from roboart.core.embedders.lerobot_preprocess import LeRobotPreprocess
from roboart.core.observations import Instruction, Observation
from roboart.core.registry import BackendError

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"
PRE = "roboart.core.embedders.lerobot_preprocess:LeRobotPreprocess"
FEATURES = {"observation.images.overhead": {"type": "VISUAL", "shape": [3, 96, 96]},
            "observation.images.wrist": {"type": "VISUAL", "shape": [3, 96, 96]},
            "observation.state": {"type": "STATE", "shape": [5]}}
ACT_NORM = {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"}  # ACTConfig's default
HAVE_LEROBOT = importlib.util.find_spec("lerobot") is not None


def _stats():
    """The fixture dataset's meta/stats.json: what LeRobot's training saves as the normaliser's statistics."""
    raw = json.loads((FIXTURE / "meta" / "stats.json").read_text())
    return {k: {s: np.asarray(v, np.float32) for s, v in sub.items()} for k, sub in raw.items()}


def _observations(n=4, size=96, seed=0, cameras=("overhead", "wrist"), proprio=5):
    rng = np.random.default_rng(seed)
    return [Observation(f"o{i}", 0, {c: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for c in cameras},
                        proprio=None if proprio is None else rng.normal(size=proprio).astype(np.float64),
                        instruction=Instruction(text=f"pick up the plum {i}")) for i in range(n)]


def _checkpoint(root, norm_map=ACT_NORM, stats=None, features=FEATURES, **kw):
    ckpt = MimicACTPolicy.make(features).save_pretrained(root / "pretrained_model")
    all_features = dict(features, action={"type": "ACTION", "shape": [5]})
    write_preprocessor(ckpt, all_features, norm_map, _stats() if stats is None else stats, **kw)
    return ckpt


def _by_hand(observations, stats, norm=ACT_NORM, eps=1e-8):
    """LeRobot's batch for these observations, normalised with numpy (independently of the code under test)."""
    batch = {}
    for cam in ("overhead", "wrist"):
        x = np.stack([o.images[cam] for o in observations]).transpose(0, 3, 1, 2).astype(np.float32) / 255.0
        s = stats[f"observation.images.{cam}"]
        batch[f"observation.images.{cam}"] = (x - s["mean"]) / (s["std"] + eps)  # (3, 1, 1) stats broadcast
    x = np.stack([o.proprio for o in observations]).astype(np.float32)
    s = stats["observation.state"]
    if norm["STATE"] == "MEAN_STD":
        x = (x - s["mean"]) / (s["std"] + eps)
    elif norm["STATE"] == "MIN_MAX":
        x = 2 * (x - s["min"]) / np.where(s["max"] == s["min"], eps, s["max"] - s["min"]) - 1
    batch["observation.state"] = x
    return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in batch.items()}


def _encoder_mean(policy, batch):
    """The reference embedding: ACT's encoder output (S, B, C), averaged over its tokens."""
    seen = []
    handle = policy.model.encoder.register_forward_hook(lambda m, i, o: seen.append(o))
    try:
        policy.predict_action_chunk(batch)
    finally:
        handle.remove()
    return seen[0].mean(0).numpy()


# --- the preprocess ---------------------------------------------------------------------------
def test_the_batch_without_a_checkpoint_is_lerobots_layout():
    obs = _observations(3)
    out = LeRobotPreprocess()(obs)
    assert isinstance(out, tuple) and len(out) == 1  # torch-hook calls method(batch)
    batch = out[0]
    assert sorted(batch) == ["observation.images.overhead", "observation.images.wrist", "observation.state", "task"]
    img = batch["observation.images.overhead"]
    assert img.shape == (3, 3, 96, 96) and img.dtype == torch.float32 and 0 <= img.min() and img.max() <= 1
    np.testing.assert_allclose(img[1].permute(1, 2, 0).numpy(), obs[1].images["overhead"] / 255.0, atol=1e-6)
    assert batch["observation.state"].dtype == torch.float32 and batch["observation.state"].shape == (3, 5)
    assert batch["task"] == ["pick up the plum 0", "pick up the plum 1", "pick up the plum 2"]
    # a cameras table picks and renames; no proprio, no state
    only = LeRobotPreprocess(cameras={"wrist": "observation.images.top"})(_observations(2, proprio=None))[0]
    assert sorted(only) == ["observation.images.top", "task"]
    assert LeRobotPreprocess().config() == {"checkpoint": None, "revision": None, "cameras": None, "steps": None}


@pytest.mark.parametrize("state_mode", ["MEAN_STD", "MIN_MAX", "IDENTITY"])
def test_normalisation_follows_the_checkpoints_statistics(tmp_path, state_mode):
    norm = dict(ACT_NORM, STATE=state_mode)
    ckpt = _checkpoint(tmp_path, norm_map=norm)
    obs = _observations(3)
    got = LeRobotPreprocess(checkpoint=str(ckpt))(obs)[0]
    want = _by_hand(obs, _stats(), norm)
    if state_mode == "IDENTITY":
        want["observation.state"] = torch.from_numpy(np.stack([o.proprio for o in obs]).astype(np.float32))
    assert sorted(got) == sorted(want) + ["task"]
    for key in want:
        np.testing.assert_allclose(got[key].numpy(), want[key].numpy(), rtol=1e-5, atol=1e-4, err_msg=key)


def test_quantiles_flat_visual_stats_and_the_observation_key_filter(tmp_path):
    stats = _stats()
    stats["observation.images.wrist"] = {"mean": np.array([0.5, 0.4, 0.3], np.float32),
                                         "std": np.array([0.2, 0.2, 0.1], np.float32)}  # (C,): broadcast as (C, 1, 1)
    ckpt = _checkpoint(tmp_path, norm_map=dict(ACT_NORM, STATE="QUANTILES"), stats=stats)
    obs = _observations(2)
    got = LeRobotPreprocess(checkpoint=ckpt)(obs)[0]
    x = np.stack([o.images["wrist"] for o in obs]).transpose(0, 3, 1, 2) / 255.0
    np.testing.assert_allclose(got["observation.images.wrist"].numpy(),
                               (x - [[[0.5]], [[0.4]], [[0.3]]]) / (np.array([[[0.2]], [[0.2]], [[0.1]]]) + 1e-8),
                               rtol=1e-5, atol=1e-4)
    s = stats["observation.state"]
    q = 2 * (np.stack([o.proprio for o in obs]) - s["q01"]) / (s["q99"] - s["q01"]) - 1
    np.testing.assert_allclose(got["observation.state"].numpy(), q, rtol=1e-5, atol=1e-4)
    # normalize_observation_keys limits the step to the keys it names
    pre = json.loads((ckpt / "policy_preprocessor.json").read_text())
    pre["steps"][3]["config"]["normalize_observation_keys"] = ["observation.state"]
    (ckpt / "policy_preprocessor.json").write_text(json.dumps(pre))
    raw = LeRobotPreprocess(checkpoint=ckpt)(obs)[0]
    np.testing.assert_allclose(raw["observation.images.wrist"].numpy(), x, atol=1e-6)


def test_rename_step_and_input_features(tmp_path):
    features = {"observation.images.top": {"type": "VISUAL", "shape": [3, 96, 96]},
                "observation.state": {"type": "STATE", "shape": [5]}}
    ckpt = _checkpoint(tmp_path, features=features, stats={}, rename_map={"observation.images.overhead":
                                                                          "observation.images.top"})
    batch = LeRobotPreprocess(checkpoint=ckpt)(_observations(2))[0]
    assert sorted(batch) == ["observation.images.top", "observation.state", "task"]  # wrist: not an input


def test_what_the_policy_reads_and_the_observations_lack_is_one_line(tmp_path):
    ckpt = _checkpoint(tmp_path)
    with pytest.raises(BackendError, match=r"observation o0-t0000: the policy reads 'observation.images.wrist' .*"
                                           r"cameras = \{ <camera> = \"observation.images.wrist\" \}"):
        LeRobotPreprocess(checkpoint=ckpt)(_observations(2, cameras=("overhead",)))
    with pytest.raises(BackendError, match=r"'observation.images.overhead' is \(3, 64, 64\), .* says \(3, 96, 96\)"):
        LeRobotPreprocess(checkpoint=ckpt)(_observations(2, size=64))
    with pytest.raises(BackendError, match=r"'observation.state' is \(7,\)"):
        LeRobotPreprocess(checkpoint=ckpt)(_observations(2, proprio=7))
    with pytest.raises(BackendError, match="the policy reads 'observation.state'"):
        LeRobotPreprocess(checkpoint=ckpt)(_observations(2, proprio=None))
    with pytest.raises(BackendError, match="no camera 'top' \\(field 'cameras'\\); it has overhead, wrist"):
        LeRobotPreprocess(cameras={"top": "observation.images.top"})(_observations(1))
    with pytest.raises(BackendError, match="field 'cameras' must be a table"):
        LeRobotPreprocess(cameras=["overhead"])


def test_checkpoint_errors_name_the_file_and_step(tmp_path):
    tok = [{"registry_name": "tokenizer_processor", "config": {}}]
    ckpt = _checkpoint(tmp_path / "a", extra_steps=tok)
    with pytest.raises(BackendError, match=r"policy_preprocessor.json step 4 \(tokenizer_processor\): roboart's "
                                           r"LeRobot preprocess applies only"):
        LeRobotPreprocess(checkpoint=ckpt)
    ckpt = _checkpoint(tmp_path / "b")
    (ckpt / STATE_FILE).unlink()
    with pytest.raises(BackendError, match=f"state_file .*{STATE_FILE} is missing"):
        LeRobotPreprocess(checkpoint=ckpt)
    ckpt = _checkpoint(tmp_path / "c", stats={"observation.state": {"mean": np.zeros(5, np.float32)}})
    with pytest.raises(BackendError, match="'observation.state' is normalised MEAN_STD but its statistics have no 'std'"):
        LeRobotPreprocess(checkpoint=ckpt)(_observations(1))
    with pytest.raises(BackendError, match="weights directory .* not found"):
        LeRobotPreprocess(checkpoint=str(tmp_path / "nope"))
    (ckpt / "policy_preprocessor.json").write_text("{not json")
    with pytest.raises(BackendError, match="policy_preprocessor.json: unreadable JSON"):
        LeRobotPreprocess(checkpoint=ckpt)


def test_no_preprocessor_file_means_no_normalisation_and_the_stats_enter_the_config(tmp_path):
    ckpt = _checkpoint(tmp_path / "a")
    with_stats = LeRobotPreprocess(checkpoint=ckpt).config()
    stats = _stats()
    stats["observation.state"]["mean"] = stats["observation.state"]["mean"] + 1
    assert LeRobotPreprocess(checkpoint=_checkpoint(tmp_path / "b", stats=stats)).config()["steps"] != with_stats["steps"]
    (ckpt / "policy_preprocessor.json").unlink()  # lerobot < 0.4 normalised inside the model
    plain = LeRobotPreprocess(checkpoint=ckpt)
    obs = _observations(2)
    np.testing.assert_allclose(plain(obs)[0]["observation.state"].numpy(), np.stack([o.proprio for o in obs]), atol=1e-6)
    assert plain.config()["steps"] != with_stats["steps"]


def test_a_checkpoint_named_by_hub_id_comes_from_the_local_cache(tmp_path, monkeypatch):
    commit = "c0ffee" * 6 + "abcd"
    repo = tmp_path / "hub" / "models--me--act-kuka"
    _checkpoint(repo / "snapshots", stats=None)
    (repo / "snapshots" / "pretrained_model").rename(repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    pre = LeRobotPreprocess(checkpoint="me/act-kuka")
    assert pre.config()["checkpoint"] == "me/act-kuka" and pre.config()["revision"] == commit
    obs = _observations(2)
    np.testing.assert_allclose(pre(obs)[0]["observation.state"].numpy(), _by_hand(obs, _stats())["observation.state"],
                               rtol=1e-5, atol=1e-4)
    with pytest.raises(BackendError, match="hf download me/other"):
        LeRobotPreprocess(checkpoint="me/other")


# --- the policy through torch-hook ------------------------------------------------------------
def _hook(ckpt, **over):
    params = dict(factory="lerobot_mimic:MimicACTPolicy.from_pretrained", factory_args=[str(ckpt)],
                  method="predict_action_chunk", preprocess=PRE, preprocess_kwargs={"checkpoint": str(ckpt)},
                  layer="model.encoder", batch_dim=1, reduce="mean", batch_size=3)
    params.update(over)
    return EMBEDDERS.create("torch-hook", **params)


def test_the_mimic_policy_embeds_as_by_hand(tmp_path):
    ckpt = _checkpoint(tmp_path)
    obs = _observations(5)
    emb = _hook(ckpt)
    X = emb.embed(obs)
    policy = MimicACTPolicy.from_pretrained(str(ckpt))
    np.testing.assert_allclose(X, _encoder_mean(policy, _by_hand(obs, _stats())), rtol=1e-4, atol=1e-4)
    assert X.shape == (5, 16) and emb.config()["preprocess_config"]["steps"]
    # what the action head sees: its input, (B, chunk, C) flattened
    head = _hook(ckpt, layer="model.action_head", capture="input", batch_dim=0, reduce="flatten").embed(obs)
    assert head.shape == (5, 4 * 16)
    # select_action runs the network only when its queue is empty: reset before every batch
    with pytest.raises(BackendError, match="did not run"):
        _hook(ckpt, method="select_action", stop_early=False).embed(obs)
    np.testing.assert_allclose(_hook(ckpt, method="select_action", reset="reset", stop_early=False).embed(obs), X,
                               rtol=1e-5, atol=1e-5)
    with pytest.raises(BackendError, match=r"expected the batch \(3\) first \(or set batch_dim\)"):
        _hook(ckpt, batch_dim=0).embed(obs)  # (S, B, C): the sequence is first


def _readme_policy_table():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = [b.split("```", 1)[0] for b in readme.split("```toml\n")[1:]]
    (table,) = [b for b in blocks if "ACTPolicy.from_pretrained" in b and "act_demos" in b]
    return table


def test_recipe_end_to_end_roboart_run_on_a_lerobot_dataset(tmp_path, monkeypatch):
    """The README recipe: a LeRobot v3.0 dataset as S_nom and S_val, the README's policy table (its
    factory pointed at the mimic), the checkpoint loaded by its from_pretrained, `roboart run`."""
    pytest.importorskip("pyarrow")
    pytest.importorskip("av")
    from roboart.cli import main
    from roboart.core.config import RunConfig
    from roboart.core.datasets.sources import open_observations
    from roboart.core.runstore import RunStore

    monkeypatch.setenv("ROBOART_DATASET_CACHE", str(tmp_path / "cache"))
    register_doubles()
    ckpt = _checkpoint(tmp_path)
    policy = _readme_policy_table()  # the README's table, with the mimic for lerobot's ACTPolicy
    for real, here in (("lerobot.policies.act.modeling_act:ACTPolicy.from_pretrained",
                        "lerobot_mimic:MimicACTPolicy.from_pretrained"),
                       ("/abs/outputs/train/act_demos/checkpoints/last/pretrained_model", str(ckpt)),
                       ('device = "cuda"', 'device = "cpu"')):
        assert real in policy
        policy = policy.replace(real, here)
    cfg = write_config(tmp_path, {"nominal": tmp_path / "NOM", "val": tmp_path / "VAL"}, n_per_factor=4, policies=policy)
    text = cfg.read_text()
    text = text.replace('nominal = "NOM"', f'nominal = {{ lerobot = "{FIXTURE}", timesteps = "every:3", episodes = "0:8" }}')
    text = text.replace('val = "VAL"', f'val = {{ lerobot = "{FIXTURE}", timesteps = "0,-1", episodes = "8:12" }}')
    cfg.write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    pred = json.loads((out / "predictions.json").read_text())["policies"]["act"]
    assert pred["n_val"] == 8 and set(pred["factors"]) == {"light_red", "mat_blue"}
    store = RunStore.open(out)
    ids, X = store.embeddings("act", "nominal")
    store.close()
    nominal = open_observations(RunConfig.load(cfg).observations.nominal)
    obs = [nominal[i] for i in range(len(nominal))]
    assert [o.id for o in obs] == list(ids) and X.shape == (len(obs), 16)
    want = _encoder_mean(MimicACTPolicy.from_pretrained(str(ckpt)), _by_hand(obs, _stats()))
    np.testing.assert_allclose(np.asarray(X), want, rtol=1e-4, atol=1e-4)


# --- lerobot itself ---------------------------------------------------------------------------
@pytest.mark.lerobot
@pytest.mark.skipif(not HAVE_LEROBOT, reason="needs lerobot 0.7 (Python >= 3.12): bash scripts/test_lerobot.sh "
                                             "runs it")
def test_a_real_lerobot_act_checkpoint_matches_lerobots_own_preprocessor(tmp_path):
    """lerobot's own ACTPolicy and make_pre_post_processors (lerobot 0.7.1, Python 3.12)."""
    try:
        from lerobot.configs.types import FeatureType, PolicyFeature
    except ImportError:  # later releases re-export them from lerobot.configs
        from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    kinds = {"VISUAL": FeatureType.VISUAL, "STATE": FeatureType.STATE}
    inputs = {k: PolicyFeature(type=kinds[v["type"]], shape=tuple(v["shape"])) for k, v in FEATURES.items()}
    cfg = ACTConfig(input_features=inputs, output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(5,))},
                    device="cpu", dim_model=32, n_heads=2, dim_feedforward=64, n_encoder_layers=1, n_decoder_layers=1,
                    chunk_size=4, n_action_steps=4, use_vae=False, pretrained_backbone_weights=None)
    torch.manual_seed(0)
    ckpt = tmp_path / "pretrained_model"
    ACTPolicy(cfg).save_pretrained(ckpt)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=_stats())
    pre.save_pretrained(ckpt)

    obs = _observations(4)
    emb = EMBEDDERS.create("torch-hook", factory="lerobot.policies.act.modeling_act:ACTPolicy.from_pretrained",
                           factory_args=[str(ckpt)], method="predict_action_chunk", preprocess=PRE,
                           preprocess_kwargs={"checkpoint": str(ckpt), "pipeline": "builtin"}, layer="model.encoder",
                           batch_dim=1,
                           reduce="mean")
    X = emb.embed(obs)
    raw = LeRobotPreprocess(pipeline="builtin")(obs)[0]  # unnormalised, as a robot hands it to lerobot
    policy = ACTPolicy.from_pretrained(str(ckpt)).eval()
    want = _encoder_mean(policy, pre(raw))
    np.testing.assert_allclose(X, want, rtol=1e-4, atol=1e-4)


def test_preprocess_lerobot_is_the_short_name_and_takes_the_factorys_checkpoint(tmp_path):
    ckpt = _checkpoint(tmp_path)
    obs = _observations(4)
    short = _hook(ckpt, preprocess="lerobot", preprocess_kwargs=None)
    assert short.config()["preprocess_config"]["checkpoint"] == str(ckpt)  # factory_args[0]
    np.testing.assert_allclose(short.embed(obs), _hook(ckpt).embed(obs), rtol=1e-6, atol=1e-6)
    with pytest.raises(BackendError, match="field 'pipeline' must be one of auto, lerobot, builtin"):
        LeRobotPreprocess(pipeline="mine")
    if not HAVE_LEROBOT:  # here (no lerobot) "auto" is the built-in pipeline, and "lerobot" one clear line
        assert "pipeline" not in short.config()["preprocess_config"]
        with pytest.raises(BackendError, match=r"pipeline = \"lerobot\" needs the lerobot package"):
            LeRobotPreprocess(checkpoint=ckpt, pipeline="lerobot")

"""The LeRobot recipe against lerobot itself (0.7): checkpoints made as ``lerobot-train`` makes them
(``make_policy`` on the dataset's metadata, ``make_pre_post_processors`` on its statistics, saved by
lerobot's own ``save_pretrained_model`` into ``checkpoints/last/pretrained_model``), embedded by
``torch-hook`` and checked against LeRobot's own preprocessor + policy + a forward hook.

Tiny configs, random weights, offline, CPU. Every test is marked ``lerobot`` and runs where ``import
lerobot`` works: scripts/test_lerobot.sh makes that venv (Python 3.12, lerobot 0.7.x) and runs them."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import hf_cache
from roboart.core.embedders import EMBEDDERS
from roboart.core.embedders.lerobot_preprocess import LeRobotPreprocess
from roboart.core.observations import Instruction, Observation

HAVE_LEROBOT = importlib.util.find_spec("lerobot") is not None
pytestmark = [pytest.mark.lerobot,
              pytest.mark.skipif(not HAVE_LEROBOT, reason="needs lerobot 0.7 (Python >= 3.12): "
                                                          "bash scripts/test_lerobot.sh runs these")]
FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"
TOL = 1e-4


def _observations(n=4, size=96, seed=0, cameras=("overhead", "wrist")):
    rng = np.random.default_rng(seed)
    return [Observation(f"o{i}", 0, {c: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for c in cameras},
                        proprio=rng.normal(size=5).astype(np.float32),
                        instruction=Instruction(text=f"pick up the plum {i}")) for i in range(n)]


def _train_like(out: Path, policy_type: str, **config):
    """A checkpoint as lerobot-train saves one: the fixture dataset's metadata and statistics, a tiny
    policy with random weights, lerobot's own save_pretrained_model. Returns (folder, preprocessor)."""
    from lerobot.common.train_utils import save_pretrained_model
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_policy_config, make_pre_post_processors

    meta = LeRobotDatasetMetadata("local/kuka_pick_sim", root=FIXTURE)
    cfg = make_policy_config(policy_type, device="cpu", push_to_hub=False, **config)
    torch.manual_seed(0)
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    train = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/kuka_pick_sim", root=str(FIXTURE)), policy=cfg,
                                output_dir=out)
    folder = out / "checkpoints" / "last" / "pretrained_model"
    save_pretrained_model(folder, train, policy, pre, post)
    assert (folder / "policy_preprocessor.json").is_file() and (folder / "model.safetensors").is_file()
    return folder, pre


def _hooked(policy, layer: str, call, capture="output", arg=None):
    """What ``layer`` gives (its output, or its forward's argument ``arg``) while ``call`` runs."""
    import inspect

    mod = dict(policy.named_modules())[layer]
    seen = []
    if capture == "output":
        handle = mod.register_forward_hook(lambda m, i, o: seen.append(o))
    else:
        sig = inspect.signature(mod.forward)
        handle = mod.register_forward_pre_hook(
            lambda m, a, k: seen.append(sig.bind_partial(*a, **k).arguments[arg]), with_kwargs=True)
    try:
        with torch.inference_mode():
            call()
    finally:
        handle.remove()
    return seen[0]


def _embedder(ckpt, factory, **params):
    return EMBEDDERS.create("torch-hook", factory=factory, factory_args=[str(ckpt)], **params)


ACT = "lerobot.policies.act.modeling_act:ACTPolicy.from_pretrained"
ACT_CONFIG = dict(dim_model=32, n_heads=2, dim_feedforward=64, n_encoder_layers=1, n_decoder_layers=1, chunk_size=4,
                  n_action_steps=4, use_vae=False, pretrained_backbone_weights=None)


def test_act_as_lerobot_train_saves_it_matches_lerobots_preprocessor_policy_and_hook(tmp_path):
    from lerobot.policies.act.modeling_act import ACTPolicy

    ckpt, pre = _train_like(tmp_path, "act", **ACT_CONFIG)
    obs = _observations(5)
    raw = LeRobotPreprocess(pipeline="builtin")(obs)[0]  # unnormalised, as a robot hands it to lerobot
    policy = ACTPolicy.from_pretrained(str(ckpt)).eval()
    want = _hooked(policy, "model.encoder", lambda: policy.predict_action_chunk(pre(dict(raw)))).mean(0).numpy()
    params = dict(method="predict_action_chunk", layer="model.encoder", batch_dim=1, reduce="mean", batch_size=3)
    for pipeline in ("lerobot", "builtin"):  # LeRobot's own saved pipeline, and roboart's without lerobot
        emb = _embedder(ckpt, ACT, preprocess="lerobot", preprocess_kwargs={"pipeline": pipeline}, **params)
        X = emb.embed(obs)
        assert X.shape == (5, 32)
        assert np.abs(X - want).max() <= TOL, pipeline
        assert emb.config()["preprocess_config"]["checkpoint"] == str(ckpt)
    assert emb.config()["preprocess_config"].get("pipeline") is None  # the built-in path's key is as before
    lerobot_cfg = _embedder(ckpt, ACT, preprocess="lerobot", **params).config()["preprocess_config"]
    assert lerobot_cfg["pipeline"].startswith("lerobot 0.7")


def test_diffusion_policy_as_lerobot_train_saves_it(tmp_path):
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    ckpt, pre = _train_like(tmp_path, "diffusion", n_obs_steps=2, horizon=8, n_action_steps=4, down_dims=(16, 32),
                            diffusion_step_embed_dim=16, kernel_size=3, n_groups=4, spatial_softmax_num_keypoints=8,
                            pretrained_backbone_weights=None, use_group_norm=True, crop_shape=(84, 84),
                            num_inference_steps=2)
    obs = _observations(4)
    raw = LeRobotPreprocess(pipeline="builtin")(obs)[0]
    policy = DiffusionPolicy.from_pretrained(str(ckpt)).eval()
    policy.reset()
    want = _hooked(policy, "diffusion.unet", lambda: policy.select_action(pre(dict(raw))), "input", "global_cond")
    for pipeline in ("lerobot", "builtin"):
        X = _embedder(ckpt, "lerobot.policies.diffusion.modeling_diffusion:DiffusionPolicy.from_pretrained",
                      preprocess="lerobot", preprocess_kwargs={"pipeline": pipeline}, method="select_action",
                      reset="reset", layer="diffusion.unet", capture="input:global_cond", reduce="none").embed(obs)
        assert X.shape == tuple(want.shape) and np.abs(X - want.numpy()).max() <= TOL, pipeline


def test_a_policy_named_by_hub_id_from_a_local_hf_cache(tmp_path, monkeypatch):
    from lerobot.policies.act.modeling_act import ACTPolicy

    ckpt, pre = _train_like(tmp_path / "train", "act", **ACT_CONFIG)
    cache, commit = tmp_path / "hub", "0123456789abcdef0123456789abcdef01234567"
    hf_cache.put(cache, "me/act-kuka", ckpt, commit)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))  # roboart's lookup reads it per call
    obs = _observations(3)
    emb = EMBEDDERS.create("torch-hook", factory=ACT, factory_args=["me/act-kuka"],
                           factory_kwargs={"cache_dir": str(cache), "local_files_only": True}, preprocess="lerobot",
                           method="predict_action_chunk", layer="model.encoder", batch_dim=1, reduce="mean")
    X = emb.embed(obs)
    assert emb.config()["preprocess_config"]["revision"] == commit
    policy = ACTPolicy.from_pretrained(str(ckpt)).eval()
    raw = LeRobotPreprocess(pipeline="builtin")(obs)[0]
    want = _hooked(policy, "model.encoder", lambda: policy.predict_action_chunk(pre(dict(raw)))).mean(0).numpy()
    assert np.abs(X - want).max() <= TOL


def test_the_writers_statistics_are_lerobot_0_7s(tmp_path):
    """feature_stats / aggregate_stats (core/datasets/lerobot_write.py) against LeRobot 0.7's own
    compute_episode_stats / aggregate_stats on the same episodes: states, indices and images."""
    from lerobot.datasets.compute_stats import aggregate_stats as lr_aggregate
    from lerobot.datasets.compute_stats import compute_episode_stats
    from PIL import Image

    from roboart.core.datasets.lerobot_write import aggregate_stats, feature_stats

    rng = np.random.default_rng(3)
    features = {"observation.state": {"dtype": "float32", "shape": [3]}, "index": {"dtype": "int64", "shape": [1]},
                "observation.images.top": {"dtype": "image", "shape": [24, 32, 3]}}
    mine, theirs = [], []
    # 130 frames: LeRobot samples 100 of them for the image statistics; 310 x 320: it strides them down
    for ep, (T, size) in enumerate(((7, (24, 32)), (130, (24, 32)), (1, (24, 32)), (3, (310, 320)))):
        state = rng.normal(size=(T, 3)).astype(np.float32) * [1, 10, 0.1]
        index = np.arange(T, dtype=np.int64) + 1000 * ep
        frames = rng.integers(0, 256, (T, *size, 3), dtype=np.uint8)
        paths = []
        for t, f in enumerate(frames):
            paths.append(str(tmp_path / f"e{ep}_{t}.png"))
            Image.fromarray(f).save(paths[-1])
        theirs.append(compute_episode_stats({"observation.state": state, "index": index,
                                             "observation.images.top": paths}, features))
        mine.append({"observation.state": feature_stats(state), "index": feature_stats(index),
                     "observation.images.top": feature_stats(frames, image=True)})
    for per_ep_mine, per_ep_theirs in zip(mine + [aggregate_stats_all(mine, aggregate_stats)],
                                          theirs + [lr_aggregate(theirs)]):
        for key, st in per_ep_theirs.items():
            assert set(per_ep_mine[key]) == set(st), key
            for name, v in st.items():
                np.testing.assert_allclose(np.asarray(per_ep_mine[key][name], np.float64).reshape(np.shape(v)),
                                           np.asarray(v, np.float64), rtol=1e-6, atol=1e-9, err_msg=f"{key} {name}")


def aggregate_stats_all(per_episode, aggregate):
    return {k: aggregate([e[k] for e in per_episode]) for k in per_episode[0]}


VLM_TOKENS = {"fake_image_token": "<fake_token_around_image>", "image_token": "<image>",
              "global_image_token": "<global-img>", "end_of_utterance_token": "<end_of_utterance>"}


def _tiny_tokenizer(folder: Path, vlm_tokens: bool = False):
    """A word-level tokenizer built here with the tokenizers library, saved as transformers saves one
    (with SmolVLM's image tokens when ``vlm_tokens``). Returns it."""
    from tokenizers import Regex, Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words = ["[PAD]", "[UNK]", "pick", "up", "the", "plum", "\n", " "] + [str(i) for i in range(10)]
    words += list(VLM_TOKENS.values()) if vlm_tokens else []
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Split(Regex(r"\s"), behavior="isolated")
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]",
                                   **({"extra_special_tokens": dict(VLM_TOKENS)} if vlm_tokens else {}))
    fast.save_pretrained(folder)
    return fast


def _tiny_smolvlm(folder: Path) -> Path:
    """A SmolVLM backbone folder (config, tokenizer, processor) with tiny dimensions: what SmolVLA's
    ``vlm_model_name`` names (HuggingFaceTB/SmolVLM2-500M-Video-Instruct in a real checkpoint, whose
    weights are not needed: SmolVLA builds the backbone from its config and loads its own weights)."""
    from transformers import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor, SmolVLMVideoProcessor

    tok = _tiny_tokenizer(folder, vlm_tokens=True)
    n = len(tok)
    SmolVLMConfig(vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                                     image_size=32, patch_size=8),
                  text_config=dict(hidden_size=64, intermediate_size=128, num_hidden_layers=2, num_attention_heads=4,
                                   num_key_value_heads=2, head_dim=16, vocab_size=n),
                  image_token_id=tok.convert_tokens_to_ids("<image>"), scale_factor=2, vocab_size=n).save_pretrained(folder)
    images = SmolVLMImageProcessor(size={"longest_edge": 32}, max_image_size={"longest_edge": 32},
                                   do_image_splitting=False)
    SmolVLMProcessor(image_processor=images, tokenizer=tok, video_processor=SmolVLMVideoProcessor(),
                     image_seq_len=4).save_pretrained(folder)
    return folder


def test_a_vla_pipeline_runs_every_step_through_lerobot(tmp_path):
    """SmolVLA's saved preprocessor (rename, batch, newline, tokenizer, device, normaliser), its
    tokenizer a tiny local one: LeRobotPreprocess hands the policy exactly what LeRobot's own
    pipeline makes, tokens included; the built-in pipeline refuses the tokenizer step by name."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy_config, make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features
    from transformers import AutoTokenizer

    from roboart.core.registry import BackendError

    tok_dir = tmp_path / "tokenizer_src"
    _tiny_tokenizer(tok_dir)
    meta = LeRobotDatasetMetadata("local/kuka_pick_sim", root=FIXTURE)
    features = dataset_to_policy_features(meta.features)
    cfg = make_policy_config("smolvla", device="cpu", push_to_hub=False, vlm_model_name=str(tok_dir),
                             tokenizer_max_length=12)
    cfg.output_features = {k: f for k, f in features.items() if k == "action"}
    cfg.input_features = {k: f for k, f in features.items() if k != "action"}
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ckpt = tmp_path / "pretrained_model"
    cfg.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    names = [s["registry_name"] for s in json.loads((ckpt / "policy_preprocessor.json").read_text())["steps"]]
    assert "tokenizer_processor" in names and "normalizer_processor" in names

    obs = _observations(3)
    got = LeRobotPreprocess(checkpoint=ckpt)(obs)[0]  # pipeline "auto": lerobot is importable here
    want = pre(dict(LeRobotPreprocess(pipeline="builtin")(obs)[0]))
    tensors = sorted(k for k, v in want.items() if isinstance(v, torch.Tensor))
    assert sorted(k for k, v in got.items() if isinstance(v, torch.Tensor)) == tensors
    assert "observation.language.tokens" in tensors and "observation.language.attention_mask" in tensors
    for key in tensors:
        assert torch.equal(got[key], want[key]), key
    tok = AutoTokenizer.from_pretrained(tok_dir)  # the tokens are the task text + "\n", right-padded
    ids = tok([o.instruction.text + "\n" for o in obs], padding="longest", max_length=12, truncation=True)["input_ids"]
    assert got["observation.language.tokens"].tolist() == ids
    with pytest.raises(BackendError, match=r"step \d \(smolvla_new_line_processor\): roboart's LeRobot preprocess applies "
                                           r"only .* without lerobot"):
        LeRobotPreprocess(checkpoint=ckpt, pipeline="builtin")


def test_a_tiny_smolvla_is_embedded_through_its_own_pipeline(tmp_path):
    """SmolVLA itself (tiny SmolVLM backbone built here, random weights), made and saved as
    lerobot-train does; the embedding is the VLM backbone's output over the prefix of image, language
    and state tokens (its text model's final norm, which the prefix pass runs first; averaged over
    the tokens)."""
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    vlm = _tiny_smolvlm(tmp_path / "smolvlm")
    ckpt, pre = _train_like(tmp_path / "train", "smolvla", vlm_model_name=str(vlm), load_vlm_weights=False,
                            num_vlm_layers=2, resize_imgs_with_padding=(32, 32), chunk_size=4, n_action_steps=4,
                            tokenizer_max_length=12, num_steps=2)
    assert (ckpt / "tokenizer").is_dir()  # lerobot saves the tokenizer beside the pipeline
    obs = _observations(3)
    policy = SmolVLAPolicy.from_pretrained(str(ckpt)).eval()
    raw = LeRobotPreprocess(pipeline="builtin")(obs)[0]
    layer = "model.vlm_with_expert.vlm.model.text_model.norm"
    want = _hooked(policy, layer, lambda: policy.predict_action_chunk(pre(dict(raw))))  # (B, prefix tokens, D)
    assert want.ndim == 3 and want.shape[0] == 3
    emb = _embedder(ckpt, "lerobot.policies.smolvla.modeling_smolvla:SmolVLAPolicy.from_pretrained",
                    preprocess="lerobot", method="predict_action_chunk", layer=layer, reduce="mean")
    X = emb.embed(obs)
    assert X.shape == (3, want.shape[2]) and np.abs(X - want.mean(1).numpy()).max() <= TOL
    assert emb.config()["preprocess_config"]["pipeline"].startswith("lerobot 0.7")
    # the language enters the embedding: another instruction, another prefix
    other = [Observation(o.episode_id, o.timestep, o.images, o.proprio, Instruction(text="the plum 7"), id=o.id)
             for o in obs]
    assert np.abs(emb.embed(other) - X).max() > 1e-4

"""The diffusers editor end to end, offline, on tiny random-weight pipelines saved to tmp_path."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.core.editors import EDITORS  # noqa: E402
from roboart.core.factors import FactorLibrary  # noqa: E402
from roboart.core.observations import Instruction  # noqa: E402
from roboart.core.registry import BackendError  # noqa: E402

diffusers = pytest.importorskip("diffusers")  # the [diffusers] extra; CI installs it
LIB = FactorLibrary.load()


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tokenizer_files(root: Path) -> tuple[Path, Path]:
    """A CLIP BPE vocabulary of single letters plus one merged word ("light")."""
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    for tok in ("li", "gh", "ligh", "light</w>"):
        vocab[tok] = len(vocab)
    merges = ["#version: 0.2", "l i", "g h", "li gh", "ligh t</w>"]
    root.mkdir(parents=True, exist_ok=True)
    (root / "vocab.json").write_text(json.dumps(vocab))
    (root / "merges.txt").write_text("\n".join(merges) + "\n")
    return root / "vocab.json", root / "merges.txt"


def _tiny_clip_text(root: Path):
    """(CLIPTokenizer, CLIPTextModel) from small configs: the text side of both tiny pipelines."""
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    vocab, merges = _tokenizer_files(root / "tok")
    tokenizer = CLIPTokenizer(str(vocab), str(merges), model_max_length=16)
    text = CLIPTextModel(CLIPTextConfig(bos_token_id=0, eos_token_id=1, pad_token_id=1, hidden_size=16,
                                        intermediate_size=32, num_attention_heads=2, num_hidden_layers=1,
                                        vocab_size=len(tokenizer), max_position_embeddings=16, projection_dim=16))
    return tokenizer, text


def build_tiny_pipeline(root: Path, kind: str) -> Path:
    import torch
    from diffusers import (AutoencoderKL, EulerAncestralDiscreteScheduler, StableDiffusionInpaintPipeline,
                           StableDiffusionInstructPix2PixPipeline, UNet2DConditionModel)

    torch.manual_seed(0)
    tokenizer, text = _tiny_clip_text(root)
    unet = UNet2DConditionModel(sample_size=8, in_channels=8 if kind == "ip2p" else 9, out_channels=4,
                                block_out_channels=(16, 32), layers_per_block=1, norm_num_groups=8,
                                down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
                                up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), cross_attention_dim=16,
                                attention_head_dim=4)
    vae = AutoencoderKL(in_channels=3, out_channels=3, block_out_channels=(8, 16), norm_num_groups=8,
                        layers_per_block=1, down_block_types=("DownEncoderBlock2D",) * 2,
                        up_block_types=("UpDecoderBlock2D",) * 2, latent_channels=4, sample_size=16)
    cls = StableDiffusionInstructPix2PixPipeline if kind == "ip2p" else StableDiffusionInpaintPipeline
    pipe = cls(vae=vae, text_encoder=text, tokenizer=tokenizer, unet=unet, scheduler=EulerAncestralDiscreteScheduler(steps_offset=1),
               safety_checker=None, feature_extractor=None, requires_safety_checker=False)
    out = root / kind
    pipe.save_pretrained(out)
    return out


def build_tiny_kontext(root: Path) -> Path:
    """FLUX.1 Kontext from small configs: CLIP + T5 text encoders, a 1+1-layer transformer, a tiny VAE."""
    import torch
    from diffusers import AutoencoderKL, FlowMatchEulerDiscreteScheduler, FluxKontextPipeline, FluxTransformer2DModel
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, T5Config, T5EncoderModel

    torch.manual_seed(0)
    tokenizer, text = _tiny_clip_text(root)
    words = ["<pad>", "</s>", "<unk>"] + list("abcdefghijklmnopqrstuvwxyz")
    wordlevel = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="<unk>"))
    wordlevel.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    tokenizer_2 = PreTrainedTokenizerFast(tokenizer_object=wordlevel, pad_token="<pad>", eos_token="</s>",
                                          unk_token="<unk>", model_max_length=16)
    t5 = T5EncoderModel(T5Config(vocab_size=len(words), d_model=16, d_ff=32, d_kv=8, num_layers=1, num_heads=2,
                                 decoder_start_token_id=0, pad_token_id=0, eos_token_id=1))
    transformer = FluxTransformer2DModel(patch_size=1, in_channels=16, num_layers=1, num_single_layers=1,
                                         attention_head_dim=8, num_attention_heads=2, joint_attention_dim=16,
                                         pooled_projection_dim=16, axes_dims_rope=[2, 2, 4])
    vae = AutoencoderKL(in_channels=3, out_channels=3, block_out_channels=(8, 16), norm_num_groups=8, layers_per_block=1,
                        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
                        latent_channels=4, sample_size=16, use_quant_conv=False, use_post_quant_conv=False,
                        shift_factor=0.0609, scaling_factor=1.5035)
    pipe = FluxKontextPipeline(scheduler=FlowMatchEulerDiscreteScheduler(), vae=vae, text_encoder=text,
                               tokenizer=tokenizer, text_encoder_2=t5, tokenizer_2=tokenizer_2, transformer=transformer)
    out = root / "kontext"
    pipe.save_pretrained(out)
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_sd")
    return {"ip2p": build_tiny_pipeline(root, "ip2p"), "inpaint": build_tiny_pipeline(root, "inpaint")}


def test_instruct_pix2pix_end_to_end(tiny):
    img, kp = scene()
    ed = EDITORS.create("diffusers", weights=str(tiny["ip2p"]), device="cpu", resolution=32, num_inference_steps=2)
    assert ed.pipeline == "instruct-pix2pix"
    cands = ed.edit(img, LIB["light_red"], "overhead", 3, 7)
    assert len(cands) == 3
    assert all(c.image.shape == img.shape and c.image.dtype == np.uint8 for c in cands)
    assert len({c.image.tobytes() for c in cands}) == 3, "candidates differ by seed"
    assert [c.params["seed"] for c in cands] == [7000, 7001, 7002]
    again = ed.edit(img, LIB["light_red"], "overhead", 3, 7)
    assert all(np.array_equal(a.image, b.image) for a, b in zip(cands, again)), "deterministic for a seed"
    assert cands[0].params["prompt"] == LIB["light_red"].instruction  # CLIP: the short instruction
    cfg = ed.config()
    json.dumps(cfg)
    assert cfg["pipeline"] == "instruct-pix2pix" and cfg["weights_fingerprint"] and cfg["resolution"] == 32
    # table height: the zoom of appendix A follows the edit
    z = ed.edit(img, LIB["table_height"], "overhead", 1, 0, Instruction("overhead", kp))[0]
    assert z.params["zoom"] == LIB["table_height"].identity["params"]["zoom"] and "keypoint_after" in z.params


def test_inpaint_end_to_end_keeps_the_outside_and_the_keypoint(tiny):
    img, kp = scene(seed=1)
    ed = EDITORS.create("diffusers", weights=str(tiny["inpaint"]), device="cpu", resolution=32, num_inference_steps=2)
    assert ed.pipeline == "inpaint"
    from roboart.core.editors.mat import keypoint_box
    x0, y0, x1, y1 = keypoint_box(img.shape, kp)
    for name in ("laptop", "mat_blue"):
        cands = ed.edit(img, LIB[name], "overhead", 2, 0, Instruction("overhead", kp))
        assert len(cands) == 2
        for c in cands:
            assert c.image.shape == img.shape and 0 < c.params["mask_fraction"] < 1
            assert np.array_equal(c.image[y0:y1, x0:x1], img[y0:y1, x0:x1])
            changed = (c.image != img).any(-1)
            assert changed.any() and not changed.all()


@pytest.mark.skipif(not hasattr(diffusers, "FluxKontextPipeline"), reason="this diffusers has no FLUX.1 Kontext")
def test_flux_kontext_end_to_end(tmp_path):
    img, _ = scene(seed=2)
    weights = build_tiny_kontext(tmp_path)
    ed = EDITORS.create("diffusers", weights=str(weights), device="cpu", resolution=32, num_inference_steps=1,
                        max_sequence_length=16)
    assert ed.pipeline == "flux-kontext" and ed.guidance_scale == 2.5
    cands = ed.edit(img, LIB["mat_green"], "wrist", 2, 1)
    assert [c.image.shape for c in cands] == [img.shape, img.shape]
    assert not np.array_equal(cands[0].image, cands[1].image)
    assert cands[0].params["prompt"] == LIB["mat_green"].prompt("wrist")  # T5 reads the full prompt


def test_missing_or_wrong_weights_are_clear_errors(tmp_path):
    with pytest.raises(BackendError, match="weights directory .* not found"):
        EDITORS.create("diffusers", weights=str(tmp_path / "nope"))
    with pytest.raises(BackendError, match="pass weights=DIR"):
        EDITORS.create("diffusers")
    with pytest.raises(BackendError, match="no model_index.json"):
        EDITORS.create("diffusers", weights=str(tmp_path))
    (tmp_path / "model_index.json").write_text(json.dumps({"_class_name": "StableDiffusionPipeline"}))
    with pytest.raises(BackendError, match="is not one of"):
        EDITORS.create("diffusers", weights=str(tmp_path))
    ed = EDITORS.create("diffusers", weights=str(tmp_path), pipeline="instruct-pix2pix")
    with pytest.raises(BackendError, match="cannot load"):
        ed.edit(scene()[0], LIB["light_red"], "overhead", 1, 0)


def test_weights_by_hub_id_from_the_local_cache(tiny, tmp_path, monkeypatch):
    import hf_cache

    cache = tmp_path / "hf"
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    hf_cache.put(cache, "tiny-org/ip2p", tiny["ip2p"], "a" * 40)
    ed = EDITORS.create("diffusers", weights="tiny-org/ip2p", device="cpu", resolution=32, num_inference_steps=2)
    local = EDITORS.create("diffusers", weights=str(tiny["ip2p"]), device="cpu", resolution=32, num_inference_steps=2)
    img, _ = scene()
    hub_cands, local_cands = (e.edit(img, LIB["light_red"], "overhead", 2, 7) for e in (ed, local))
    assert all(np.array_equal(a.image, b.image) for a, b in zip(hub_cands, local_cands))  # the same model
    cfg = ed.config()
    assert cfg["weights"] == "tiny-org/ip2p" and cfg["weights_fingerprint"] != local.config()["weights_fingerprint"]
    hf_cache.put(cache, "tiny-org/ip2p", tiny["ip2p"], "b" * 40, ref="v2")
    tagged = EDITORS.create("diffusers", weights="tiny-org/ip2p", revision="v2")
    assert tagged.weights.name == "b" * 40 and tagged.config()["weights_fingerprint"] != cfg["weights_fingerprint"]
    with pytest.raises(BackendError, match="'tiny-org/inpaint' are neither a local folder nor in the Hugging Face "
                                           "cache .*hf download tiny-org/inpaint"):
        EDITORS.create("diffusers", weights="tiny-org/inpaint")

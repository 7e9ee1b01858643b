"""The transformers critic on a tiny random-weight LLaVA built from small configs (offline)."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.core.critics import CRITICS, Decision  # noqa: E402
from roboart.core.registry import BackendError  # noqa: E402

transformers = pytest.importorskip("transformers")  # the [vlm] extra


pytestmark = pytest.mark.usefixtures("one_torch_thread")

WORDS = ["<unk>", "<s>", "</s>", "<pad>", "<image>", "True", "False", "Answer", ":", ",", "index", "Image",
         "0", "1", "2", "3", "the", "best", "is", "USER", "ASSISTANT", "."]
TEMPLATE = ("{% for m in messages %}{{ m['role'].upper() }}: {% for c in m['content'] %}"
            "{% if c['type'] == 'image' %}<image> {% else %}{{ c['text'] }} {% endif %}{% endfor %}{% endfor %}ASSISTANT:")


def build_tiny_llava(root: Path) -> Path:
    import torch
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import (CLIPVisionConfig, LlamaConfig, LlavaConfig, LlavaForConditionalGeneration,
                              LlavaProcessor, PreTrainedTokenizerFast)
    try:
        from transformers import CLIPImageProcessorPil as ImageProcessor  # no torchvision needed
    except ImportError:
        from transformers import CLIPImageProcessor as ImageProcessor

    vocab = {w: i for i, w in enumerate(WORDS)}
    backend = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    backend.decoder = decoders.WordPiece(prefix="##")
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="<unk>", bos_token="<s>", eos_token="</s>",
                                        pad_token="<pad>", extra_special_tokens={"image_token": "<image>"})
    processor = LlavaProcessor(image_processor=ImageProcessor(size={"shortest_edge": 16}, crop_size={"height": 16, "width": 16}),
                               tokenizer=tokenizer, patch_size=8, vision_feature_select_strategy="default",
                               chat_template=TEMPLATE, num_additional_image_tokens=1)
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                                       image_size=16, patch_size=8, projection_dim=16),
        text_config=LlamaConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                                num_key_value_heads=2, vocab_size=len(vocab), max_position_embeddings=512,
                                bos_token_id=1, eos_token_id=2, pad_token_id=3),
        image_token_index=vocab["<image>"], vision_feature_layer=-1, vision_feature_select_strategy="default")
    torch.manual_seed(0)
    model = LlavaForConditionalGeneration(config)
    out = root / "tiny-llava"
    model.save_pretrained(out)
    processor.save_pretrained(out)
    return out


def build_tiny_idefics3(root: Path) -> Path:
    """Idefics3 (the SmolVLM family) from small configs: 32x32 images, 4 tokens per image, no splitting."""
    import torch
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import (Idefics3Config, Idefics3ForConditionalGeneration, Idefics3Processor,
                              Idefics3VisionConfig, LlamaConfig, PreTrainedTokenizerFast)
    try:
        from transformers import Idefics3ImageProcessorPil as ImageProcessor
    except ImportError:
        from transformers import Idefics3ImageProcessor as ImageProcessor

    special = ["<image>", "<fake_token_around_image>", "<global-img>", "<end_of_utterance>"]
    rows = [f"<row_{r}_col_{c}>" for r in range(1, 7) for c in range(1, 7)]
    words = ["<unk>", "<s>", "</s>", "<pad>"] + special + WORDS[5:] + rows
    vocab = {w: i for i, w in enumerate(dict.fromkeys(words))}
    backend = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    backend.decoder = decoders.WordPiece(prefix="##")
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="<unk>", bos_token="<s>", eos_token="</s>",
                                        pad_token="<pad>", additional_special_tokens=special + rows)
    template = ("{% for m in messages %}{{ m['role'] | capitalize }}:{% for c in m['content'] %}"
                "{% if c['type'] == 'image' %}<image>{% else %} {{ c['text'] }}{% endif %}{% endfor %}"
                "<end_of_utterance>\n{% endfor %}Assistant:")
    processor = Idefics3Processor(image_processor=ImageProcessor(do_image_splitting=False, size={"longest_edge": 32},
                                                                 max_image_size={"longest_edge": 32}),
                                  tokenizer=tokenizer, image_seq_len=4, chat_template=template)
    vision = Idefics3VisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                                  image_size=32, patch_size=8)
    text = LlamaConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                       num_key_value_heads=2, vocab_size=len(vocab), max_position_embeddings=512,
                       bos_token_id=1, eos_token_id=2, pad_token_id=3)
    torch.manual_seed(0)
    model = Idefics3ForConditionalGeneration(Idefics3Config(vision_config=vision.to_dict(), text_config=text.to_dict(),
                                                            image_token_id=vocab["<image>"], scale_factor=2))
    out = root / "tiny-idefics3"
    model.save_pretrained(out)
    processor.save_pretrained(out)
    return out


@pytest.fixture(scope="module")
def tiny_llava(tmp_path_factory):
    return build_tiny_llava(tmp_path_factory.mktemp("vlm"))


def test_random_vlm_answer_is_parsed_or_recorded_as_failure(tiny_llava):
    img, _ = scene()
    cands = [np.roll(img, k, axis=0) for k in range(1, 5)]
    critic = CRITICS.create("transformers", weights=str(tiny_llava), device="cpu", max_new_tokens=12)
    decisions = [critic.judge(img, cands, "Change the color of the pink mat to blue") for _ in range(2)]
    for d in decisions:
        assert isinstance(d, Decision)
        assert d.source in ("critic", "critic-failure")
        if d.source == "critic-failure":
            assert not d.accepted and d.best is None and d.reasoning.startswith("transformers:")
        elif d.accepted:
            assert d.best in range(4)
    assert decisions[0] == decisions[1], "greedy decoding: the same verdict for the same images"
    cfg = critic.config()
    assert cfg["weights_fingerprint"] and cfg["max_new_tokens"] == 12


def test_the_prompt_reaches_the_model_with_every_image(tiny_llava):
    img, _ = scene()
    critic = CRITICS.create("transformers", weights=str(tiny_llava), device="cpu", max_new_tokens=2)
    from roboart.core.critics.vlm import build_prompt
    parts = build_prompt(img, [img, img], "x")
    assert sum(k == "image" for k, _ in parts) == 3
    assert isinstance(critic.ask(parts), str)


def test_idefics3_family_runs_too(tmp_path):
    img, _ = scene(seed=1)
    critic = CRITICS.create("transformers", weights=str(build_tiny_idefics3(tmp_path)), device="cpu", max_new_tokens=8)
    d = critic.judge(img, [img, np.flipud(img).copy()], "Add a person close to the table")
    assert d.source in ("critic", "critic-failure")
    assert d.best is None or d.best in (0, 1)


def test_missing_weights_are_a_clear_error(tmp_path):
    with pytest.raises(BackendError, match="weights directory .* not found"):
        CRITICS.create("transformers", weights=str(tmp_path / "nope"))
    with pytest.raises(BackendError, match="pass weights=DIR"):
        CRITICS.create("transformers")
    with pytest.raises(BackendError, match="no config.json"):
        CRITICS.create("transformers", weights=str(tmp_path))


def test_weights_by_hub_id_from_the_local_cache(tiny_llava, tmp_path, monkeypatch):
    import hf_cache

    cache = tmp_path / "hf"
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    hf_cache.put(cache, "tiny-org/llava", tiny_llava, "c" * 40)
    img, _ = scene()
    critic = CRITICS.create("transformers", weights="tiny-org/llava", device="cpu", max_new_tokens=4)
    local = CRITICS.create("transformers", weights=str(tiny_llava), device="cpu", max_new_tokens=4)
    cands = [np.roll(img, 3, axis=0), img]
    assert critic.judge(img, cands, "x") == local.judge(img, cands, "x")  # the same model, greedy
    cfg = critic.config()
    assert cfg["weights"] == "tiny-org/llava" and cfg["weights_fingerprint"] != local.config()["weights_fingerprint"]
    with pytest.raises(BackendError, match=r"'tiny-org/nope' are neither .*huggingface-cli download tiny-org/nope"):
        CRITICS.create("transformers", weights="tiny-org/nope")

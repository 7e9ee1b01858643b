"""A local VLM critic with transformers, from a weights directory or a hub id already in the local
Hugging Face cache (LLaVA / Idefics3 / SmolVLM family; ``editors/weights.py``: nothing is downloaded).

``AutoProcessor`` and ``AutoModelForImageTextToText`` (``AutoModelForVision2Seq`` on older
transformers) load with ``local_files_only=True``. The prompt is appendix B's, interleaved through
the processor's chat template (``{"type": "image"}`` entries) when it has one, else as plain text
with the processor's image token. Greedy decoding by default, so the same images give the same
verdict. Any failure to read the answer, or to run the model on these inputs, is a critic failure.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..devices import check_device
from ..editors.weights import resolve_weights
from ..registry import BackendError, require_package, version_at_least
from .base import Decision
from .vlm import Part, VLMCritic, _clip, prompt_text

NESTED_IMAGES = ("idefics2", "idefics3", "smolvlm")  # processors that take one image list per prompt


class TransformersCritic(VLMCritic):
    name = "transformers"

    def __init__(self, weights: str | Path | None = None, device: str = "auto", dtype: str = "auto",
                 max_new_tokens: int = 512, do_sample: bool = False, format_hint: bool = True,
                 revision: str | None = None) -> None:
        # a local folder, or a hub id (with an optional revision) resolved from the local HF cache
        self._weights = resolve_weights(weights, "transformers critic", "--critic-opt weights=/models/SmolVLM-Instruct",
                                        revision=revision, extra="vlm")
        self.weights = self._weights.path
        if not (self.weights / "config.json").is_file():
            raise BackendError(f"transformers critic: {str(self.weights)!r} has no config.json: not a transformers model folder")
        self.device = check_device(device, "transformers critic")  # "auto": cuda if available, else cpu
        self.dtype = dtype  # "auto": bfloat16 on cuda, float32 on cpu
        self.max_new_tokens = int(max_new_tokens)  # room for the chain of thought
        self.do_sample = bool(do_sample)
        self.format_hint = bool(format_hint)
        self._model = None
        self._weights_fingerprint = self._weights.fingerprint()  # once: config() enters every cache key

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "weights": self._weights.name, "weights_fingerprint": self._weights_fingerprint,
                "dtype": self.dtype, "max_new_tokens": self.max_new_tokens, "do_sample": self.do_sample,
                "format_hint": self.format_hint}

    def _load(self):
        if self._model is not None:
            return self._processor, self._model
        torch = require_package("torch", "vlm")
        transformers = require_package("transformers", "vlm")
        device = self.device
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        dtype = self.dtype if self.dtype != "auto" else ("bfloat16" if device == "cuda" else "float32")
        auto = getattr(transformers, "AutoModelForImageTextToText", None) or getattr(transformers, "AutoModelForVision2Seq")
        try:
            processor = transformers.AutoProcessor.from_pretrained(str(self.weights), local_files_only=True)
            dtype_kw = "dtype" if version_at_least(transformers, (4, 56)) else "torch_dtype"  # renamed in 4.56
            model = auto.from_pretrained(str(self.weights), local_files_only=True, **{dtype_kw: getattr(torch, dtype)})
        except (OSError, ValueError, KeyError) as exc:
            raise BackendError(f"transformers critic: cannot load a vision-language model from {str(self.weights)!r}: "
                               f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        model.to(device).eval()
        self._processor, self._model, self._device = processor, model, device
        return processor, model

    def ask(self, parts: list[Part]) -> str:
        from PIL import Image
        torch = require_package("torch", "vlm")
        processor, model = self._load()
        images = [Image.fromarray(np.asarray(p, dtype=np.uint8)) for kind, p in parts if kind == "image"]
        if getattr(processor, "chat_template", None):
            content = [{"type": "text", "text": p} if kind == "text" else {"type": "image"} for kind, p in parts]
            text = processor.apply_chat_template([{"role": "user", "content": content}], add_generation_prompt=True)
        else:
            text = prompt_text(parts, getattr(processor, "image_token", "<image>"))
        model_type = getattr(model.config, "model_type", "")
        batch = [images] if model_type in NESTED_IMAGES else images
        inputs = processor(images=batch, text=text, return_tensors="pt").to(self._device)
        inputs.pop("token_type_ids", None)  # some tokenizers emit it; VLM generate() rejects it before transformers 5
        with torch.inference_mode():
            out = model.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=self.do_sample)
        new = out[:, inputs["input_ids"].shape[1]:]
        return processor.batch_decode(new, skip_special_tokens=True)[0]

    def judge(self, original: np.ndarray, candidates: Sequence[np.ndarray], instruction: str,
              context: dict[str, Any] | None = None) -> Decision:
        try:
            return super().judge(original, candidates, instruction, context)
        except BackendError:
            raise  # missing weights or extras: the user's to fix
        except (RuntimeError, ValueError, IndexError, TypeError) as exc:  # the model choked on these inputs
            return Decision(False, None, f"{self.name}: the model failed on this input "
                            f"({type(exc).__name__}: {_clip(exc, 300)})", "critic-failure")

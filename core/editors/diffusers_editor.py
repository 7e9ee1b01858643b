"""Local generative editing with diffusers pipelines, from a weights directory or a hub id already in
the local Hugging Face cache (no hub access at run time; ``weights.py``).

Supported pipelines (``pipeline="auto"`` reads ``model_index.json``'s ``_class_name``):

* ``instruct-pix2pix``: ``StableDiffusionInstructPix2PixPipeline`` (the short instruction works
  best: its CLIP text encoder reads 77 tokens);
* ``inpaint``: ``StableDiffusionInpaintPipeline`` / SDXL inpaint, with a mask per program: the lit
  region (a relight), the mat (a mat recoloured, the table zoomed), or a box at the mat's edge for a distractor (placed as the procedural editor
  places sprites, never over the target keypoint); the original is pasted back outside the mask;
* ``flux-kontext``: ``FluxKontextPipeline``; ``qwen-image-edit``: ``QwenImageEditPipeline`` (when the
  installed diffusers has them).

Images are resized to ``resolution`` (a multiple of 8) for the pipeline and back to the input size.
Candidate ``i`` of seed ``s`` uses ``torch.Generator("cpu").manual_seed((s * 1000 + i) mod 2**63)``. Table
height (geometry) gets appendix A's zoom on the table after the colour edit.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from ..devices import check_device
from ..factors import Factor, FactorError
from ..registry import BackendError, require_package, version_at_least
from .base import Candidate, Editor
from .mat import MatNotFoundError, find_mat, keypoint_box, keypoint_for
from .weights import resolve_weights

PIPELINES = {  # our name -> diffusers class names that implement it
    "instruct-pix2pix": ("StableDiffusionInstructPix2PixPipeline", "StableDiffusionXLInstructPix2PixPipeline"),
    "inpaint": ("StableDiffusionInpaintPipeline", "StableDiffusionXLInpaintPipeline"),
    "flux-kontext": ("FluxKontextPipeline",),
    "qwen-image-edit": ("QwenImageEditPipeline", "QwenImageEditPlusPipeline"),
}
SHORT_PROMPT = ("instruct-pix2pix", "inpaint")  # CLIP encoders: the short instruction, not the full prompt




class DiffusersEditor(Editor):
    name = "diffusers"

    def __init__(self, weights: str | Path | None = None, pipeline: str = "auto", device: str = "auto",
                 dtype: str = "auto", resolution: int | None = None, num_inference_steps: int = 30,
                 guidance_scale: float | None = None, image_guidance_scale: float = 1.5,
                 strength: float = 0.99, prompt_source: str = "auto", negative_prompt: str | None = None,
                 max_sequence_length: int = 512, revision: str | None = None) -> None:
        # a local folder, or a hub id (with an optional revision) resolved from the local HF cache
        self._weights = resolve_weights(weights, "diffusers editor", "--editor-opt weights=/models/instruct-pix2pix",
                                        revision=revision, extra="diffusers")
        self.weights = self._weights.path
        index = self.weights / "model_index.json"
        if not index.is_file():
            raise BackendError(f"diffusers editor: {str(self.weights)!r} has no model_index.json: not a diffusers pipeline folder")
        try:
            self._index = json.loads(index.read_text())
        except json.JSONDecodeError as exc:
            raise BackendError(f"diffusers editor: {index}: invalid JSON ({exc})") from None
        self.class_name = str(self._index.get("_class_name", ""))
        if pipeline == "auto":
            pipeline = next((k for k, names in PIPELINES.items() if self.class_name in names), "")
            if not pipeline:
                raise BackendError(f"diffusers editor: pipeline class {self.class_name!r} in {index} is not one of "
                                   f"{', '.join(n for names in PIPELINES.values() for n in names)}; pass pipeline=...")
        if pipeline not in PIPELINES:
            raise BackendError(f"diffusers editor: pipeline {pipeline!r}; expected auto or one of {', '.join(PIPELINES)}")
        if resolution is None:  # the models' training resolutions
            resolution = 512 if pipeline in SHORT_PROMPT else 1024
        if resolution % 16 or resolution < 16:
            raise FactorError(f"diffusers editor: field 'resolution' must be a positive multiple of 16, got {resolution}")
        if prompt_source not in ("auto", "prompt", "instruction"):
            raise FactorError(f"diffusers editor: field 'prompt_source' must be auto, prompt or instruction, got {prompt_source!r}")
        self.pipeline = pipeline
        self.device = check_device(device, "diffusers editor")  # "auto": cuda, then mps, then cpu
        self.dtype = dtype  # "auto": float16 on cuda, float32 elsewhere
        self.resolution = int(resolution)  # default: 512 for SD-based pipelines, 1024 for FLUX / Qwen
        self.max_sequence_length = int(max_sequence_length)  # FLUX / Qwen text encoders (T5 / Qwen2.5-VL)
        self.num_inference_steps = int(num_inference_steps)
        # guidance defaults per pipeline (the model cards' values)
        default_guidance = {"instruct-pix2pix": 7.5, "inpaint": 7.5, "flux-kontext": 2.5, "qwen-image-edit": 4.0}
        self.guidance_scale = float(guidance_scale if guidance_scale is not None else default_guidance[pipeline])
        self.image_guidance_scale = float(image_guidance_scale)  # instruct-pix2pix: faithfulness to the input
        self.strength = float(strength)  # inpaint: how much of the masked region is re-noised
        self.prompt_source = prompt_source
        self.negative_prompt = negative_prompt
        self._pipe = None
        self._weights_fingerprint = self._fingerprint()  # once: config() is called for every cache key

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "weights": self._weights.name, "weights_fingerprint": self._weights_fingerprint,
                "pipeline": self.pipeline, "class": self.class_name, "dtype": self.dtype, "device": self.device,
                "resolution": self.resolution, "num_inference_steps": self.num_inference_steps,
                "guidance_scale": self.guidance_scale, "image_guidance_scale": self.image_guidance_scale,
                "strength": self.strength, "prompt_source": self.prompt_source,
                "negative_prompt": self.negative_prompt, "max_sequence_length": self.max_sequence_length}

    def _fingerprint(self) -> str:
        """model_index.json plus the weights' fingerprint (a hub snapshot's commit, or a folder's contents)."""
        return hashlib.sha256((json.dumps(self._index, sort_keys=True) + self._weights.fingerprint()).encode()).hexdigest()[:16]

    # -- loading ----------------------------------------------------------------------------------

    def _resolve_device(self, torch) -> str:
        if self.device != "auto":
            return self.device
        if torch.cuda.is_available():
            return "cuda"
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return "mps"
        return "cpu"

    def _load(self):
        if self._pipe is not None:
            return self._pipe
        torch = require_package("torch", "diffusers")
        diffusers = require_package("diffusers", "diffusers")
        names = PIPELINES[self.pipeline]
        cls = next((getattr(diffusers, n) for n in ([self.class_name] if self.class_name in names else []) + list(names)
                    if hasattr(diffusers, n)), None)
        if cls is None:
            raise BackendError(f"diffusers editor: the installed diffusers {diffusers.__version__} has no "
                               f"{' or '.join(names)}; upgrade with pip install -U 'roboart[diffusers]'")
        device = self._resolve_device(torch)
        dtype = self.dtype if self.dtype != "auto" else ("float16" if device == "cuda" else "float32")
        try:
            torch_dtype = getattr(torch, dtype)
        except AttributeError:
            raise FactorError(f"diffusers editor: field 'dtype' {dtype!r} is not a torch dtype") from None
        # from_pretrained's torch_dtype is deprecated from diffusers 0.40 on (removed in 1.0): dtype
        dtype_kw = "dtype" if version_at_least(diffusers, (0, 40)) else "torch_dtype"
        kwargs: dict[str, Any] = {"local_files_only": True, dtype_kw: torch_dtype}
        if "safety_checker" in self._index:
            kwargs.update(safety_checker=None, requires_safety_checker=False)
        try:
            pipe = cls.from_pretrained(str(self.weights), **kwargs)
        except (OSError, ValueError, EnvironmentError) as exc:
            raise BackendError(f"diffusers editor: cannot load {cls.__name__} from {str(self.weights)!r}: "
                               f"{str(exc).splitlines()[0]}") from None
        pipe = pipe.to(device)
        pipe.set_progress_bar_config(disable=True)
        self._pipe, self._device = pipe, device
        return pipe

    # -- editing ----------------------------------------------------------------------------------

    def _text(self, factor: Factor, camera: str) -> str:
        source = self.prompt_source
        if source == "auto":
            source = "instruction" if self.pipeline in SHORT_PROMPT else "prompt"
        return factor.instruction if source == "instruction" and factor.instruction else factor.prompt(camera)

    def edit(self, image: np.ndarray, factor: Factor, camera: str, n: int, seed: int,
             instruction: Any | None = None) -> list[Candidate]:
        torch = require_package("torch", "diffusers")
        pipe = self._load()
        h, w = image.shape[:2]
        r = self.resolution
        src = Image.fromarray(image).resize((r, r), Image.BICUBIC)
        prompt = self._text(factor, camera)
        keypoint = keypoint_for(instruction, camera)
        seeds = [(int(seed) * 1000 + i) % 2 ** 63 for i in range(int(n))]
        common: dict[str, Any] = {"num_inference_steps": self.num_inference_steps, "output_type": "pil"}
        if self.negative_prompt is not None:
            common["negative_prompt"] = self.negative_prompt

        def gens(ss):
            return [torch.Generator("cpu").manual_seed(s) for s in ss]

        masks: list[np.ndarray | None] = [None] * len(seeds)
        with torch.inference_mode():
            if self.pipeline == "inpaint":
                outs = []
                for i, s in enumerate(seeds):  # a mask per candidate (distractor placement varies)
                    masks[i] = inpaint_mask(image, factor, camera, keypoint, s)
                    m = Image.fromarray((masks[i] * 255).astype(np.uint8)).resize((r, r), Image.NEAREST)
                    res = pipe(prompt=prompt, image=src, mask_image=m, height=r, width=r, strength=self.strength,
                               guidance_scale=self.guidance_scale, num_images_per_prompt=1, generator=gens([s]),
                               **common)
                    outs.append(res.images[0])
            else:
                call = dict(prompt=prompt, image=src, num_images_per_prompt=len(seeds), generator=gens(seeds), **common)
                if self.pipeline == "instruct-pix2pix":
                    # one (prompt, image) pair per candidate: its num_images_per_prompt path is deprecated
                    call.update(prompt=[prompt] * len(seeds), image=[src] * len(seeds), num_images_per_prompt=1,
                                guidance_scale=self.guidance_scale, image_guidance_scale=self.image_guidance_scale)
                elif self.pipeline == "flux-kontext":
                    # we resized the input to r x r: keep that size (Kontext would snap it to ~1 MP)
                    call.update(guidance_scale=self.guidance_scale, height=r, width=r, max_area=r * r,
                                _auto_resize=False, max_sequence_length=self.max_sequence_length)
                else:  # qwen-image-edit: classifier-free guidance through true_cfg_scale
                    call.update(true_cfg_scale=self.guidance_scale, height=r, width=r,
                                negative_prompt=self.negative_prompt or " ",
                                max_sequence_length=self.max_sequence_length)
                outs = pipe(**_supported(pipe, call)).images
        cands = []
        for i, (s, out) in enumerate(zip(seeds, outs)):
            arr = np.asarray(out.convert("RGB").resize((w, h), Image.BICUBIC), dtype=np.uint8).copy()
            params: dict[str, Any] = {"seed": s, "index": i, "pipeline": self.pipeline, "prompt": prompt}
            if masks[i] is not None:  # keep the original outside the mask (the VAE round trip blurs it)
                m = masks[i][..., None].astype(np.float32)
                arr = (arr * m + image * (1 - m)).round().astype(np.uint8)
                params["mask_fraction"] = round(float(masks[i].mean()), 4)
            zoom = table_zoom(factor)
            if zoom is not None:  # an image editor cannot move the camera: the table's zoom is geometric
                arr, zparams = _zoom(image, arr, zoom, camera, keypoint)
                params.update(zparams)
            cands.append(Candidate(arr, params))
        return cands


def _supported(pipe, call: dict[str, Any]) -> dict[str, Any]:
    """Drop keyword arguments this diffusers version's pipeline does not take (``max_area`` is new)."""
    import inspect
    params = inspect.signature(pipe.__call__).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return call
    return {k: v for k, v in call.items() if k in params}


def inpaint_mask(image: np.ndarray, factor: Factor, camera: str, keypoint, seed: int) -> np.ndarray:
    """(H, W) {0, 1} float mask of where the factor's change goes; the keypoint's patch is never in it."""
    from scipy import ndimage

    from .procedural import ProceduralEditor
    h, w = image.shape[:2]
    mask = np.zeros((h, w), np.float32)
    if factor.kind == "lighting":
        mask[h // 2 if camera == "overhead" else 0:] = 1.0
        return mask  # light reaches the target too: the keypoint patch is recoloured, not covered
    if all((op.name == "resurface" and op.surface == "mat") or (op.name == "geometry" and op.legacy)
           for op in factor.program.ops):  # the mat recoloured (and the table zoomed: table_zoom)
        mat = find_mat(image, camera)
        mask[ndimage.binary_dilation(mat.surface, iterations=1)] = 1.0
    else:  # the box where the procedural editor would put its sprite, a bit larger; for another edit
        # program, where the procedural editor changes pixels (dilated)
        cand = ProceduralEditor().edit(image, factor, camera, 1, seed, keypoint)[0]
        if "box" in cand.params:
            x0, y0, x1, y1 = cand.params["box"]
            pad = max(1, (x1 - x0) // 8)
            mask[max(0, y0 - pad): max(0, y1 + pad), max(0, x0 - pad): max(0, x1 + pad)] = 1.0
        else:
            changed = np.abs(cand.image.astype(np.int16) - image.astype(np.int16)).max(-1) > 12
            mask[ndimage.binary_dilation(changed, iterations=2)] = 1.0
    if keypoint is not None:
        kx0, ky0, kx1, ky1 = keypoint_box(image.shape, keypoint)
        mask[ky0:ky1, kx0:kx1] = 0.0
    return mask


def table_zoom(factor: Factor) -> float | None:
    """The zoom in about the table of the factor's program (appendix A's table height), else None."""
    return next((float(op.zoom) for op in factor.program.ops if op.name == "geometry" and op.legacy), None)


def _zoom(original: np.ndarray, edited: np.ndarray, zoom: float, camera: str, keypoint):
    from .procedural import zoom_on
    try:
        center = find_mat(original, camera).centroid
    except MatNotFoundError:
        center = (original.shape[1] / 2.0, original.shape[0] / 2.0)
    return zoom_on(edited, center, zoom, keypoint)

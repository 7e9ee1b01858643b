"""OpenAI image editing (``POST {base_url}/images/edits``, multipart), e.g. ``gpt-image-1``.

The key comes from ``OPENAI_API_KEY`` (Authorization: Bearer). One request asks for ``n`` images;
the images API takes no seed, so repeated calls differ: the run store's cache is what keeps a paid
edit from being repeated (``config()`` holds everything else that changes the output).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..factors import Factor
from .base import Candidate, Editor
from .remote import RemoteBackend, RemoteError, api_key, client_for, decode_image, png_bytes


class OpenAIEditor(RemoteBackend, Editor):
    name = "openai"

    def __init__(self, model: str = "gpt-image-1", base_url: str = "https://api.openai.com/v1",
                 api_key_env: str = "OPENAI_API_KEY", size: str = "1024x1024", quality: str | None = None,
                 timeout: float = 180.0, max_retries: int = 4, backoff: float = 1.0, max_concurrency: int = 2,
                 resolution: int = 1024, requests_per_minute: float | None = None) -> None:
        self.model, self.base_url, self.api_key_env = model, base_url.rstrip("/"), api_key_env
        self.size, self.quality = size, quality
        self.timeout, self.max_retries, self.backoff = float(timeout), int(max_retries), float(backoff)
        self._remote_limits(max_concurrency, requests_per_minute)
        self.resolution = int(resolution)  # the input is upscaled to this square size before upload
        key = api_key(api_key_env, f"editor {self.name}")
        self._client = client_for(self, "editor", {"Authorization": f"Bearer {key.value}"}, key)

    def __repr__(self) -> str:
        return f"OpenAIEditor(model={self.model!r})"

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "model": self.model, "base_url": self.base_url, "api_key_env": self.api_key_env,
                "size": self.size, "quality": self.quality, "resolution": self.resolution, "seedable": False}

    def edit(self, image: np.ndarray, factor: Factor, camera: str, n: int, seed: int,
             instruction: Any | None = None) -> list[Candidate]:
        from PIL import Image
        h, w = image.shape[:2]
        big = np.asarray(Image.fromarray(image).resize((self.resolution, self.resolution), Image.BICUBIC))
        prompt = factor.prompt(camera)
        data = {"model": self.model, "prompt": prompt, "n": str(int(n)), "size": self.size}
        if self.quality:
            data["quality"] = self.quality
        files = {"image": ("image.png", png_bytes(big), "image/png")}
        reply = self._client.post("images/edits", data=data, files=files)
        items = reply.get("data") if isinstance(reply, dict) else None
        if not isinstance(items, list) or not items:
            raise RemoteError(f"editor {self.name}: reply has no 'data' list of images")
        out = []
        for i, item in enumerate(items[: int(n)]):
            if not isinstance(item, dict):
                raise RemoteError(f"editor {self.name}: reply item {i} is not an object")
            if item.get("b64_json"):
                img = decode_image(item["b64_json"], (w, h), f"editor {self.name}")
            elif item.get("url"):
                img = decode_image(self._client.get_bytes(item["url"]), (w, h), f"editor {self.name}")
            else:
                raise RemoteError(f"editor {self.name}: reply item {i} has neither b64_json nor url")
            out.append(Candidate(img, {"seed": int(seed), "index": i, "model": self.model, "prompt": prompt}))
        if len(out) < int(n):
            raise RemoteError(f"editor {self.name}: asked for {n} images, got {len(out)}")
        return out

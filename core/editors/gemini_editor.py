"""Gemini image editing (e.g. ``gemini-2.5-flash-image``) over the Generative Language REST API.

Wire format (what the google-genai SDK sends): ``POST {base_url}/v1beta/models/{model}:generateContent``
with the key in the ``x-goog-api-key`` header; the request's parts are the camera's prompt and the
image (``inline_data``); the reply's ``inlineData`` part is the edit. One request per candidate,
at most ``max_concurrency`` at once, each with ``generationConfig.seed = (seed * 1000 + i) mod 2**31`` (an int32).
We use httpx rather than the SDK so that retries, redaction and a local test server are ours.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from ..critics.gemini_critic import GEMINI_URL, gemini_parts, gemini_reply_parts
from ..factors import Factor
from .base import Candidate, Editor
from .remote import RemoteBackend, RemoteError, api_key, client_for, decode_image


class GeminiEditor(RemoteBackend, Editor):
    name = "gemini"

    def __init__(self, model: str = "gemini-2.5-flash-image", base_url: str = GEMINI_URL,
                 api_key_env: str = "GEMINI_API_KEY", timeout: float = 120.0, max_retries: int = 4,
                 backoff: float = 1.0, max_concurrency: int = 4, temperature: float = 1.0,
                 resolution: int = 1024, requests_per_minute: float | None = None) -> None:
        self.model, self.base_url, self.api_key_env = model, base_url.rstrip("/"), api_key_env
        self.timeout, self.max_retries, self.backoff = float(timeout), int(max_retries), float(backoff)
        self._remote_limits(max_concurrency, requests_per_minute)
        self.temperature = float(temperature)  # > 0 so that seeds give different candidates
        self.resolution = int(resolution)  # the input is upscaled to this (square) size: 96 px is too small
        key = api_key(api_key_env, f"editor {self.name}")
        self._client = client_for(self, "editor", {"x-goog-api-key": key.value}, key)

    def __repr__(self) -> str:
        return f"GeminiEditor(model={self.model!r})"

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "model": self.model, "base_url": self.base_url, "api_key_env": self.api_key_env,
                "temperature": self.temperature, "resolution": self.resolution}

    def edit(self, image: np.ndarray, factor: Factor, camera: str, n: int, seed: int,
             instruction: Any | None = None) -> list[Candidate]:
        from PIL import Image
        h, w = image.shape[:2]
        big = np.asarray(Image.fromarray(image).resize((self.resolution, self.resolution), Image.BICUBIC))
        prompt = factor.prompt(camera)
        parts = gemini_parts([("text", prompt), ("image", big)])
        seeds = [(int(seed) * 1000 + i) % 2 ** 31 for i in range(int(n))]  # the API's seed is an int32

        def one(s: int) -> Candidate:
            body = {"contents": [{"role": "user", "parts": parts}],
                    "generationConfig": {"responseModalities": ["TEXT", "IMAGE"], "temperature": self.temperature,
                                         "seed": s}}
            reply = self._client.post(f"v1beta/models/{self.model}:generateContent", json_body=body)
            for part in gemini_reply_parts(reply, f"editor {self.name}"):
                blob = part.get("inlineData") or part.get("inline_data") if isinstance(part, dict) else None
                if blob and blob.get("data"):
                    img = decode_image(blob["data"], (w, h), f"editor {self.name}")
                    return Candidate(img, {"seed": s, "model": self.model, "prompt": prompt})
            text = " ".join(p.get("text", "") for p in gemini_reply_parts(reply, "") if isinstance(p, dict))[:200]
            raise RemoteError(f"editor {self.name}: the reply has no image (text: {text!r})")

        with ThreadPoolExecutor(max_workers=max(1, min(self.max_concurrency, len(seeds)))) as pool:
            return list(pool.map(one, seeds))

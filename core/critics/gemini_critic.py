"""Gemini as the critic (the paper used Gemini 1.5 Pro), over the Generative Language REST API.

We speak the REST wire format with httpx (``POST {base_url}/v1beta/models/{model}:generateContent``,
key in the ``x-goog-api-key`` header, never in the URL) instead of the google-genai SDK, so that the
backend runs against a local test server and the key can be kept out of every log and error.
"""
from __future__ import annotations

from typing import Any

from ..editors.remote import RemoteBackend, RemoteError, api_key, client_for, png_b64
from .vlm import Part, VLMCritic

GEMINI_URL = "https://generativelanguage.googleapis.com"


def gemini_parts(parts: list[Part]) -> list[dict[str, Any]]:
    return [{"text": p} if kind == "text" else {"inline_data": {"mime_type": "image/png", "data": png_b64(p)}}
            for kind, p in parts]


def gemini_reply_parts(reply: Any, backend: str) -> list[dict[str, Any]]:
    try:
        parts = reply["candidates"][0]["content"]["parts"]
    except (KeyError, IndexError, TypeError):
        reason = ""
        if isinstance(reply, dict):
            fb = reply.get("promptFeedback") or {}
            reason = f" (blocked: {fb.get('blockReason')})" if fb.get("blockReason") else ""
        raise RemoteError(f"{backend}: reply has no candidates[0].content.parts{reason}") from None
    if not isinstance(parts, list):
        raise RemoteError(f"{backend}: reply's content.parts is not a list")
    return parts


class GeminiCritic(RemoteBackend, VLMCritic):
    name = "gemini"

    def __init__(self, model: str = "gemini-2.5-pro", base_url: str = GEMINI_URL, api_key_env: str = "GEMINI_API_KEY",
                 timeout: float = 120.0, max_retries: int = 4, backoff: float = 1.0, max_concurrency: int = 4,
                 temperature: float = 0.0, format_hint: bool = True, requests_per_minute: float | None = None) -> None:
        self.model, self.base_url, self.api_key_env = model, base_url.rstrip("/"), api_key_env
        self.timeout, self.max_retries, self.backoff = float(timeout), int(max_retries), float(backoff)
        self._remote_limits(max_concurrency, requests_per_minute)
        self.temperature = float(temperature)
        self.format_hint = bool(format_hint)
        key = api_key(api_key_env, f"critic {self.name}")
        self._client = client_for(self, "critic", {"x-goog-api-key": key.value}, key)

    def __repr__(self) -> str:
        return f"GeminiCritic(model={self.model!r})"

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "model": self.model, "base_url": self.base_url, "api_key_env": self.api_key_env,
                "temperature": self.temperature, "format_hint": self.format_hint}

    def ask(self, parts: list[Part]) -> str:
        body = {"contents": [{"role": "user", "parts": gemini_parts(parts)}],
                "generationConfig": {"temperature": self.temperature}}
        reply = self._client.post(f"v1beta/models/{self.model}:generateContent", json_body=body)
        texts = [p.get("text", "") for p in gemini_reply_parts(reply, f"critic {self.name}") if isinstance(p, dict)]
        return "".join(texts)

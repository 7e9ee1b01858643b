"""A chat VLM over the OpenAI chat-completions wire format: OpenAI itself, or a local vLLM / Ollama.

``base_url`` picks the server (``https://api.openai.com/v1`` by default; a local vLLM is e.g.
``http://127.0.0.1:8000/v1``, Ollama ``http://127.0.0.1:11434/v1``). The key is read from the
environment variable ``api_key_env``: by default ``OPENAI_API_KEY`` for api.openai.com (required)
and none for any other server, so that an OpenAI key is never sent to a server it was not meant for
(name one, e.g. ``api_key_env=VLLM_API_KEY``, for a server that wants a key).
Images go as ``data:image/png;base64`` URLs in appendix B's interleaved order.
"""
from __future__ import annotations

from typing import Any

from ..editors.remote import RemoteBackend, RemoteError, api_key, client_for, origin, png_b64
from .vlm import Part, VLMCritic


class OpenAICompatibleCritic(RemoteBackend, VLMCritic):
    name = "openai-compatible"

    def __init__(self, model: str = "gpt-4o", base_url: str = "https://api.openai.com/v1",
                 api_key_env: str | None = None, timeout: float = 60.0, max_retries: int = 4,
                 backoff: float = 1.0, max_concurrency: int = 4, temperature: float = 0.0,
                 max_tokens: int = 1024, format_hint: bool = True, requests_per_minute: float | None = None) -> None:
        self.model = model
        self.base_url = base_url.rstrip("/")
        openai_host = origin(self.base_url)[:2] == ("https", "api.openai.com")  # the host, not a substring
        self.api_key_env = api_key_env or ("OPENAI_API_KEY" if openai_host else None)
        self.timeout, self.max_retries, self.backoff = float(timeout), int(max_retries), float(backoff)
        self._remote_limits(max_concurrency, requests_per_minute)
        self.temperature = float(temperature)  # 0: the same answer for the same images (cacheable)
        self.max_tokens = int(max_tokens)  # room for the chain of thought
        self.format_hint = bool(format_hint)
        key = api_key(self.api_key_env, f"critic {self.name}", required=openai_host) if self.api_key_env else None
        headers = {"Authorization": f"Bearer {key.value}"} if key else {}
        self._client = client_for(self, "critic", headers, key)

    def __repr__(self) -> str:
        return f"OpenAICompatibleCritic(model={self.model!r}, base_url={self.base_url!r})"

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "model": self.model, "base_url": self.base_url, "api_key_env": self.api_key_env,
                "temperature": self.temperature, "max_tokens": self.max_tokens, "format_hint": self.format_hint}

    def ask(self, parts: list[Part]) -> str:
        content = [{"type": "text", "text": p} if kind == "text"
                   else {"type": "image_url", "image_url": {"url": f"data:image/png;base64,{png_b64(p)}"}}
                   for kind, p in parts]
        body = {"model": self.model, "messages": [{"role": "user", "content": content}],
                "temperature": self.temperature, "max_tokens": self.max_tokens}
        reply = self._client.post("chat/completions", json_body=body)
        try:
            message = reply["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise RemoteError(f"critic {self.name}: reply has no choices[0].message.content") from None
        if isinstance(message, list):  # some servers return content parts
            message = "".join(part.get("text", "") for part in message if isinstance(part, dict))
        return str(message or "")

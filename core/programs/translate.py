"""Prompt -> edit program by asking a chat LLM for JSON against the op schema (optional).

The offline parser (``parser.py``) reads the words it knows; a translator asks a language model
(any server speaking the OpenAI chat-completions format: OpenAI, a local vLLM or Ollama, Gemini's
OpenAI-compatible endpoint) for ``{"ops": [...]}`` and validates the reply exactly like typed input
(:meth:`Program.from_json`: unknown ops and fields, out-of-range values are one-line errors). The
model sees the schema :func:`op_schema` writes from the registered ops' fields and docstrings, and
nothing but the prompt: no image, no key in any log (``core/editors/remote.py``).

    translator = LLMTranslator(model="gpt-4o-mini")            # OPENAI_API_KEY from the environment
    program = translator.translate("a spooky purple haze and two pumpkins on the mat")
"""
from __future__ import annotations

import dataclasses
import json
import re
from typing import Any

from .base import OPS, Program, ProgramError
from .parser import PromptError

SYSTEM = ("You translate a robot red-teaming engineer's description of an environment change into an edit "
          "program for an offline image editor. Answer with one JSON object {\"ops\": [...]} and nothing else. "
          "Each op is {\"op\": NAME, field: value, ...} using only these ops and fields (defaults may be "
          "omitted; colours are names like \"red\" or \"pale grey\", or #rrggbb):\n")


def op_schema() -> dict[str, Any]:
    """{op name: {"doc": first docstring paragraph, "fields": {name: default}}} of the registered ops."""
    out = {}
    for name in OPS.names():
        cls = OPS.get(name)
        doc = " ".join((cls.__doc__ or "").split("\n\n")[0].split())
        fields = {f.name: (f.default if f.default is not dataclasses.MISSING else None)
                  for f in dataclasses.fields(cls)}
        out[name] = {"doc": doc, "fields": {k: (list(v) if isinstance(v, tuple) else v) for k, v in fields.items()}}
    return out


def parse_reply(text: str) -> Program:
    """The program in a model's reply (a JSON object, possibly in a ```json fence), validated."""
    from ..schema import MAX_TEXT_BYTES
    if len(text) > MAX_TEXT_BYTES:  # before any regex or JSON parse of it
        raise PromptError(f"the translator's reply is {len(text)} characters; at most {MAX_TEXT_BYTES} are read")
    fenced = re.search(r"```(?:json)?\s*(.*?)```", text, re.S)
    body = fenced.group(1) if fenced else text
    start, end = body.find("{"), body.rfind("}")
    if start < 0 or end <= start:
        raise PromptError(f"the translator's reply holds no JSON object: {' '.join(text.split())[:120]!r}")
    try:
        obj = json.loads(body[start:end + 1])
    except (ValueError, RecursionError) as exc:
        raise PromptError(f"the translator's reply is not valid JSON ({str(exc)[:200] or 'nested too deep'})") from None
    ops = obj.get("ops") if isinstance(obj, dict) else None
    try:
        return Program.from_json(ops)
    except ProgramError as exc:
        raise PromptError(f"the translator's program is not valid: {exc}") from None


class LLMTranslator:
    """A chat-completions model as a prompt -> program translator (``[api]`` extra)."""

    name = "openai-compatible"

    def __init__(self, model: str = "gpt-4o-mini", base_url: str = "https://api.openai.com/v1",
                 api_key_env: str | None = None, timeout: float = 60.0, max_retries: int = 2,
                 temperature: float = 0.0) -> None:
        from ..editors.remote import RemoteClient, api_key, origin
        self.model, self.base_url = model, base_url.rstrip("/")
        openai_host = origin(self.base_url)[:2] == ("https", "api.openai.com")
        self.api_key_env = api_key_env or ("OPENAI_API_KEY" if openai_host else None)
        self.temperature = float(temperature)  # 0: the same program for the same prompt
        key = api_key(self.api_key_env, f"translator {self.name}", required=openai_host) if self.api_key_env else None
        headers = {"Authorization": f"Bearer {key.value}"} if key else {}
        self._client = RemoteClient(self.base_url, headers, timeout=timeout, max_retries=max_retries,
                                    backend=f"translator {self.name}", secrets=(key,))

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "model": self.model, "base_url": self.base_url, "temperature": self.temperature}

    def translate(self, text: str) -> Program:
        if not isinstance(text, str) or not text.strip():
            raise PromptError("empty prompt: describe a change")
        from ..schema import MAX_TEXT
        if len(text) > MAX_TEXT:  # it goes to a paid API: a pasted file is a mistake
            raise PromptError(f"the prompt is {len(text)} characters; at most {MAX_TEXT}")
        body = {"model": self.model, "temperature": self.temperature,
                "messages": [{"role": "system", "content": SYSTEM + json.dumps(op_schema(), indent=None)},
                             {"role": "user", "content": " ".join(text.split())}]}
        reply = self._client.post("chat/completions", json_body=body)
        try:
            message = reply["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise PromptError(f"translator {self.name}: reply has no choices[0].message.content") from None
        if isinstance(message, list):
            message = "".join(p.get("text", "") for p in message if isinstance(p, dict))
        return parse_reply(str(message or ""))

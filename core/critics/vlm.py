"""Appendix B's VLM critic prompt, a robust parser of the answer, and the base class of VLM critics.

The prompt interleaves text and images exactly as appendix B words it ("Here is the original image
I have: <original>. Do any of Image 0: <img>, Image 1: <img>, ... accurately reflect an edited
version of the original image with the instruction "<short instruction>"? Give your reasoning and
then answer with a True or False. If True, provide the index (0,1,...) of the best image."), plus an
optional one-line format hint (``format_hint``) that makes small models' answers easier to read.

:func:`parse_verdict` reads, in order: a JSON object (``{"accepted"/"answer", "best"/"index"}``),
an ``Answer: True, index 2`` line, or the last standalone True/False with the first in-range index
after it (or a "best ... image N" phrase). Anything else is malformed: the critic returns
``Decision(False, None, why, "critic-failure")`` (counted by the pipeline), never raises.
"""
from __future__ import annotations

import json
import re
from abc import abstractmethod
from typing import Any, Sequence

import numpy as np

from .base import Critic, Decision

FORMAT_HINT = ("Finish with one final line of the form 'Answer: True, index <i>' or 'Answer: False'.")

Part = tuple[str, Any]  # ("text", str) | ("image", (H, W, 3) uint8)


class MalformedAnswer(ValueError):
    """The VLM's text has no readable True/False verdict (or no valid index for True)."""


def build_prompt(original: np.ndarray, candidates: Sequence[np.ndarray], instruction: str,
                 format_hint: bool = True) -> list[Part]:
    """Appendix B's prompt as interleaved parts."""
    n = len(candidates)
    parts: list[Part] = [("text", "Here is the original image I have: "), ("image", original),
                         ("text", ". Do any of ")]
    for i, cand in enumerate(candidates):
        sep = "" if i == 0 else (", or " if i == n - 1 else ", ")
        parts += [("text", f"{sep}Image {i}: "), ("image", cand)]
    indices = ",".join(str(i) for i in range(n))
    tail = (f" accurately reflect an edited version of the original image with the instruction \"{instruction}\"? "
            f"Give your reasoning and then answer with a True or False. If True, provide the index ({indices}) "
            "of the best image.")
    if format_hint:
        tail += " " + FORMAT_HINT
    parts.append(("text", tail))
    return _merge_text(parts)


def prompt_text(parts: Sequence[Part], image_token: str = "<image>") -> str:
    """The parts as one string with ``image_token`` where each image goes (for logs and local VLMs)."""
    return "".join(p if kind == "text" else image_token for kind, p in parts)


def _merge_text(parts: list[Part]) -> list[Part]:
    out: list[Part] = []
    for kind, p in parts:
        if kind == "text" and out and out[-1][0] == "text":
            out[-1] = ("text", out[-1][1] + p)
        else:
            out.append((kind, p))
    return out


_ANSWER = re.compile(r"answer\s*(?:is)?\s*[:\-=]?\s*[*_`\"']*\s*(true|false)\b(.{0,60})", re.I | re.S)
_VERDICT = re.compile(r"\b(True|False)\b")
_VERDICT_ANY = re.compile(r"\b(true|false|yes|no)\b", re.I)
_INDEX = re.compile(r"(?:image|index|idx|#|best|number)?\s*[:#(\[]?\s*(\d+)", re.I)
_BEST = re.compile(r"best\s+(?:image|option|candidate|edit|one)?\s*(?:is|would be|:)?\s*(?:image|index)?\s*#?\s*(\d+)", re.I)


def parse_verdict(text: str, n: int) -> tuple[bool, int | None]:
    """VLM answer text -> (accepted, best index or None); MalformedAnswer when unreadable."""
    if not isinstance(text, str) or not text.strip():
        raise MalformedAnswer("empty answer")
    got = _from_json(text, n)
    if got is not None:
        return got
    matches = list(_ANSWER.finditer(text))
    if matches:
        m = matches[-1]
        verdict, after = m.group(1).lower() == "true", m.group(2)
    else:
        found = list(_VERDICT.finditer(text)) or list(_VERDICT_ANY.finditer(text))
        if not found:
            raise MalformedAnswer("no True/False verdict in the answer")
        m = found[-1]
        verdict = m.group(1).lower() in ("true", "yes")
        after = text[m.end(): m.end() + 80]
    if not verdict:
        return False, None
    for im in _INDEX.finditer(after):
        idx = int(im.group(1))
        if 0 <= idx < n:
            return True, idx
        raise MalformedAnswer(f"index {idx} is out of range 0..{n - 1}")
    best = list(_BEST.finditer(text))
    if best:
        idx = int(best[-1].group(1))
        if 0 <= idx < n:
            return True, idx
        raise MalformedAnswer(f"index {idx} is out of range 0..{n - 1}")
    if n == 1:
        return True, 0
    raise MalformedAnswer("True without the index of the best image")


def _from_json(text: str, n: int) -> tuple[bool, int | None] | None:
    for m in re.finditer(r"\{[^{}]*\}", text):
        try:
            obj = json.loads(m.group(0))
        except json.JSONDecodeError:
            continue
        if not isinstance(obj, dict):
            continue
        verdict = next((obj[k] for k in ("accepted", "answer", "verdict", "result") if k in obj), None)
        if isinstance(verdict, str):
            verdict = {"true": True, "false": False}.get(verdict.strip().lower())
        if not isinstance(verdict, bool):
            continue
        if not verdict:
            return False, None
        idx = next((obj[k] for k in ("best", "index", "best_index", "image") if k in obj), None)
        if isinstance(idx, int) and not isinstance(idx, bool) and 0 <= idx < n:
            return True, idx
        raise MalformedAnswer(f"JSON verdict True with index {idx!r} not in 0..{n - 1}")
    return None


class VLMCritic(Critic):
    """Ask a VLM appendix B's question; subclasses implement :meth:`ask` (parts -> answer text).

    ``ask`` may raise ``RemoteError`` (transient -> critic-failure; a refused request -> raised).
    """

    name = "vlm"
    format_hint: bool = True

    @abstractmethod
    def ask(self, parts: list[Part]) -> str:
        """Send the interleaved prompt, return the model's text."""

    def judge(self, original: np.ndarray, candidates: Sequence[np.ndarray], instruction: str,
              context: dict[str, Any] | None = None) -> Decision:
        from ..editors.remote import RemoteError
        if not candidates:
            return Decision(False, None, f"{self.name}: no candidates to judge")
        parts = build_prompt(original, candidates, instruction, self.format_hint)
        try:
            answer = self.ask(parts)
        except RemoteError as exc:
            if not exc.transient:
                raise
            return Decision(False, None, f"{self.name}: request failed: {exc}", "critic-failure")
        try:
            accepted, best = parse_verdict(answer, len(candidates))
        except MalformedAnswer as exc:
            return Decision(False, None, f"{self.name}: malformed answer ({exc}): {_clip(answer)}", "critic-failure")
        return Decision(accepted, best, answer.strip(), "critic")


def _clip(text: Any, limit: int = 500) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit] + " ..."

"""Cache keys: the identity of a stage's inputs, as the sha256 of their canonical JSON.

Every record of the run store carries ``cache_key(**parts)`` of what produced it (image hashes,
prompt, backend ``config()``, n, seed, ...), so a stage looks its key up before computing and an
unchanged run recomputes nothing. ``canonical_json`` is also how the store writes its JSON columns:
equal inputs give equal text.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` for the values stage inputs hold: paths, numpy scalars and arrays,
    sets (sorted), and objects with a ``to_json()``. Anything else is a TypeError."""
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if hasattr(obj, "to_json"):
        return obj.to_json()
    raise TypeError(f"cache_key: cannot hash a {type(obj).__name__}")


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal inputs give equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=json_default, ensure_ascii=True)


def cache_key(**parts: Any) -> str:
    """sha256 (hex) of the canonical JSON of ``parts``: the identity of a stage's inputs."""
    return hashlib.sha256(canonical_json(parts).encode()).hexdigest()


def canonical_object(encoded: Mapping[str, str]) -> str:
    """The canonical JSON of a dict whose values are canonical JSON already: the same text as
    ``canonical_json`` of the decoded dict, so keys that share parts encode those parts once."""
    return "{" + ",".join(_key_json(k) + ":" + encoded[k] for k in sorted(encoded)) + "}"


_KEYS: dict[str, str] = {}


def _key_json(key: str) -> str:
    """A dict key as canonical JSON writes it (the few names stage inputs use, encoded once)."""
    if key not in _KEYS:
        _KEYS[key] = json.dumps(key, ensure_ascii=True)
    return _KEYS[key]


def cache_key_encoded(encoded: Mapping[str, str]) -> str:
    """``cache_key(**parts)`` from parts already in canonical JSON (``canonical_object``)."""
    return hashlib.sha256(canonical_object(encoded).encode()).hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()

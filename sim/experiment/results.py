"""Step results on disk: JSON files that carry the hash of their inputs (what makes a step resumable).

A step writes ``{"inputs_key": KEY, "inputs": {...}, "result": {...}}`` atomically. On a rerun the
step is skipped when the file exists and ``KEY`` equals the hash of the current inputs; any
change (a config field, a checkpoint's weights, an observation set, an upstream result) reruns it.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

from roboart.core.cachekeys import cache_key


def file_digest(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def policy_digest(path: str | os.PathLike) -> str:
    """Identity of a checkpoint directory: its config and weights."""
    root = Path(path)
    return cache_key(config=file_digest(root / "config.json"), weights=file_digest(root / "model.safetensors"))


def observations_digest(path: str | os.PathLike) -> str:
    """Identity of an ObservationSet: its manifest and index (image paths are named by id)."""
    root = Path(path)
    return cache_key(manifest=file_digest(root / "manifest.json"), index=file_digest(root / "observations.jsonl"))


def _finite(obj: Any) -> Any:
    """JSON without NaN/inf: non-finite floats become None (strict JSON readers reject them)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", None) == 0:
        return _finite(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | os.PathLike, data: Any) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_finite(data), indent=1, allow_nan=False))
    os.replace(tmp, path)
    return path


def command_line(module: str, argv: list[str] | None) -> str:
    """The command a module's ``main(argv)`` was run with, as a user would type it (for result files)."""
    import sys

    return f"python -m {module} " + " ".join(argv if argv is not None else sys.argv[1:])


def read_json(path: str | os.PathLike) -> Any:
    return json.loads(Path(path).read_text())


def load_step(path: str | os.PathLike, inputs: dict[str, Any]) -> dict[str, Any] | None:
    """The stored result if ``path`` holds one for exactly these inputs, else None."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        doc = read_json(path)
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(doc, dict) or doc.get("inputs_key") != cache_key(**inputs):
        return None
    return doc.get("result")


def save_step(path: str | os.PathLike, inputs: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    write_json(path, {"inputs_key": cache_key(**inputs), "inputs": inputs, "result": result})
    return result

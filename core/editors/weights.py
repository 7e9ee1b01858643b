"""Local weights directories: a clear error when missing, and a cheap fingerprint for cache keys."""
from __future__ import annotations

import hashlib
from pathlib import Path

from ..registry import BackendError


def weights_dir(path: str | Path | None, backend: str, example: str) -> Path:
    """``path`` as an existing directory, or BackendError saying what to pass (nothing is downloaded)."""
    if path is None:
        raise BackendError(f"{backend}: pass weights=DIR, a local model folder (e.g. {example}); nothing is downloaded")
    p = Path(path).expanduser()
    if not p.is_dir():
        raise BackendError(f"{backend}: weights directory {str(p)!r} not found "
                           "(download the model once and pass its local folder; nothing is fetched at run time)")
    return p


def fingerprint(path: Path) -> str:
    """Hash of every file's relative path and size under ``path``: changes when the weights do."""
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        if p.is_file():
            h.update(f"{p.relative_to(path)}:{p.stat().st_size}\n".encode())
    return h.hexdigest()[:16]

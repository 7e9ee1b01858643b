"""A fake Hugging Face hub cache, laid out as huggingface_hub writes it (no network involved)::

    CACHE/models--ORG--NAME/blobs/<sha256>               the files' bytes, content-addressed
    CACHE/models--ORG--NAME/snapshots/<commit>/<path>    relative symlinks to the blobs
    CACHE/models--ORG--NAME/refs/main                    the commit hash "main" points to
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path


def put(cache: Path, repo_id: str, folder: Path, commit: str, ref: str | None = "main") -> Path:
    """Copy ``folder`` into ``cache`` as snapshot ``commit`` of model ``repo_id``; returns the snapshot."""
    assert len(commit) == 40 and all(c in "0123456789abcdef" for c in commit), "a commit hash is 40 hex digits"
    repo = Path(cache) / ("models--" + repo_id.replace("/", "--"))
    snapshot = repo / "snapshots" / commit
    for src in sorted(Path(folder).rglob("*")):
        if not src.is_file():
            continue
        data = src.read_bytes()
        blob = repo / "blobs" / hashlib.sha256(data).hexdigest()
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes(data)
        link = snapshot / src.relative_to(folder)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(blob, link.parent))
    if ref:
        (repo / "refs").mkdir(parents=True, exist_ok=True)
        (repo / "refs" / ref).write_text(commit)
    return snapshot

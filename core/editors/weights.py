"""Weights named by a local folder or a Hugging Face hub id, offline: a clear error when missing,
and a fingerprint for cache keys.

A hub id (``org/name``, with an optional ``revision``: a branch, tag or commit) is looked up in
the local Hugging Face cache only (``huggingface_hub.snapshot_download(..., local_files_only=True)``;
the cache is ``$HF_HUB_CACHE``, else ``$HF_HOME/hub``, else huggingface_hub's default
``~/.cache/huggingface/hub``), never downloaded. A local folder that exists wins over a hub id
of the same spelling. Fingerprints: a hub snapshot by its id and cached commit hash (the cache is
content-addressed), a local folder by its files' contents (``fingerprint``).
"""
from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..registry import BackendError, require_package

HUB_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*/[A-Za-z0-9][A-Za-z0-9_.\-]*$")  # "org/name"


@dataclass(frozen=True)
class Weights:
    """Where a model's files are: ``path`` (a folder to load from), ``name`` (the folder, or the
    hub id as the user wrote it) and ``revision`` (the cached commit hash; None for a folder)."""

    path: Path
    name: str
    revision: str | None = None

    def fingerprint(self) -> str:
        """The hub id and commit of a cached snapshot, else the folder's contents (16 hex)."""
        if self.revision is not None:
            return hashlib.sha256(f"hub:{self.name}@{self.revision}".encode()).hexdigest()[:16]
        return fingerprint(self.path)


def looks_like_hub_id(value: str) -> bool:
    """``org/name``: exactly one slash, no leading ``/``, ``.`` or ``~`` (so not a relative path like ``./m``)."""
    return bool(HUB_ID.match(value)) and not value.startswith((".", "~"))


def hub_cache_dir() -> str | None:
    """The Hugging Face cache to look in, read at call time: ``$HF_HUB_CACHE``, else ``$HF_HOME/hub``,
    else None (huggingface_hub's own default)."""
    if os.environ.get("HF_HUB_CACHE"):
        return os.path.expanduser(os.environ["HF_HUB_CACHE"])
    if os.environ.get("HF_HOME"):
        return os.path.join(os.path.expanduser(os.environ["HF_HOME"]), "hub")
    return None


def resolve_weights(value: str | Path | None, backend: str, example: str, revision: str | None = None,
                    extra: str = "vlm") -> Weights:
    """A local folder, or a hub id found in the local Hugging Face cache; else one BackendError line
    saying how to get it (nothing is downloaded)."""
    if value is None:
        raise BackendError(f"{backend}: pass weights=DIR, a local model folder (e.g. {example}), or a hub id "
                           "already in the Hugging Face cache; nothing is downloaded")
    p = Path(value).expanduser()
    if p.is_dir():
        if revision is not None:
            raise BackendError(f"{backend}: field 'revision' is for a hub id; {str(p)!r} is a local folder")
        return Weights(p, str(p))
    text = str(value)
    if not looks_like_hub_id(text):
        raise BackendError(f"{backend}: weights directory {str(p)!r} not found "
                           "(download the model once and pass its local folder or hub id; nothing is fetched at run time)")
    hub = require_package("huggingface_hub", extra)
    cache = hub_cache_dir()
    try:
        snapshot = hub.snapshot_download(text, revision=revision, cache_dir=cache, local_files_only=True)
    except (OSError, ValueError) as exc:  # LocalEntryNotFoundError (an OSError), HFValidationError (a ValueError)
        at = f" at revision {revision!r}" if revision else ""
        where = cache or "huggingface_hub's default cache, ~/.cache/huggingface/hub"
        raise BackendError(f"{backend}: weights {text!r}{at} are neither a local folder nor in the Hugging Face "
                           f"cache ({where}; {type(exc).__name__}); on a machine with network run  hf download "
                           f"{text}{' --revision ' + revision if revision else ''}  (older huggingface_hub: "
                           f"huggingface-cli download {text}) and copy the cache here or set HF_HUB_CACHE; "
                           "nothing is downloaded at run time") from None
    path = Path(snapshot)
    return Weights(path, text, path.name)  # snapshots/<commit hash>


def weights_dir(path: str | Path | None, backend: str, example: str) -> Path:
    """``path`` as an existing directory (or a cached hub snapshot), or BackendError saying what to pass."""
    return resolve_weights(path, backend, example).path


def fingerprint(path: Path) -> str:
    """Hash of every file's relative path, size and content under ``path``: changes when the weights do.

    A fine-tuned model of the same architecture has the same file sizes, so the bytes are hashed
    (see ``file_digest``: a large checkpoint is read once per machine, not once per run).
    """
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        if p.is_file():
            h.update(f"{p.relative_to(path)}:{p.stat().st_size}:{file_digest(p)}\n".encode())
    return h.hexdigest()[:16]


def hash_cache_dir() -> Path:
    """Where ``file_digest`` keeps the content hashes it computed (one small file each):
    ``$ROBOART_HASH_CACHE``, else ``~/.cache/roboart/file-hashes``."""
    return Path(os.environ.get("ROBOART_HASH_CACHE") or Path.home() / ".cache" / "roboart" / "file-hashes")


def file_digest(path: Path, chunk: int = 1 << 23) -> str:
    """sha256 of a file's bytes, read in chunks and cached by (resolved path, size, mtime, ctime).

    A rewritten file gets a new mtime or ctime and is hashed again; a cache that cannot be written
    (read-only home) only costs the re-read.
    """
    real = path.resolve()
    st = real.stat()
    key = hashlib.sha256(f"{real}\0{st.st_size}\0{st.st_mtime_ns}\0{st.st_ctime_ns}".encode()).hexdigest()
    cached = hash_cache_dir() / key
    try:
        digest = cached.read_text().strip()
        if len(digest) == 64:
            return digest
    except OSError:
        pass
    h = hashlib.sha256()
    with open(real, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    digest = h.hexdigest()
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_name(f"{key}.{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, cached)
    except OSError:
        pass
    return digest

"""The blob store ``RUN/blobs/ab/cdef....png``: images content-addressed by the sha256 of their PNG bytes.

The first two hex digits of the hash name a folder, the rest the file. A blob is written under a
temporary name and renamed into place (:func:`atomic_write`), so a reader sees a whole file or
none, and a record refers to a blob only once the blob is there. Writing the same image twice
writes one file. ``load_image`` checks the hash: a damaged or missing blob is a RunStoreError.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .cachekeys import sha256_bytes
from .png import ImageDecodeError, decode_image, encode_png
from .rundb import RunStoreError


def atomic_write(path: Path, data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` so that readers see the whole file or none (tmp + rename; fsync optional)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{os.getpid()}-", dir=path.parent)  # the pid: see RunStore's cleanup
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600; run files are meant to be shared like any output
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


class BlobStore:
    """The image blobs of a run; part of :class:`roboart.core.runstore.RunStore`, which sets
    ``blob_dir`` and ``durable`` (fsync each blob before the row that names it)."""

    blob_dir: Path
    durable: bool

    def blob_path(self, blob_hash: str) -> Path:
        return self.blob_dir / blob_hash[:2] / f"{blob_hash[2:]}.png"

    def put_png_bytes(self, data: bytes) -> str:
        """Store PNG bytes content-addressed; returns their sha256. Idempotent."""
        h = sha256_bytes(data)
        path = self.blob_path(h)
        if not path.is_file() or path.stat().st_size != len(data):
            atomic_write(path, data, fsync=self.durable)
        return h

    def put_image(self, img: np.ndarray) -> str:
        """Store an (H, W, 3) uint8 image as a PNG blob; returns its hash."""
        return self.put_png_bytes(encode_png(img))

    def has_blob(self, blob_hash: str) -> bool:
        return self.blob_path(blob_hash).is_file()

    def load_image(self, blob_hash: str) -> np.ndarray:
        path = self.blob_path(blob_hash)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise RunStoreError(f"{path}: image blob {blob_hash} is missing") from None
        if sha256_bytes(data) != blob_hash:
            raise RunStoreError(f"{path}: image blob {blob_hash} is damaged (hash mismatch)")
        try:
            return decode_image(data)
        except ImageDecodeError as exc:
            raise RunStoreError(f"{path}: corrupt image blob ({exc})") from None

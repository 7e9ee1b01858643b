"""The audit recording's JPEG images: a thumbnail of one blob, or an edit's candidates side by side.

Candidates are logged as JPEG thumbnails (12 factors x 100 observations x 2 cameras x 4 candidates
are ~10k images): at most ``THUMB_SIDE`` pixels a side, cached by blob hash in RUN/audit-cache/ so
that re-writing the recording re-encodes nothing. Making them is most of a first recording (PNG
decode, resize, JPEG encode: 11 of 19 s on the sample), so ``prepare`` makes the ones a recording
of the run will show on worker processes first (``make_job`` is what a worker runs); the
recording then reads them from the cache, and makes any it still lacks itself.
"""
from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any, Iterable

from .blobstore import BlobStore

THUMB_SIDE = 128
THUMB_QUALITY = 85
CHOSEN_SIDE = 1024  # the kept candidate in an edit's timeline: full size (small images), JPEG


def cache_path(store: Any, key: str) -> Path:
    return store.root / "audit-cache" / f"{key}.jpg"


def thumb_key(blob: str, side: int = THUMB_SIDE) -> str:
    return f"{blob}-{side}"


def strip_key(blobs: Iterable[str], side: int = THUMB_SIDE) -> str:
    return f"strip-{hashlib.sha256(','.join(blobs).encode()).hexdigest()[:32]}-{side}"


def _ensure(store: Any, key: str, make: Any) -> Path | None:
    """RUN/audit-cache/<key>.jpg, made by ``make()`` (-> a PIL image) if missing; None if it fails."""
    cache = cache_path(store, key)
    if not cache.is_file():
        try:
            im = make()
        except Exception:
            return None
        buf = io.BytesIO()
        im.save(buf, format="JPEG", quality=THUMB_QUALITY)
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_name(f".{cache.name}.{os.getpid()}")
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, cache)
    return cache


def _encoded(path: Path | None) -> Any | None:
    import rerun as rr

    return None if path is None else rr.EncodedImage(contents=path.read_bytes(), media_type="image/jpeg")


def _small(store: Any, blob: str, side: int) -> Any:
    from PIL import Image

    im = Image.fromarray(store.load_image(blob))
    if max(im.size) > side:
        im.thumbnail((side, side))
    return im


def _make_thumb(store: Any, blob: str, side: int) -> Path | None:
    return _ensure(store, thumb_key(blob, side), lambda: _small(store, blob, side))


def _make_strip(store: Any, blobs: list[str], side: int) -> Path | None:
    return _ensure(store, strip_key(blobs, side), lambda: _canvas([_small(store, b, side) for b in blobs]))


def _canvas(ims: list[Any]) -> Any:
    """PIL images side by side, 2 px white gaps."""
    from PIL import Image

    h = max(im.size[1] for im in ims)
    canvas = Image.new("RGB", (sum(im.size[0] for im in ims) + 2 * (len(ims) - 1), h), (255, 255, 255))
    x = 0
    for im in ims:
        canvas.paste(im, (x, 0))
        x += im.size[0] + 2
    return canvas


def thumb(store: Any, blob: str | None, side: int = THUMB_SIDE) -> Any | None:
    """An EncodedImage (JPEG) of one blob, at most ``side`` pixels a side."""
    return None if not blob else _encoded(_make_thumb(store, blob, side))


def strip(store: Any, blobs: list[str], side: int = THUMB_SIDE) -> Any | None:
    """All candidates of one edit side by side (index order, 2 px gaps), as one EncodedImage (JPEG)."""
    return None if not blobs else _encoded(_make_strip(store, blobs, side))


# --- made ahead, on worker processes ---------------------------------------------------------
def jobs(store: Any, candidates: str = "all") -> list[tuple[str, str, tuple[str, ...], int]]:
    """The images a run recording of ``store`` shows that are not in the cache yet: (root, "thumb" |
    "strip", blobs, side), from the run's edited cells as the recording picks them (its strip of
    every edit, the kept candidate at full size and as a thumbnail)."""
    root, out = str(store.root), []
    for cell in store.review_cells().values():
        blobs = list(cell["blobs"])
        if candidates == "all" and blobs and not cache_path(store, strip_key(blobs)).is_file():
            out.append((root, "strip", tuple(blobs), THUMB_SIDE))
        o = cell["override"]
        eff = ((bool(o["accepted"]), o["best"]) if o is not None else
               None if cell["critic"] is None else (bool(cell["critic"].accepted), cell["critic"].best))
        if eff is not None and eff[0] and eff[1] is not None and 0 <= eff[1] < len(blobs):
            for side in (CHOSEN_SIDE, THUMB_SIDE):
                if not cache_path(store, thumb_key(blobs[eff[1]], side)).is_file():
                    out.append((root, "thumb", (blobs[eff[1]],), side))
    return out


def make_for_edit(root: str, blobs: list[str], images: list[Any], chosen: int | None) -> None:
    """On the worker that made an edit, from its candidates' pixels (no PNG read back and decoded):
    the images a recording shows of it, which ``jobs`` would queue otherwise (its strip, and the
    chosen candidate at full size and as a thumbnail). The same JPEG bytes: a blob decodes to the
    array it was encoded from."""
    from PIL import Image

    store = _Blobs(root)
    pixels = dict(zip(blobs, images))

    def small(blob: str, side: int) -> Any:
        im = Image.fromarray(pixels[blob])
        if max(im.size) > side:
            im.thumbnail((side, side))
        return im

    _ensure(store, strip_key(blobs), lambda: _canvas([small(b, THUMB_SIDE) for b in blobs]))
    if chosen is not None and 0 <= chosen < len(blobs):
        for side in (CHOSEN_SIDE, THUMB_SIDE):
            _ensure(store, thumb_key(blobs[chosen], side), lambda side=side: small(blobs[chosen], side))


class _Blobs(BlobStore):
    """A run's blobs, as a worker reads them (no database)."""

    def __init__(self, root: str) -> None:
        self.root = Path(root)
        self.blob_dir, self.durable = self.root / "blobs", False


def make_job(job: tuple[str, str, tuple[str, ...], int]) -> bool:
    """Make one image of ``jobs`` in the cache (False: it could not be made)."""
    root, kind, blobs, side = job
    store = _Blobs(root)
    made = _make_strip(store, list(blobs), side) if kind == "strip" else _make_thumb(store, blobs[0], side)
    return made is not None


def make_jobs(chunk: list[tuple[str, str, tuple[str, ...], int]]) -> int:
    """A worker's call: a chunk of ``jobs`` (one image is a millisecond: one call each would be
    mostly the round trip); returns how many were made."""
    return sum(make_job(job) for job in chunk)


CHUNK = 50


def prepare(store: Any, executor: Any, candidates: str = "all") -> int:
    """Make the recording's missing images on ``executor`` (a ProcessExecutor: ``map_unordered``);
    returns how many were made. One that fails is left to the recording, which makes it itself."""
    todo = jobs(store, candidates)
    if not todo or executor is None:
        return 0
    chunks = [todo[i:i + CHUNK] for i in range(0, len(todo), CHUNK)]
    return sum(outcome.value for _, outcome in executor.map_unordered(make_jobs, chunks) if outcome.ok)

"""The PNG codec: the one place an image array becomes PNG bytes and image bytes become an array.

Images are (H, W, 3) uint8 RGB arrays everywhere in the project: observation sets, the run store's
blobs, edit candidates, what remote backends are sent and reply. ``encode_png`` is lossless and
deterministic (equal arrays give equal bytes, hence equal content hashes). ``decode_image`` reads
any format Pillow knows (a remote reply may be JPEG or WebP) from bytes, a path or an open file.

Decoding errors are one :class:`ImageDecodeError` carrying the decoder's own message; each caller
says what the image was (a blob, an observation, a reply). A missing file stays FileNotFoundError.
"""
from __future__ import annotations

import io
import os
from typing import IO

import numpy as np
from PIL import Image

from .errors import RoboartError

STORE_LEVEL = 1  # zlib level of what the project writes: fast (every edit candidate is stored)
WIRE_LEVEL = 6  # Pillow's default: smaller uploads to remote backends


class ImageDecodeError(RoboartError, ValueError):
    """Bytes or a file that do not decode as an image. ``str()`` is the decoder's message,
    ``kind`` the type name of the decoder's exception."""

    def __init__(self, message: str, kind: str = "") -> None:
        super().__init__(message)
        self.kind = kind or type(self).__name__


class ImageModeError(ImageDecodeError):
    """An image of another mode than the one required (``decode_image(..., exact=True)``)."""


def encode_png(img: np.ndarray, compress_level: int = STORE_LEVEL) -> bytes:
    """Lossless, deterministic PNG bytes of an (H, W, 3) uint8 image."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img, dtype=np.uint8), mode="RGB").save(
        buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def decode_image(source: bytes | str | os.PathLike | IO[bytes], mode: str = "RGB", exact: bool = False,
                 size: tuple[int, int] | None = None) -> np.ndarray:
    """Decode an image fully into a uint8 array of ``mode`` ("RGB": (H, W, 3); "RGBA": (H, W, 4)).

    Another mode is converted, or refused with ImageModeError when ``exact``; ``size`` (w, h)
    resizes (bicubic) an image of another size. Truncated or corrupt data raise ImageDecodeError.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        source = io.BytesIO(source)
    try:
        with Image.open(source) as im:
            im.load()
            if im.mode != mode:
                if exact:
                    raise ImageModeError(f"expected an {mode} image, got mode {im.mode}")
                im = im.convert(mode)
            if size is not None and im.size != tuple(size):
                im = im.resize(tuple(size), Image.BICUBIC)
            return np.asarray(im, dtype=np.uint8).copy()
    except (FileNotFoundError, ImageDecodeError):
        raise
    except Exception as exc:  # Pillow raises many types for corrupt data
        raise ImageDecodeError(str(exc), type(exc).__name__) from None

"""Camera frames of a LeRobot dataset decoded to (H, W, 3) uint8 RGB: video features by timestamp
through PyAV (as LeRobot's ``pyav`` backend does: an episode's frame at ``timestamp`` is the video's
frame at from_timestamp + timestamp, within ``TOLERANCE_S``), image features from their parquet
{bytes, path} cell (PNG).

PyAV is imported on first use (the ``lerobot`` extra).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from ..registry import require_package
from .lerobot_meta import EXTRA, LeRobotError, check_regular, one_line, open_regular

TOLERANCE_S = 1e-4  # LeRobot's default tolerance between a frame's timestamp and the video's frame
SEEK_GAP_S = 5.0  # decode forward over a shorter gap to the next wanted frame, seek over a longer one
MAX_IMAGE_FILE_BYTES = 256 * 2**20  # an image feature's file larger than this is refused before it is read


class VideoCursor:
    """Frames of one MP4 by timestamp: decodes forward, seeks back or over a long gap."""

    def __init__(self, path: Path, key: str) -> None:
        av = require_package("av", EXTRA, "av")
        self.path, self.key = path, key
        if not path.exists():
            raise LeRobotError(f"{path}: video file is missing (feature {key!r})")
        check_regular(path, f"the video (feature {key!r})")  # a FIFO would block PyAV
        try:  # PyAV raises FFmpegError, and UnicodeDecodeError, ValueError, ... on hostile metadata
            self.container = av.open(str(path))
            self.stream = self.container.streams.video[0]
        except Exception as exc:
            raise LeRobotError(f"{path}: not a readable video (feature {key!r}: {one_line(exc)})") from None
        self._frames: Iterator | None = None
        self._cur = None  # the decoded frame not yet passed

    def close(self) -> None:
        self.container.close()

    def _seek(self, t: float) -> None:
        try:
            self.container.seek(max(0, int((t - TOLERANCE_S) / self.stream.time_base)), stream=self.stream,
                                backward=True, any_frame=False)
            self._frames, self._cur = self.container.decode(self.stream), None
        except Exception as exc:
            raise LeRobotError(f"{self.path}: corrupt video (feature {self.key!r}: {one_line(exc)})") from None
        self._next()

    def _next(self) -> None:
        try:
            self._cur = next(self._frames)
        except StopIteration:
            self._cur = None
        except Exception as exc:  # FFmpegError, and whatever else a hostile stream makes PyAV raise
            raise LeRobotError(f"{self.path}: corrupt video (feature {self.key!r}: {one_line(exc)})") from None
        if self._cur is not None and self._cur.time is None:
            raise LeRobotError(f"{self.path}: corrupt video (feature {self.key!r}: a frame without a time)")

    def frame_at(self, t: float, where: str) -> np.ndarray:
        """The RGB frame at ``t`` seconds (within TOLERANCE_S, as LeRobot requires)."""
        cur = self._cur
        if self._frames is None or cur is None or cur.time > t + TOLERANCE_S or t - cur.time > SEEK_GAP_S:
            self._seek(t)
            if self._cur is not None and self._cur.time > t + TOLERANCE_S:
                self._seek(0.0)  # the seek landed past t: decode from the start
        while self._cur is not None and self._cur.time < t - TOLERANCE_S:
            self._next()
        if self._cur is None or abs(self._cur.time - t) > TOLERANCE_S:
            near = "the video ends before it" if self._cur is None else f"the next frame is at {self._cur.time:.4f} s"
            raise LeRobotError(f"{self.path}: no frame at {t:.4f} s for {where} (feature {self.key!r}; {near})")
        try:
            return self._cur.to_ndarray(format="rgb24")
        except Exception as exc:
            raise LeRobotError(f"{self.path}: corrupt video (feature {self.key!r}: {one_line(exc)})") from None


def png_rgb(value: Mapping[str, Any] | None, dataset, path: Path, key: str, where: str) -> np.ndarray:
    """An image feature's {bytes, path} cell as an (H, W, 3) uint8 array. A ``path`` is a file of
    ``dataset`` (a LeRobotDataset): relative, inside its folder, a regular file."""
    from ..png import ImageDecodeError, decode_image

    if value is not None and not isinstance(value, Mapping):
        raise LeRobotError(f"{path}: column {key!r} holds {type(value).__name__}, not an image cell {{bytes, path}} "
                           f"for {where}")
    data = (value or {}).get("bytes")
    if data is not None and not isinstance(data, (bytes, bytearray)):
        raise LeRobotError(f"{path}: column {key!r} holds {type(data).__name__} as image bytes for {where}")
    if data is None and (value or {}).get("path"):
        file = dataset.file(value["path"], f"the image file of {where}", f"{path}: column {key!r} 'path' ({where})")
        try:
            data = open_regular(file, "the image file", MAX_IMAGE_FILE_BYTES)
        except LeRobotError as exc:
            raise LeRobotError(f"{exc} ({path} column {key!r}, {where})") from None
    if data is None:
        raise LeRobotError(f"{path}: column {key!r} holds no image for {where}")
    try:
        return decode_image(data)
    except ImageDecodeError as exc:
        raise LeRobotError(f"{path}: column {key!r}: corrupt image for {where} ({one_line(exc)})") from None

"""Reading a file that came from outside without blocking on it: only a regular file is read.

A FIFO, a device or a folder where a file is expected is refused without a read (a read of a FIFO
blocks for ever); ``limit`` refuses a larger file before reading it, and reads at most one byte more
(a file that grows while read). Each refusal is a :class:`FileProblem` whose ``reason`` the caller
words in its own error type (``core/observations.py``, ``core/datasets/lerobot_meta.py``).
"""
from __future__ import annotations

import os
import stat
from pathlib import Path


class FileProblem(Exception):
    """Why a file was not read: ``reason`` is "missing", "unreadable" (``detail``: the OS's words),
    "not regular", "too large" (``size``: its size) or "grew" (more than ``limit`` bytes read)."""

    def __init__(self, reason: str, detail: str = "", size: int | None = None) -> None:
        super().__init__(reason)
        self.reason, self.detail, self.size = reason, detail, size


def _os_words(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def read_regular(path: str | os.PathLike, limit: int | None = None) -> bytes:
    """The bytes of the regular file at ``path`` (followed symlinks included), at most ``limit``."""
    try:
        fd = os.open(Path(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise FileProblem("missing") from None
    except OSError as exc:
        raise FileProblem("unreadable", _os_words(exc)) from None
    try:
        with os.fdopen(fd, "rb") as fh:  # closes fd, also when a check below refuses the file
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise FileProblem("not regular")
            if limit is not None and st.st_size > limit:
                raise FileProblem("too large", size=st.st_size)
            data = fh.read() if limit is None else fh.read(limit + 1)
    except OSError as exc:
        raise FileProblem("unreadable", _os_words(exc)) from None
    if limit is not None and len(data) > limit:
        raise FileProblem("grew")
    return data

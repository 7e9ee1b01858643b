"""The run lock ``RUN/run.lock``: one pipeline run (edit, critique, embed) per run directory at a time.

``hold(root, what)`` takes an exclusive ``fcntl.flock`` on the file and writes the holder's pid and
``what`` into it. A second process asking while it is held gets a RunStoreError at once, naming
the holder, instead of paying for the same edits twice (it does not wait: a run may take hours,
and silently waiting looks like a hang). The lock is re-entrant within a process; reading,
overrides and threshold changes need none. On Windows (no flock) the lock is advisory only.
"""
from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path
from typing import Callable, Iterator

from .rundb import RunStoreError

try:
    import fcntl
except ImportError:  # Windows: no flock; the run lock is then advisory only
    fcntl = None  # type: ignore[assignment]

# run directory -> [descriptor holding its flock, holders in this process]
_LOCKS: dict[str, list[int]] = {}
_LOCKS_GUARD = threading.Lock()


@contextlib.contextmanager
def hold(root: Path, what: str, on_first_hold: Callable[[], None] = lambda: None) -> Iterator[None]:
    """Hold ``root/run.lock`` for ``what``. ``on_first_hold`` runs when this process takes the flock
    (not on re-entry): no other writer is left then, so it may clean up after a killed run."""
    key = str(root)
    with _LOCKS_GUARD:
        held = _LOCKS.get(key)
        if held is None:
            held = _LOCKS[key] = [_acquire(root, what), 0]
            if fcntl is not None:  # no writer is left: every one held this lock
                on_first_hold()
        held[1] += 1
    try:
        yield
    finally:
        with _LOCKS_GUARD:
            held[1] -= 1
            if held[1] == 0:
                del _LOCKS[key]
                os.close(held[0])  # closing the descriptor releases the flock


def _acquire(root: Path, what: str) -> int:
    path = root / "run.lock"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise RunStoreError(f"{path}: cannot open the run lock ({exc.strerror or exc})") from None
    if fcntl is None:  # no flock on this platform: runs are not protected from each other
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
        os.close(fd)
        raise RunStoreError(f"{root}: the run is in use ({holder}); wait until it is done, "
                            f"or run into another --out") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()}: {what}".encode(), 0)
    return fd

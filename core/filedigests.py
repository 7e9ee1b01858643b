"""Digests of input files, remembered by their stat: a rerun does not read and hash unchanged files.

A run hashes every image of its three observation sets (the hashes enter every cache key); on the
sample that is 2,600 files read and hashed each run, a fifth of a cached rerun. The sha256 of each
file is kept in the run database beside its size, modification and change times (ns) and inode; a
later run takes the digest back only while all four are unchanged, as git's index does, and only
for a file last modified at least ``RACY_NS`` before it was hashed (a file written within the same
tick as its hash could change again without its stat changing: it is hashed anew).
"""
from __future__ import annotations

import os
import stat
import time
from typing import Iterable

from .rundb import RunDatabase

RACY_NS = 2_000_000_000  # 2 s: coarser than any file system's modification-time tick


def file_stat(path: str | os.PathLike) -> tuple[int, int, int, int] | None:
    """(size, mtime_ns, ctime_ns, inode) of a regular file, or None (missing, or not a regular file)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    return st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino


class FileDigests(RunDatabase):
    """The ``file_digests`` table of a run; part of :class:`roboart.core.runstore.RunStore`."""

    def known_digests(self) -> dict[str, tuple[tuple[int, int, int, int], str]]:
        """Every remembered file: its path -> (its stat when hashed, its digest), for files that were
        not racy when hashed (see the module docstring)."""
        out = {}
        for r in self._query("SELECT path, size, mtime_ns, ctime_ns, ino, hashed_ns, digest FROM file_digests"):
            if r["mtime_ns"] + RACY_NS < r["hashed_ns"]:
                out[r["path"]] = ((r["size"], r["mtime_ns"], r["ctime_ns"], r["ino"]), r["digest"])
        return out

    def remember_digests(self, files: Iterable[tuple[str, tuple[int, int, int, int], str]]) -> None:
        """Remember (path, stat before it was read, digest) of files just hashed."""
        hashed = time.time_ns()
        rows = [(p, *st, hashed, d) for p, st, d in files]
        if rows:
            with self.transaction() as con:
                con.executemany("INSERT OR REPLACE INTO file_digests VALUES (?, ?, ?, ?, ?, ?, ?)", rows)

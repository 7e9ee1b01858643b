"""Progress bars that respect ``--quiet`` (tqdm to stderr)."""
from __future__ import annotations

from typing import Iterable, TypeVar

T = TypeVar("T")


def progress(it: Iterable[T], desc: str, total: int | None = None, quiet: bool = False) -> Iterable[T]:
    if quiet:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, total=total, leave=False, dynamic_ncols=True)

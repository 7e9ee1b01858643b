"""Checks of one configuration value, shared by every validated config (run, realisation, experiment).

Each check returns the value or raises ``fail(why)``. ``fail`` is the caller's: it builds the
caller's own error naming the field (``config field 'scoring.k'``, ``factors.toml: [scene]: field
'mat_size'``, ``experiment config field 'truth.episodes'``); ``why`` says the same thing
everywhere, e.g. ``must be >= 1, got 0``. A bool is never a number here (TOML ``true`` is no 1).
"""
from __future__ import annotations

import math
from typing import Any, Callable

Fail = Callable[[str], Exception]  # why -> the caller's exception, which names the field


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_int(v: Any, fail: Fail, minimum: int | None = None) -> int:
    if not is_int(v):
        raise fail(f"must be an integer, got {v!r}")
    if minimum is not None and v < minimum:
        raise fail(f"must be >= {minimum}, got {v}")
    return v


def check_number(v: Any, fail: Fail, lo: float = -math.inf, hi: float = math.inf,
                 open_lo: bool = False, open_hi: bool = False) -> float:
    """A finite number in [lo, hi]; ``open_lo`` / ``open_hi`` exclude an end."""
    inside = is_number(v) and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
    if not inside:
        raise fail(f"must be a number in {'(' if open_lo else '['}{lo}, {hi}{')' if open_hi else ']'}, got {v!r}")
    return float(v)


def check_str(v: Any, fail: Fail, choices: tuple[str, ...] | None = None) -> str:
    """A non-empty string; one of ``choices`` when given."""
    if not isinstance(v, str) or not v:
        raise fail(f"must be a non-empty string, got {v!r}")
    if choices and v not in choices:
        raise fail(f"must be one of {', '.join(choices)}, got {v!r}")
    return v

"""Binary dilation, erosion and opening of an (H, W) bool mask by the 4-neighbour cross.

The same masks as ``scipy.ndimage.binary_dilation(mask, iterations=n)``, ``binary_erosion`` and
``binary_opening`` with their default structure (``border``: what lies outside the image, False
as their ``border_value=0``), made with shifted ORs / ANDs instead of scipy's generic loop: the
editor and the critic dilate masks for every candidate and every transform they try
(tests/core/test_critic_fastpaths.py compares them with scipy's).
"""
from __future__ import annotations

import numpy as np


def dilate(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """A pixel and its 4 neighbours: True where any of them is (``iterations`` times)."""
    if iterations < 1:
        raise ValueError(f"dilate: iterations must be >= 1, got {iterations}")
    m = np.asarray(mask, dtype=bool)
    for _ in range(iterations):
        out = m.copy()
        out[1:] |= m[:-1]
        out[:-1] |= m[1:]
        out[:, 1:] |= m[:, :-1]
        out[:, :-1] |= m[:, 1:]
        m = out
    return m


def erode(mask: np.ndarray, border: bool = False) -> np.ndarray:
    """True where a pixel and its 4 neighbours all are (a neighbour outside the image: ``border``)."""
    m = np.asarray(mask, dtype=bool)
    out = m.copy()
    out[1:] &= m[:-1]
    out[:-1] &= m[1:]
    out[:, 1:] &= m[:, :-1]
    out[:, :-1] &= m[:, 1:]
    if not border:
        out[[0, -1]] = False
        out[:, [0, -1]] = False
    return out


def opening(mask: np.ndarray) -> np.ndarray:
    """Erosion then dilation (``binary_opening(mask, iterations=1)``): specks under 2x2 pixels removed."""
    return dilate(erode(mask))

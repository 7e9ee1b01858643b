"""One step of binary dilation and erosion of an (H, W) bool mask by the 4-neighbour cross.

The same masks as ``scipy.ndimage.binary_dilation(mask, iterations=1)`` and
``binary_erosion(mask, iterations=1)`` (their default structure, ``border_value=0``: outside the
image counts as False), made with five shifted ORs / ANDs instead of scipy's generic loop: the
critic dilates a mask for every transform it tries (tests/core/test_critic_fastpaths.py compares
them with scipy's).
"""
from __future__ import annotations

import numpy as np


def dilate(mask: np.ndarray) -> np.ndarray:
    """A pixel and its 4 neighbours: True where any of them is."""
    m = np.asarray(mask, dtype=bool)
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    return out


def erode(mask: np.ndarray) -> np.ndarray:
    """True where a pixel and its 4 neighbours all are (the image's border rows and columns: False)."""
    m = np.asarray(mask, dtype=bool)
    out = np.zeros_like(m)
    if m.shape[0] < 3 or m.shape[1] < 3:
        return out
    out[1:-1, 1:-1] = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return out

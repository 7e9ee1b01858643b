"""Shared by the scorers (``core/scoring.py``, ``core/mahalanobis.py``): input validation and the
zero-copy blocks their matrix products run on, and the scorers' error type.

A float32, C-contiguous numpy array (an ``np.memmap`` included) is wrapped by ``torch.from_numpy``
without a copy; other dtypes or layouts are converted one block at a time (``_tensor``).
"""
from __future__ import annotations

import warnings
from typing import Iterator

import numpy as np

from .errors import RoboartError

# One distance block holds between 2**18 (1 MiB) and 2**22 (16 MiB) float32 values, and about
# 1/64 of the input embeddings in between: large enough for efficient matrix products (a single
# product for the paper's 1300 x 500 diffusion case), small against the data (peak memory stays
# near the embeddings' own size; see benchmarks/bench_scoring.py).
_BLOCK_MIN, _BLOCK_MAX = 1 << 18, 1 << 22
_Q_ROWS = 512  # queries per block when the nominal set must be split (MKL likes ~square blocks)
# When a block must be converted (not float32 / not C-contiguous), at most this many bytes per copy.
_COPY_BYTES = 64 << 20


# torch warns once when it wraps a read-only array (np.load(..., mmap_mode="r")); this module only
# reads through such tensors. A module-scoped filter, set once (and a local one in ``_tensor``).
warnings.filterwarnings("ignore", message=".*not writable.*", category=UserWarning,
                        module=r"roboart\.core\.(scoring|embedding_blocks|mahalanobis)")


class ScoringError(RoboartError):
    """Bad input to a scorer: k too large, zero-norm or non-finite rows, wrong dimension, not fitted."""


# --------------------------------------------------------------------------------------------
# helpers: validation and zero-copy blocks
# --------------------------------------------------------------------------------------------


def _rows_text(rows: np.ndarray, limit: int = 10) -> str:
    shown = ", ".join(str(int(r)) for r in rows[:limit])
    more = f", ... ({len(rows)} rows in all)" if len(rows) > limit else ""
    return f"[{shown}{more}]"


def _as_2d(X, what: str) -> np.ndarray:
    """A 2-D numeric numpy view of X (no copy for numpy arrays and memmaps)."""
    if not isinstance(X, np.ndarray):
        try:
            X = np.asarray(X)
        except Exception as exc:  # e.g. a ragged list
            raise ScoringError(f"{what}: cannot read as an array ({exc})") from None
    if X.ndim != 2:
        raise ScoringError(f"{what}: expected a 2-D array (rows, D), got shape {tuple(X.shape)}")
    if not (np.issubdtype(X.dtype, np.floating) or np.issubdtype(X.dtype, np.integer)):
        raise ScoringError(f"{what}: expected a numeric array, got dtype {X.dtype}")
    return X


def _block_rows(X: np.ndarray, budget: int | None, dtype=np.float32) -> int:
    """Rows per block of X: all of them when blocks are zero-copy views, else a byte budget."""
    if budget is not None:
        return max(1, int(budget))
    if X.dtype == dtype and X.flags.c_contiguous:
        return max(1, X.shape[0])
    return max(1, _COPY_BYTES // max(1, np.dtype(dtype).itemsize * X.shape[1]))


def _spans(n: int, size: int) -> Iterator[tuple[int, int]]:
    for start in range(0, n, size):
        yield start, min(n, start + size)


def _tensor(X: np.ndarray, start: int, stop: int, dtype=np.float32):
    """Rows start:stop of X as a torch tensor of dtype; a view when X already is (C-contiguous)."""
    import torch

    block = X[start:stop]
    if block.dtype != dtype or not block.flags.c_contiguous:
        block = np.ascontiguousarray(block, dtype=dtype)  # copies this block only
    if block.flags.writeable:
        return torch.from_numpy(block)
    with warnings.catch_warnings():  # a read-only memmap: we never write through the tensor
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(block)


def _row_norms(X: np.ndarray, what: str, rows: int | None, require_nonzero: bool,
               row_ids: np.ndarray | None = None, dtype=np.float32):
    """(n,) float32 tensor of row L2 norms, one bounded block at a time; errors name bad rows.

    ``row_ids`` maps rows of X to the row numbers the user knows (for a subsample of S_nom).
    """
    import torch

    n = X.shape[0]
    norms = torch.empty(n, dtype=torch.float64 if dtype == np.float64 else torch.float32)
    size = rows or max(1, _COPY_BYTES // max(1, np.dtype(dtype).itemsize * X.shape[1]))
    with torch.inference_mode():
        for a, b in _spans(n, size):
            norms[a:b] = torch.linalg.vector_norm(_tensor(X, a, b, dtype), dim=1)
    ids = np.arange(n) if row_ids is None else row_ids
    bad = np.flatnonzero(~torch.isfinite(norms).numpy())
    if len(bad):
        raise ScoringError(
            f"{what}: non-finite values (NaN or inf), or a norm that overflows float32, in rows "
            f"{_rows_text(ids[bad])}"
        )
    if require_nonzero:
        zero = np.flatnonzero((norms == 0).numpy())
        if len(zero):
            raise ScoringError(
                f"{what}: zero-norm rows {_rows_text(ids[zero])} have no cosine distance; drop "
                f"them or use the knn-euclidean score"
            )
    return norms


def _subsample(n: int, n_nom: int | None, seed: int) -> np.ndarray:
    """Sorted indices of a seeded subsample of n_nom of n rows (all rows when n_nom is None)."""
    if n_nom is None:
        return np.arange(n)
    if isinstance(n_nom, bool) or not isinstance(n_nom, (int, np.integer)) or n_nom < 1:
        raise ScoringError(f"n_nom must be a positive integer or None, got {n_nom!r}")
    if n_nom > n:
        raise ScoringError(f"n_nom = {n_nom} is larger than the {n} nominal rows available")
    if n_nom == n:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=int(n_nom), replace=False))


def _take_rows(X: np.ndarray, index: np.ndarray) -> np.ndarray:
    """X itself when index is all rows (no copy), else a contiguous float copy of those rows."""
    if len(index) == X.shape[0]:
        return X
    dtype = X.dtype if X.dtype in (np.float32, np.float64) else np.float32
    return np.ascontiguousarray(X[index], dtype=dtype)

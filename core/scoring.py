"""Anomaly scores of policy embeddings against the nominal set S_nom (paper section 4.2, eq. 2).

Higher score = more anomalous. Three scorers, all scikit-learn shaped (params in ``__init__``,
``fit`` returns self, fitted attributes end in ``_``):

- ``KNNScorer(metric="cosine")``: the paper's score, the mean of the k smallest cosine distances
  ``1 - x.y / (|x| |y|)`` to S_nom (eq. 2 is the case k = 1).
- ``KNNScorer(metric="euclidean")``: the mean of the k smallest Euclidean distances.
- ``MahalanobisScorer``: squared Mahalanobis distance to the mean of S_nom under a Ledoit-Wolf
  shrunk covariance (works when D > N; see its docstring).

How the kNN search is computed (exact, bounded memory, no normalised copies):
the distances come from torch matrix products of raw blocks, ``dots = Q_b @ N_b.T`` with
``Q_b`` a block of queries and ``N_b`` a block of nominal rows, after which the block is divided by
the row norms (computed once, block by block) -- a normalised copy of a (N, D) matrix is never
made. A float32, C-contiguous numpy array (an ``np.memmap`` included) is wrapped by
``torch.from_numpy`` without a copy; other dtypes or layouts are converted one block at a time.
The distance block is bounded (``_BLOCK_MIN`` .. ``_BLOCK_MAX`` floats); a running top-k per query is merged
across nominal blocks with ``torch.topk``. All work runs under ``torch.inference_mode()``.
Cosine arithmetic is float32 (the embeddings' own precision; distances agree with a float64
reference to ~1e-6); Euclidean accumulates in float64 (see ``KNNScorer._dtype``). Distances are
returned as float64.

Threads: torch's own intra-op threads. On a machine shared with other busy processes, start Python
with ``OMP_WAIT_POLICY=PASSIVE``: spinning OpenMP threads otherwise stall every short parallel
region (measured 9x slower for |S_nom| 3000 x 1300 queries x D 512; benchmarks/README_scoring.md).
"""
from __future__ import annotations

import warnings
from typing import Iterator

import numpy as np

from .errors import RoboartError
from .registry import Registry

SCORES = ("knn-cosine", "knn-euclidean", "mahalanobis")  # the built-in names of config field scoring.score
# Scores other packages add, by entry point (group "roboart.scorers"); see make_scorer for the contract.
SCORERS = Registry("scorer")
METRICS = ("cosine", "euclidean")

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
                        module=r"roboart\.core\.scoring")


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


# --------------------------------------------------------------------------------------------
# kNN
# --------------------------------------------------------------------------------------------


def _merge(keys: list, idxs: list, k: int, largest: bool):
    """Per-block top-k candidates (q, kk_b) -> the overall top k: ((q, k) keys, (q, k) indices)."""
    import torch

    if len(keys) == 1:
        return keys[0], idxs[0]
    best, pos = torch.topk(torch.cat(keys, dim=1), k, dim=1, largest=largest, sorted=True)
    return best, torch.gather(torch.cat(idxs, dim=1), 1, pos)


class KNNScorer:
    """Mean of the k smallest distances from a query embedding to the nominal embeddings S_nom.

    Parameters
    ----------
    k : neighbours averaged (paper: 5 for the hybrid policy, 10 for the diffusion policy, app. D).
    metric : "cosine" (the paper's, distance = 1 - cosine similarity) or "euclidean".
    n_nom : if set, S_nom is a seeded random subsample of this many rows of ``X_nom`` (app. D
        varies |S_nom|); None keeps every row.
    seed : seed of that subsample.
    chunk_size : at most this many rows per block of queries and of nominal rows (None: automatic:
        zero-copy inputs are not split by row size, converted blocks hold <= 64 MiB, and the
        distance block holds 2**18 .. 2**22 floats).

    Fitted attributes: ``n_nom_`` (rows kept), ``dim_`` (D), ``nominal_index_`` (indices of the kept
    rows in the original ``X_nom``). ``fit`` keeps a reference to ``X_nom`` (no copy unless
    subsampled): do not modify it afterwards.
    """

    def __init__(self, k: int = 5, metric: str = "cosine", n_nom: int | None = None, seed: int = 0,
                 chunk_size: int | None = None):
        self.k = k
        self.metric = metric
        self.n_nom = n_nom
        self.seed = seed
        self.chunk_size = chunk_size

    # -- parameters ------------------------------------------------------------------------
    def _check_params(self) -> None:
        if self.metric not in METRICS:
            raise ScoringError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ScoringError(f"k must be a positive integer, got {self.k!r}")
        if self.chunk_size is not None and (not isinstance(self.chunk_size, (int, np.integer))
                                            or self.chunk_size < 1):
            raise ScoringError(f"chunk_size must be a positive integer or None, got {self.chunk_size!r}")

    def _dtype(self):
        # Euclidean distances come from |x|^2 + |y|^2 - 2 x.y, which cancels badly in float32 for
        # near neighbours (relative error ~1e-3 at D = 1e5); that metric accumulates in float64.
        return np.float64 if self.metric == "euclidean" else np.float32

    def _check_fitted(self) -> None:
        if not hasattr(self, "n_nom_"):
            raise ScoringError("this KNNScorer is not fitted yet: call fit(X_nom) first")

    # -- fit ------------------------------------------------------------------------------------
    def fit(self, X_nom) -> "KNNScorer":
        """Validate S_nom (finite; non-zero norm for cosine), subsample it, and cache row norms."""
        self._check_params()
        X = _as_2d(X_nom, "nominal embeddings")
        if X.shape[0] == 0 or X.shape[1] == 0:
            raise ScoringError(f"nominal embeddings: empty array of shape {tuple(X.shape)}")
        index = _subsample(X.shape[0], self.n_nom, self.seed)
        if self.k > len(index):
            raise ScoringError(f"k = {self.k} is larger than |S_nom| = {len(index)} nominal rows")
        nominal = _take_rows(X, index)
        norms = _row_norms(nominal, "nominal embeddings", self.chunk_size, self.metric == "cosine",
                           row_ids=index, dtype=self._dtype())
        self._nominal = nominal                     # (N, D), a reference when not subsampled
        self._norms = norms                         # (N,) row norms
        self._sq_norms = norms.square()             # (N,) for the euclidean expansion
        self._inv_norms = 1.0 / norms               # (N,) for cosine (inf never: zero rows refused)
        self.nominal_index_ = index                 # (N,) rows of the original X_nom
        self.n_nom_ = int(len(index))
        self.dim_ = int(X.shape[1])
        return self

    # -- search ---------------------------------------------------------------------------------
    def kneighbors(self, X, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(dist (n, k) float64 ascending, idx (n, k) int64 into the ORIGINAL X_nom rows)."""
        import torch

        self._check_fitted()
        k = self.k if k is None else k
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ScoringError(f"k must be a positive integer, got {k!r}")
        if k > self.n_nom_:
            raise ScoringError(f"k = {k} is larger than |S_nom| = {self.n_nom_} nominal rows")
        Q = _as_2d(X, "query embeddings")
        if Q.shape[1] != self.dim_:
            raise ScoringError(
                f"dimension mismatch: query embeddings have D = {Q.shape[1]}, the nominal set "
                f"D = {self.dim_}"
            )
        nq = Q.shape[0]
        if nq == 0:
            return np.zeros((0, k)), np.zeros((0, k), dtype=np.int64)
        cosine = self.metric == "cosine"
        dtype = self._dtype()
        q_norms = _row_norms(Q, "query embeddings", self.chunk_size, cosine, dtype=dtype)

        # blocks: nominal rows first (all of them when it keeps the distance block small)
        budget = min(_BLOCK_MAX, max(_BLOCK_MIN, (self.n_nom_ + nq) * self.dim_ // 64))
        n_rows = _block_rows(self._nominal, self.chunk_size, dtype)
        n_rows = min(n_rows, self.n_nom_, max(k, budget // max(1, min(nq, _Q_ROWS))))
        q_rows = min(_block_rows(Q, self.chunk_size, dtype), nq, max(1, budget // n_rows))
        buf = torch.empty(q_rows * n_rows, dtype=torch.float64 if dtype == np.float64 else torch.float32)

        out_d = np.empty((nq, k), dtype=np.float64)
        out_i = np.empty((nq, k), dtype=np.int64)
        with torch.inference_mode():
            for qa, qb in _spans(nq, q_rows):
                q = _tensor(Q, qa, qb, dtype)                            # (q, D)
                keys, idxs = [], []
                for na, nb in _spans(self.n_nom_, n_rows):
                    nom = _tensor(self._nominal, na, nb, dtype)          # (m, D)
                    key = buf[: (qb - qa) * (nb - na)].view(qb - qa, nb - na)        # (q, m)
                    if cosine:
                        # rank by x.y / |y|: the query's own norm does not change its ranking
                        torch.mm(q, nom.T, out=key).mul_(self._inv_norms[None, na:nb])
                    else:
                        # rank by |y|^2 - 2 x.y (|x|^2 is constant per query), one fused product
                        torch.addmm(self._sq_norms[None, na:nb], q, nom.T, alpha=-2.0, out=key)
                    bk, bi = torch.topk(key, min(k, nb - na), dim=1, largest=cosine, sorted=True)
                    keys.append(bk)                                      # (q, kk) per block
                    idxs.append(bi.add_(na))
                    if len(keys) == 64:                                  # bound the candidates
                        keys, idxs = [list(x) for x in zip(_merge(keys, idxs, k, cosine))]
                best_k, best_i = _merge(keys, idxs, k, cosine)
                if cosine:   # 1 - cos sim, only for the k kept
                    best_d = (1.0 - best_k / q_norms[qa:qb, None]).clamp_(0.0, 2.0)
                else:
                    best_d = (best_k + q_norms[qa:qb, None].square()).clamp_(min=0.0).sqrt_()
                out_d[qa:qb] = best_d.double().numpy()
                out_i[qa:qb] = best_i.numpy()
        return out_d, self.nominal_index_[out_i]

    def score(self, X) -> np.ndarray:
        """(n,) float64 anomaly scores: the mean of the k smallest distances to S_nom."""
        dist, _ = self.kneighbors(X)
        return dist.mean(axis=1)


# --------------------------------------------------------------------------------------------
# Mahalanobis
# --------------------------------------------------------------------------------------------


class MahalanobisScorer:
    """Squared Mahalanobis distance to the mean of S_nom under a shrunk covariance.

    ``Sigma = (1 - s) S + s mu I`` with S the sample covariance (divided by N, as
    scikit-learn's ``LedoitWolf``), ``mu = trace(S) / D`` and s the Ledoit-Wolf shrinkage
    (``shrinkage=None``, same estimate as ``sklearn.covariance.ledoit_wolf_shrinkage``) or a given
    value in (0, 1]. The score equals ``sklearn.covariance.LedoitWolf().fit(X).mahalanobis(x)``.

    Two exact forms, chosen by shape:
    - D <= N, primal: the D x D covariance is formed (block by block) and inverted.
    - D > N, dual (low rank, for D = 264,195): with ``Xc = U L V^T`` the thin SVD of the centred
      nominal rows, ``Sigma^-1 = V diag(1/((1-s) l^2/N + s mu)) V^T + (I - V V^T)/(s mu)``. Only
      the N x N Gram matrix ``Xc Xc^T`` is decomposed; a query z is projected as
      ``V^T z = L^-1 U^T (Xc z)``, so one product with the nominal rows per query block (like kNN)
      and no D x r matrix is stored. Memory O(N^2): subsample with ``n_nom`` for N beyond ~20k.
      When D > N the shrinkage must be > 0 (the sample covariance is singular).
    Arithmetic is float64 (blocks are converted one at a time).
    """

    def __init__(self, shrinkage: float | None = None, n_nom: int | None = None, seed: int = 0,
                 chunk_size: int | None = None):
        self.shrinkage = shrinkage
        self.n_nom = n_nom
        self.seed = seed
        self.chunk_size = chunk_size

    def _blocks64(self, X: np.ndarray):
        import torch

        rows = self.chunk_size or max(1, 4 * _COPY_BYTES // (8 * max(1, X.shape[1])))
        for a, b in _spans(X.shape[0], rows):
            yield a, b, torch.from_numpy(np.ascontiguousarray(X[a:b], dtype=np.float64))

    def fit(self, X_nom) -> "MahalanobisScorer":
        import torch

        s = self.shrinkage
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, float)) or not 0.0 <= s <= 1.0):
            raise ScoringError(f"shrinkage must be None or a number in [0, 1], got {s!r}")
        X = _as_2d(X_nom, "nominal embeddings")
        if X.shape[0] < 2 or X.shape[1] == 0:
            raise ScoringError(f"nominal embeddings: need at least 2 rows, got shape {tuple(X.shape)}")
        index = _subsample(X.shape[0], self.n_nom, self.seed)
        nominal = _take_rows(X, index)
        _row_norms(nominal, "nominal embeddings", self.chunk_size, require_nonzero=False,
                   row_ids=index)
        n, dim = nominal.shape
        dual = dim > n
        with torch.inference_mode():
            mean = torch.zeros(dim, dtype=torch.float64)
            for _, _, blk in self._blocks64(nominal):
                mean += blk.sum(0)
            mean /= n
            sq = torch.zeros(n, dtype=torch.float64)                 # |x_i - m|^2
            if dual:
                gram = torch.empty((n, n), dtype=torch.float64)      # Xc Xc^T
                for a, b, blk_a in self._blocks64(nominal):
                    blk_a = blk_a - mean
                    sq[a:b] = blk_a.square().sum(1)
                    for c, d, blk_c in self._blocks64(nominal):
                        if c < a:
                            continue
                        g = blk_a @ (blk_c - mean).T
                        gram[a:b, c:d] = g
                        gram[c:d, a:b] = g.T
                frob2 = gram.square().sum()                          # ||Xc^T Xc||_F^2
            else:
                cov = torch.zeros((dim, dim), dtype=torch.float64)   # Xc^T Xc
                for a, b, blk in self._blocks64(nominal):
                    blk = blk - mean
                    sq[a:b] = blk.square().sum(1)
                    cov += blk.T @ blk
                frob2 = cov.square().sum()
            trace = sq.sum() / n                                     # trace(S)
            mu = float(trace / dim)
            if s is None:                                            # Ledoit-Wolf (sklearn's formula)
                delta_ = float(frob2) / n**2
                beta_ = float(sq.square().sum())                     # sum_i |x_i|^4
                beta = (beta_ / n - delta_) / (dim * n)
                delta = (delta_ - 2.0 * mu * float(trace) + dim * mu**2) / dim
                beta = min(beta, delta)
                s = 0.0 if beta == 0 else beta / delta
            if dual and s <= 0.0:
                raise ScoringError(
                    f"Mahalanobis with D = {dim} > |S_nom| = {n} needs a shrinkage > 0 "
                    f"(the sample covariance is singular); got {s}"
                )
            if dual:
                evals, evecs = torch.linalg.eigh(gram)               # Xc Xc^T = U L^2 U^T
                keep = evals > evals.max().clamp(min=0) * 1e-12
                self._u = evecs[:, keep]                             # (n, r)
                l2 = evals[keep]                                     # (r,) = l^2
                self._inv_l = l2.rsqrt()                             # (r,)
                self._inv_e = 1.0 / ((1.0 - s) * l2 / n + s * mu)    # (r,) 1/eigenvalues of Sigma
                self._inv_rest = 1.0 / (s * mu)
                self._x_mean = None
            else:
                sigma = (1.0 - s) * cov / n + s * mu * torch.eye(dim, dtype=torch.float64)
                try:
                    self._precision = torch.linalg.inv(sigma)        # (D, D)
                except RuntimeError:
                    raise ScoringError("Mahalanobis: the covariance is singular; set a shrinkage > 0") from None
        self._nominal, self._mean, self._dual = nominal, mean, dual
        self.shrinkage_ = float(s)
        self.location_ = mean.numpy()
        self.nominal_index_ = index
        self.n_nom_, self.dim_ = int(n), int(dim)
        return self

    def score(self, X) -> np.ndarray:
        """(n,) float64 squared Mahalanobis distances (higher = more anomalous)."""
        import torch

        if not hasattr(self, "n_nom_"):
            raise ScoringError("this MahalanobisScorer is not fitted yet: call fit(X_nom) first")
        Q = _as_2d(X, "query embeddings")
        if Q.shape[1] != self.dim_:
            raise ScoringError(
                f"dimension mismatch: query embeddings have D = {Q.shape[1]}, the nominal set "
                f"D = {self.dim_}"
            )
        _row_norms(Q, "query embeddings", self.chunk_size, require_nonzero=False)
        out = np.empty(Q.shape[0], dtype=np.float64)
        with torch.inference_mode():
            for a, b, q in self._blocks64(Q):
                z = q - self._mean                                   # (q, D)
                if self._dual:
                    xz = torch.empty((b - a, self.n_nom_), dtype=torch.float64)  # Xc z
                    for c, d, nom in self._blocks64(self._nominal):
                        xz[:, c:d] = z @ (nom - self._mean).T
                    p = (xz @ self._u) * self._inv_l                 # (q, r) = V^T z
                    p2 = p.square()
                    rest = (z.square().sum(1) - p2.sum(1)).clamp(min=0.0)
                    out[a:b] = ((p2 * self._inv_e).sum(1) + rest * self._inv_rest).numpy()
                else:
                    out[a:b] = ((z @ self._precision) * z).sum(1).numpy()
        return out


# --------------------------------------------------------------------------------------------
# factory
# --------------------------------------------------------------------------------------------


def score_names() -> tuple[str, ...]:
    """The built-in scores and those installed packages add (entry point group ``roboart.scorers``)."""
    return SCORES + tuple(n for n in SCORERS.names() if n not in SCORES)


def make_scorer(name: str, k: int, n_nom: int | None = None, seed: int = 0):
    """A fresh scorer by name: "knn-cosine", "knn-euclidean" or "mahalanobis" (k is ignored there),
    or one an installed package registers in ``roboart.scorers``: a class taking ``k``, ``n_nom`` and
    ``seed`` with ``fit(X_nom)`` -> self and ``score(X)`` -> one score per row, higher = more anomalous."""
    if name == "knn-cosine":
        return KNNScorer(k=k, metric="cosine", n_nom=n_nom, seed=seed)
    if name == "knn-euclidean":
        return KNNScorer(k=k, metric="euclidean", n_nom=n_nom, seed=seed)
    if name == "mahalanobis":
        return MahalanobisScorer(n_nom=n_nom, seed=seed)
    if name in SCORERS.names():
        return SCORERS.get(name)(k=k, n_nom=n_nom, seed=seed)
    raise ScoringError(f"unknown score {name!r}; choose one of {', '.join(score_names())}")

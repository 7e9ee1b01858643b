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

Approximate search (``index``, :mod:`roboart.core.ann`): for a large S_nom a FAISS index
(IVF-Flat, IVF with 8-bit codes, IVF-PQ or HNSW) proposes candidate neighbours, and they are re-ranked here with the same
distance arithmetic as the exact search (``_rerank``). ``index="auto"`` (the default) stays exact
below ``ann.AUTO_MIN_ROWS`` nominal rows. The fitted ``index_`` says which search ran.

Threads: torch's own intra-op threads. On a machine shared with other busy processes, start Python
with ``OMP_WAIT_POLICY=PASSIVE``: spinning OpenMP threads otherwise stall every short parallel
region (measured 9x slower for |S_nom| 3000 x 1300 queries x D 512; benchmarks/README_scoring.md).
"""
from __future__ import annotations

import numpy as np

from .ann import APPROXIMATE, ANNIndex, check_index, resolve_index
from .embedding_blocks import (_BLOCK_MAX, _BLOCK_MIN, _COPY_BYTES, _Q_ROWS, ScoringError, _as_2d, _block_rows,
                               _row_norms, _spans, _subsample, _take_rows, _tensor)
from .mahalanobis import MahalanobisScorer
from .registry import Registry

SCORES = ("knn-cosine", "knn-euclidean", "mahalanobis")  # the built-in names of config field scoring.score
KNN_SCORES = ("knn-cosine", "knn-euclidean")  # the scores an approximate index applies to
# Scores other packages add, by entry point (group "roboart.scorers"); see make_scorer for the contract.
SCORERS = Registry("scorer")
METRICS = ("cosine", "euclidean")

__all__ = ["SCORES", "KNN_SCORES", "SCORERS", "METRICS", "KNNScorer", "MahalanobisScorer", "ScoringError",
           "make_scorer", "score_names"]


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
    seed : seed of that subsample (and of an approximate index's k-means).
    chunk_size : at most this many rows per block of queries and of nominal rows (None: automatic:
        zero-copy inputs are not split by row size, converted blocks hold <= 64 MiB, and the
        distance block holds 2**18 .. 2**22 floats).
    index : "auto" (exact below ``ann.AUTO_MIN_ROWS`` rows of S_nom, else "ivf-flat"), "exact",
        "ivf-flat", "ivf-sq8", "ivf-pq" or "hnsw" (FAISS; see :mod:`roboart.core.ann`).
    index_params : that index's integer knobs, e.g. ``{"nlist": 1024, "nprobe": 16}``; None or
        missing ones: derived from |S_nom| (defaults that reach recall@k >= 0.99, README_scale.md).

    Fitted attributes: ``n_nom_`` (rows kept), ``dim_`` (D), ``nominal_index_`` (indices of the kept
    rows in the original ``X_nom``), ``index_`` (the search used: "exact" or an approximate index),
    ``index_params_`` (its parameters, defaults filled in; {} for exact). ``fit`` keeps a reference
    to ``X_nom`` (no copy unless subsampled; an approximate index also holds its own copy or
    codes): do not modify it afterwards.
    """

    def __init__(self, k: int = 5, metric: str = "cosine", n_nom: int | None = None, seed: int = 0,
                 chunk_size: int | None = None, index: str = "auto", index_params: dict | None = None):
        self.k = k
        self.metric = metric
        self.n_nom = n_nom
        self.seed = seed
        self.chunk_size = chunk_size
        self.index = index
        self.index_params = index_params

    # -- parameters ------------------------------------------------------------------------
    def _check_params(self) -> dict:
        if self.metric not in METRICS:
            raise ScoringError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ScoringError(f"k must be a positive integer, got {self.k!r}")
        if self.chunk_size is not None and (not isinstance(self.chunk_size, (int, np.integer))
                                            or self.chunk_size < 1):
            raise ScoringError(f"chunk_size must be a positive integer or None, got {self.chunk_size!r}")
        _, params = check_index(self.index, self.index_params, lambda why: ScoringError(f"index {why}"),
                                lambda name: lambda why: ScoringError(f"index_params {name!r} {why}"))
        return params

    def _dtype(self):
        # Euclidean distances come from |x|^2 + |y|^2 - 2 x.y, which cancels badly in float32 for
        # near neighbours (relative error ~1e-3 at D = 1e5); that metric accumulates in float64.
        return np.float64 if self.metric == "euclidean" else np.float32

    def _check_fitted(self) -> None:
        if not hasattr(self, "n_nom_"):
            raise ScoringError("this KNNScorer is not fitted yet: call fit(X_nom) first")

    # -- fit ------------------------------------------------------------------------------------
    def fit(self, X_nom) -> "KNNScorer":
        """Validate S_nom (finite; non-zero norm for cosine), subsample it, cache row norms, and
        build the approximate index when ``index`` asks for one."""
        params = self._check_params()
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
        self.index_, params = resolve_index(self.index, len(index), params)
        self._ann = None
        self.index_params_ = {}
        if self.index_ in APPROXIMATE:
            self._ann = ANNIndex(self.index_, params, self.metric, self.seed).build(
                nominal, norms.float().numpy(), self.chunk_size)
            self.index_params_ = dict(self._ann.params_)
        self.nominal_index_ = index                 # (N,) rows of the original X_nom
        self.n_nom_ = int(len(index))
        self.dim_ = int(X.shape[1])
        return self

    # -- search ---------------------------------------------------------------------------------
    def kneighbors(self, X, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(dist (n, k) float64 ascending, idx (n, k) int64 into the ORIGINAL X_nom rows).

        With an approximate ``index_`` these are the k nearest of the index's candidates, their
        distances computed exactly (a missed neighbour gives a larger distance, never a smaller)."""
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
        if Q.shape[0] == 0:
            return np.zeros((0, k)), np.zeros((0, k), dtype=np.int64)
        q_norms = _row_norms(Q, "query embeddings", self.chunk_size, self.metric == "cosine", dtype=self._dtype())
        if self._ann is None:
            out_d, out_i = self._exact(Q, q_norms, k)
        else:
            cand = self._ann.candidates(Q, q_norms.float().numpy(), self._ann.n_candidates(k))  # (n, c)
            out_d, out_i = self._rerank(Q, q_norms, cand, k)
        return out_d, self.nominal_index_[out_i]

    def _distances(self, best_k, q_norms):
        """Ranking keys of the k kept (q, k) -> distances (q, k) float64: the one formula both
        searches end with. Cosine keys are x.y / |y|; Euclidean keys |y|^2 - 2 x.y."""
        if self.metric == "cosine":   # 1 - cos sim, only for the k kept
            return (1.0 - best_k / q_norms[:, None]).clamp_(0.0, 2.0).double().numpy()
        return (best_k + q_norms[:, None].square()).clamp_(min=0.0).sqrt_().double().numpy()

    def _exact(self, Q: np.ndarray, q_norms, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact search: (dist (n, k), idx (n, k) into the kept nominal rows)."""
        import torch

        nq = Q.shape[0]
        cosine = self.metric == "cosine"
        dtype = self._dtype()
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
                out_d[qa:qb] = self._distances(best_k, q_norms[qa:qb])
                out_i[qa:qb] = best_i.numpy()
        return out_d, out_i

    def _rerank(self, Q: np.ndarray, q_norms, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest of each query's candidate rows ((n, c), -1 = none), by exact distance.

        Same keys and final formula as ``_exact``; a query with fewer than k candidates (an IVF
        probe that found too few rows) is searched exactly instead."""
        import torch

        nq, c = cand.shape
        cosine = self.metric == "cosine"
        dtype = self._dtype()
        out_d = np.empty((nq, k), dtype=np.float64)
        out_i = np.empty((nq, k), dtype=np.int64)
        rows = max(1, _COPY_BYTES // (np.dtype(dtype).itemsize * self.dim_ * c))   # queries per gather
        with torch.inference_mode():
            for qa, qb in _spans(nq, rows):
                ci = cand[qa:qb]                                         # (q, c)
                valid = torch.from_numpy(ci >= 0)
                idx = torch.from_numpy(np.where(ci >= 0, ci, 0))        # (q, c)
                nom = np.asarray(self._nominal[idx.numpy().ravel()], dtype=dtype)       # (q * c, D), a copy
                nom = torch.from_numpy(nom).view(qb - qa, c, self.dim_)  # (q, c, D)
                dots = torch.bmm(nom, _tensor(Q, qa, qb, dtype)[:, :, None])[:, :, 0]   # (q, c)
                if cosine:
                    key = dots.mul_(self._inv_norms[idx]).masked_fill_(~valid, -np.inf)
                else:
                    key = (self._sq_norms[idx] - 2.0 * dots).masked_fill_(~valid, np.inf)
                best_k, pos = torch.topk(key, k, dim=1, largest=cosine, sorted=True)   # (q, k)
                out_d[qa:qb] = self._distances(best_k, q_norms[qa:qb])
                out_i[qa:qb] = torch.gather(idx, 1, pos).numpy()
        short = np.flatnonzero((cand >= 0).sum(axis=1) < k)               # too few candidates
        if len(short):
            Q_short = np.ascontiguousarray(Q[short])                        # (s, D)
            out_d[short], out_i[short] = self._exact(Q_short, q_norms[torch.from_numpy(short)], k)
        return out_d, out_i

    def score(self, X) -> np.ndarray:
        """(n,) float64 anomaly scores: the mean of the k smallest distances to S_nom."""
        dist, _ = self.kneighbors(X)
        return dist.mean(axis=1)

# --------------------------------------------------------------------------------------------
# factory
# --------------------------------------------------------------------------------------------


def score_names() -> tuple[str, ...]:
    """The built-in scores and those installed packages add (entry point group ``roboart.scorers``)."""
    return SCORES + tuple(n for n in SCORERS.names() if n not in SCORES)


def make_scorer(name: str, k: int, n_nom: int | None = None, seed: int = 0, index: str = "auto",
                index_params: dict | None = None):
    """A fresh scorer by name: "knn-cosine", "knn-euclidean" or "mahalanobis" (k is ignored there),
    or one an installed package registers in ``roboart.scorers``: a class taking ``k``, ``n_nom`` and
    ``seed`` with ``fit(X_nom)`` -> self and ``score(X)`` -> one score per row, higher = more anomalous.

    ``index`` / ``index_params``: the kNN scores' search (``KNNScorer``); the other scores have
    none, and take only "auto" or "exact" without parameters."""
    if name == "knn-cosine":
        return KNNScorer(k=k, metric="cosine", n_nom=n_nom, seed=seed, index=index, index_params=index_params)
    if name == "knn-euclidean":
        return KNNScorer(k=k, metric="euclidean", n_nom=n_nom, seed=seed, index=index, index_params=index_params)
    if name not in SCORES and name not in SCORERS.names():
        raise ScoringError(f"unknown score {name!r}; choose one of {', '.join(score_names())}")
    if index not in ("auto", "exact") or index_params:
        raise ScoringError(f"score {name!r} has no approximate search: index must be 'auto' or 'exact' "
                           f"without index_params, got index {index!r}")
    if name == "mahalanobis":
        return MahalanobisScorer(n_nom=n_nom, seed=seed)
    return SCORERS.get(name)(k=k, n_nom=n_nom, seed=seed)

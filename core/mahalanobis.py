"""The Mahalanobis score: squared Mahalanobis distance to the mean of S_nom under a Ledoit-Wolf
shrunk covariance (one of the other scores of the paper's ablation; see ``MahalanobisScorer``).
"""
from __future__ import annotations

import numpy as np

from .embedding_blocks import _COPY_BYTES, ScoringError, _as_2d, _row_norms, _spans, _subsample, _take_rows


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

"""The anomaly detector of the method, in one object: score -> threshold -> predicted success.

``Detector`` composes the three steps of the paper's section 4.2 and Algorithm 1 (scikit-learn
manners: parameters in ``__init__``, ``fit`` and ``conformalize`` return self, fitted attributes end
in ``_``; MAPIE's name ``conformalize`` for the calibration step):

1. ``fit(S_nom)`` then ``score_samples(X)`` -- eq. 2: the anomaly score of an embedding x is its
   mean cosine distance to its k nearest neighbours in the nominal embeddings S_nom,
   ``s(x) = 1/k sum_{i<=k} (1 - x.y_i / (|x| |y_i|))`` (``score="knn-cosine"``; also
   ``"knn-euclidean"`` and ``"mahalanobis"``, see :mod:`roboart.core.scoring`). Higher = more
   anomalous.
2. ``conformalize(S_val, r_nom)`` -- eq. 4: tau is the ceil((n_val + 1) R_nom)-th smallest score of
   the held-out nominal set S_val (split conformal), so that an unseen nominal observation scores
   above tau with probability at most 1 - R_nom; +inf (with a warning) when n_val is too small
   (``threshold="empirical"``: the plain ceil(n_val R_nom)-th score; see
   :mod:`roboart.core.conformal`).
3. ``predict({factor: S_f})`` -- eq. 1 and 3: alpha_f = |{x in S_f : s(x) > tau}| / |S_f| and the
   predicted success of factor f is 1 - alpha_f, with its Wilson interval (``ci_level``) and the
   factors ranked most adverse first (see :mod:`roboart.core.predict`).

The scores of S_val (which fix tau) and of every factor come from the one scorer ``fit`` made, so
with an approximate search (``index``, :mod:`roboart.core.ann`) both carry the same approximation:
a neighbour the index misses raises a score, and tau rises with the S_val scores it sits among.
Never mix scores of two searches under one tau (the pipeline's score cache keys on the search). S_val
rows are not S_nom rows (the pipeline refuses shared observations: ``check_disjoint_sets``), so no
query finds itself at distance 0, exactly or approximately.

Every step also takes scores computed earlier (``conformalize_scores``, ``predict_scores``): the
pipeline caches scores in its run store, and the dashboard's R_nom slider re-conformalizes the
cached S_val scores on every move without touching an embedding.
"""
from __future__ import annotations

import warnings
from typing import Any, Mapping

import numpy as np

from .conformal import THRESHOLDS, ConformalError, ConformalThreshold, conformal_rank
from .errors import RoboartError
from .predict import Predictions, predict_factors
from .scoring import make_scorer


class NotFittedError(RoboartError, AttributeError):
    """A Detector used before ``fit`` (scoring) or before ``conformalize`` (tau, predictions)."""


class Detector:
    """kNN anomaly score against S_nom, a conformal threshold tau from S_val, success per factor.

    Parameters
    ----------
    score : "knn-cosine" (the paper's, eq. 2), "knn-euclidean" or "mahalanobis".
    k : neighbours averaged in the kNN score (paper: 5 for the hybrid policy, 10 for the diffusion
        policy, appendix D); ignored by "mahalanobis".
    n_nom : if set, S_nom is a seeded random subsample of this many nominal rows; None = all.
    threshold : "conformal" (eq. 4) or "empirical" (the plain quantile).
    seed : seed of the S_nom subsample.
    ci_level : level of the Wilson interval of each predicted success.
    index : the kNN search: "auto" (exact below ``ann.AUTO_MIN_ROWS`` nominal rows, else
        "ivf-flat"), "exact", "ivf-flat", "ivf-sq8", "ivf-pq" or "hnsw" (:mod:`roboart.core.ann`).
    index_params : that index's knobs (``{"nprobe": 32}``); None = defaults from |S_nom|.

    Fitted by ``fit``: ``scorer_`` (the fitted scorer), ``n_nom_`` (|S_nom| used), ``dim_`` (D),
    ``index_`` (the search that ran: "exact" or an approximate index).
    Fitted by ``conformalize`` / ``conformalize_scores``: ``r_nom_``, ``val_scores_`` ((n_val,)
    float64, in input order), ``n_val_``, ``tau_`` (float, +inf when n_val is too small for R_nom),
    ``rank_`` (1-based rank of tau among the sorted S_val scores; None when tau_ is +inf) and
    ``val_anomaly_rate_`` (share of S_val scores above tau_).
    """

    def __init__(self, score: str = "knn-cosine", k: int = 5, n_nom: int | None = None,
                 threshold: str = "conformal", seed: int = 0, ci_level: float = 0.95, index: str = "auto",
                 index_params: dict | None = None):
        self.score = score
        self.k = k
        self.n_nom = n_nom
        self.threshold = threshold
        self.seed = seed
        self.ci_level = ci_level
        self.index = index
        self.index_params = index_params

    # -- parameters (scikit-learn's get_params / set_params: sklearn.base.clone works) ----------
    _PARAMS = ("score", "k", "n_nom", "threshold", "seed", "ci_level", "index", "index_params")

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The ``__init__`` parameters by name, as scikit-learn's estimators give them (``deep`` is
        accepted for that contract; no parameter is itself an estimator, so it changes nothing)."""
        return {name: getattr(self, name) for name in self._PARAMS}

    def set_params(self, **params: Any) -> "Detector":
        """Change parameters; a changed score, k, n_nom, seed or index needs a new ``fit``, a changed
        threshold a new ``conformalize`` (fitted attributes are kept until then). An unknown name is
        a ValueError, as in scikit-learn."""
        unknown = sorted(set(params) - set(self._PARAMS))
        if unknown:
            raise ValueError(f"Detector has no parameter(s) {', '.join(unknown)}; "
                             f"valid: {', '.join(self._PARAMS)}")
        for name, value in params.items():
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"Detector({args})"

    def _need(self, attr: str, call: str) -> None:
        if not hasattr(self, attr):
            raise NotFittedError(f"this Detector is not fitted yet: call {call} first")

    # -- eq. 2: scores --------------------------------------------------------------------------
    def fit(self, nominal_embeddings) -> "Detector":
        """Fit the scorer on S_nom ((N, D); kept by reference unless subsampled: do not modify it)."""
        scorer = make_scorer(self.score, self.k, self.n_nom, self.seed, self.index,
                             self.index_params).fit(nominal_embeddings)
        self.scorer_ = scorer
        self.n_nom_ = scorer.n_nom_
        self.dim_ = scorer.dim_
        self.index_ = getattr(scorer, "index_", "exact")
        return self

    def score_samples(self, X) -> np.ndarray:
        """(n,) float64 anomaly scores of the rows of X ((n, D)); higher = more anomalous."""
        self._need("scorer_", "fit(nominal_embeddings)")
        return np.asarray(self.scorer_.score(X), dtype=np.float64)

    # -- eq. 4: the threshold -------------------------------------------------------------------
    def conformalize(self, val_embeddings, r_nom: float) -> "Detector":
        """tau from the held-out nominal embeddings S_val ((n_val, D)) at nominal success R_nom.

        Scored by the fitted scorer, the same one (same index) ``predict`` scores the factors with."""
        return self.conformalize_scores(self.score_samples(val_embeddings), r_nom)

    def conformalize_scores(self, val_scores, r_nom: float) -> "Detector":
        """tau from S_val scores computed earlier ((n_val,)); needs no ``fit``.

        Cheap (one sort of n_val scores): the dashboard calls it on every move of its R_nom slider.
        A UserWarning says when n_val is too small for R_nom (tau_ = +inf, nothing is flagged); an
        empty S_val (a run still filling in) certifies nothing either: tau_ = +inf, with a warning.
        """
        s = np.asarray(val_scores, dtype=np.float64).reshape(-1)  # (n_val,)
        thr = ConformalThreshold(confidence_level=r_nom, method=self.threshold)
        if s.size:
            thr.conformalize(s)  # warns when n_val is too small for R_nom (tau = +inf)
            tau, rank = float(thr.tau_), thr.rank_
        else:
            conformal_rank(0, r_nom)  # refuses an R_nom outside (0, 1), as conformalize does
            if self.threshold not in THRESHOLDS:
                raise ConformalError(f"threshold must be one of {', '.join(THRESHOLDS)}, got {self.threshold!r}")
            warnings.warn("no validation scores (S_val is empty): tau = +inf and nothing is flagged",
                          UserWarning, stacklevel=2)
            tau, rank = float("inf"), None
        self.r_nom_ = r_nom
        self.val_scores_ = s
        self.n_val_ = int(s.size)
        self.tau_ = tau
        self.rank_ = rank
        self.val_anomaly_rate_ = float(np.mean(s > tau)) if s.size else None
        return self

    # -- eq. 1 and 3: predicted success per factor ------------------------------------------------
    def predict(self, factor_embeddings: Mapping[str, Any],
                discarded: Mapping[str, int] | None = None) -> Predictions:
        """Predicted success 1 - alpha_f with its interval for every factor, and the ranking.

        ``factor_embeddings``: factor name -> (n_f, D) embeddings of the edits the critic kept.
        ``discarded``: factor name -> edits the critic rejected (a name absent from
        ``factor_embeddings`` is a factor whose edits were all rejected: reported, unranked).
        """
        scores = {name: self.score_samples(X) for name, X in factor_embeddings.items()}
        return self.predict_scores(scores, discarded)

    def predict_scores(self, factor_scores: Mapping[str, Any],
                       discarded: Mapping[str, int] | None = None) -> Predictions:
        """``predict`` on scores computed earlier: factor name -> (n_f,) scores; needs no ``fit``."""
        self._need("tau_", "conformalize(val_embeddings, r_nom)")
        return predict_factors(self.tau_, dict(factor_scores), discarded, ci_level=self.ci_level)

"""The anomaly threshold tau from nominal validation scores (paper section 4.2, eq. 4).

An observation is anomalous when its score is > tau. tau is chosen so that the nominal anomaly
rate is about 1 - R_nom, where R_nom is the policy's nominal success rate:

- ``conformal_threshold`` (eq. 4, split conformal prediction): tau is the
  ceil((n_val + 1) * R_nom)-th smallest validation score. For an unseen nominal observation
  exchangeable with S_val this guarantees P(score > tau) <= 1 - R_nom (and, without ties,
  >= 1 - R_nom - 1/(n_val + 1)). When ceil((n_val + 1) * R_nom) > n_val no validation score is
  high enough: tau = +inf (nothing is flagged) and a warning says n_val is too small.
- ``empirical_threshold`` (the plain quantile the paper mentions first): tau is the
  ceil(n_val * R_nom)-th smallest validation score, so that the fraction of validation scores
  > tau is at most 1 - R_nom (exactly 1 - ceil(n_val R_nom)/n_val without ties).

Ranks are 1-based: the 1st smallest score is the minimum. R_nom is read as the decimal it prints
as (``repr``), so 0.65 means 65/100 exactly and ceil(100 * 0.65) = 65, not 66 as the binary
float 0.65000000000000002 would give.

``ConformalThreshold`` wraps both with MAPIE's names (``confidence_level``, ``conformalize``).
"""
from __future__ import annotations

import math
import warnings
from fractions import Fraction

import numpy as np

from .errors import RoboartError

THRESHOLDS = ("conformal", "empirical")  # the names of config field scoring.threshold


class ConformalError(RoboartError):
    """Bad input to the threshold: R_nom outside (0, 1), empty or non-finite validation scores."""


def _check_r_nom(r_nom) -> Fraction:
    if isinstance(r_nom, bool) or not isinstance(r_nom, (int, float, np.integer, np.floating)):
        raise ConformalError(f"r_nom must be a number strictly between 0 and 1, got r_nom = {r_nom!r}")
    r = float(r_nom)
    if not (0.0 < r < 1.0):  # also rejects NaN
        raise ConformalError(f"r_nom must lie strictly between 0 and 1, got r_nom = {r_nom!r}")
    return Fraction(repr(r))


def _sorted_scores(val_scores) -> np.ndarray:
    s = np.asarray(val_scores, dtype=np.float64).ravel()
    if s.size == 0:
        raise ConformalError("no validation scores: S_val is empty")
    bad = np.flatnonzero(~np.isfinite(s))
    if len(bad):
        raise ConformalError(f"validation scores are not finite at positions {bad[:10].tolist()}")
    return np.sort(s)


def conformal_rank(n_val: int, r_nom) -> int:
    """ceil((n_val + 1) * R_nom), the 1-based rank of eq. 4 (may exceed n_val)."""
    return math.ceil((n_val + 1) * _check_r_nom(r_nom))


def empirical_rank(n_val: int, r_nom) -> int:
    """ceil(n_val * R_nom), the 1-based rank of the plain empirical quantile (1 <= rank <= n_val)."""
    return math.ceil(n_val * _check_r_nom(r_nom))


def _too_small(n_val: int, r_nom, rank: int) -> str:
    r = _check_r_nom(r_nom)
    need = math.ceil(r / (1 - r))  # smallest n_val with ceil((n_val+1) r) <= n_val
    return (f"n_val = {n_val} validation scores is too small for r_nom = {r_nom}: "
            f"ceil((n_val+1)*r_nom) = {rank} > n_val, so tau = +inf and nothing is flagged "
            f"(need n_val >= {need})")


def conformal_threshold(val_scores, r_nom) -> float:
    """Eq. 4: the ceil((n_val+1)*R_nom)-th smallest validation score (1-based), or +inf.

    +inf (with a ``UserWarning`` naming n_val and R_nom) when that rank exceeds n_val, i.e. when
    n_val < R_nom / (1 - R_nom): too few validation scores to certify that rate.
    """
    s = _sorted_scores(val_scores)
    rank = conformal_rank(len(s), r_nom)
    if rank > len(s):
        warnings.warn(_too_small(len(s), r_nom, rank), UserWarning, stacklevel=2)
        return math.inf
    return float(s[rank - 1])


def empirical_threshold(val_scores, r_nom) -> float:
    """The ceil(n_val*R_nom)-th smallest validation score (1-based): the plain empirical quantile."""
    s = _sorted_scores(val_scores)
    return float(s[empirical_rank(len(s), r_nom) - 1])


class ConformalThreshold:
    """Anomaly threshold fitted on nominal validation scores; ``predict`` flags score > tau_.

    Parameters
    ----------
    confidence_level : R_nom, the nominal success rate the threshold reproduces (0.65 is the
        paper's hybrid policy's nominal success, section 5).
    method : "conformal" (eq. 4) or "empirical" (plain quantile).

    Fitted: ``tau_`` (float, may be +inf), ``rank_`` (1-based rank used, None when tau_ = +inf),
    ``n_val_``.
    """

    def __init__(self, confidence_level: float = 0.65, method: str = "conformal"):
        self.confidence_level = confidence_level
        self.method = method

    def conformalize(self, val_scores) -> "ConformalThreshold":
        if self.method not in THRESHOLDS:
            raise ConformalError(f"method must be one of {', '.join(THRESHOLDS)}, got {self.method!r}")
        s = _sorted_scores(val_scores)
        n = len(s)
        if self.method == "conformal":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # re-raised below with this caller's stack
                tau = conformal_threshold(s, self.confidence_level)
            rank = conformal_rank(n, self.confidence_level)
            if math.isinf(tau):
                warnings.warn(_too_small(n, self.confidence_level, rank), UserWarning, stacklevel=2)
                rank = None
        else:
            tau = empirical_threshold(s, self.confidence_level)
            rank = empirical_rank(n, self.confidence_level)
        self.tau_, self.rank_, self.n_val_ = tau, rank, n
        return self

    def predict(self, scores) -> np.ndarray:
        """Boolean array: True where score > tau_ (anomalous)."""
        if not hasattr(self, "tau_"):
            raise ConformalError("this ConformalThreshold is not fitted: call conformalize(val_scores)")
        return np.asarray(scores, dtype=np.float64) > self.tau_


def conformal_pvalues(val_scores, scores) -> np.ndarray:
    """(n,) split-conformal p-values of ``scores`` against the calibration scores S_val:
    p_i = (1 + #{s in S_val : s >= s_i}) / (|S_val| + 1). Higher score (more anomalous) -> smaller
    p; a nominal score's p is (super-)uniform on [0, 1]."""
    v = _sorted_scores(val_scores)                                      # (n_val,) ascending
    s = np.asarray(scores, dtype=np.float64).ravel()
    if s.size and not np.all(np.isfinite(s)):
        raise ConformalError("scores must be finite")
    at_least = v.size - np.searchsorted(v, s, side="left")              # (n,) #{v >= s_i}
    return (1.0 + at_least) / (v.size + 1.0)


def graded_success(pvalues, r_nom) -> np.ndarray:
    """(n,) per-edit success implied by conformal p-values: a ramp centred on the binary count's step.

    With alpha = 1 - R_nom and w = min(alpha, 1 - alpha): clip((p - alpha + w) / (2 w), 0, 1). The
    binary count is the step 1[p > alpha]; on nominal data (p uniform) both average to R_nom, but the
    ramp tells an edit just past tau from one far outside S_val.
    """
    alpha = 1.0 - float(_check_r_nom(r_nom))
    w = min(alpha, 1.0 - alpha)
    p = np.asarray(pvalues, dtype=np.float64)
    if w <= 0:  # R_nom = 0 or 1: the step itself
        return (p > alpha).astype(np.float64)
    return np.clip((p - alpha + w) / (2.0 * w), 0.0, 1.0)

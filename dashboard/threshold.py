"""The Threshold panel's state: R_nom -> tau (eq. 4) -> anomaly flags, predictions and metrics.

:class:`ThresholdState` re-conformalizes the core's :class:`~roboart.core.detector.Detector` on a
policy's cached S_val scores at every move of the slider (no embedding is scored again): tau,
predicted success with Wilson intervals, the ranking and, with a truth file, Spearman rho and the
mean absolute error. :func:`true_ranks` and :func:`predicted_ranks` feed the paper's figure 6.
An unknown R_nom (no usable run configuration) predicts nothing until the user chooses one.
"""
from __future__ import annotations

import math
import time
import warnings
from typing import Any, Sequence

import numpy as np

from roboart.core.evaluate import average_ranks

from .policydata import NOMINAL, PolicyData

SLIDER = "dashboard slider"  # r_nom_source of a value the user chose


class ThresholdState:
    """R_nom -> tau -> flags, predictions, ranking and metrics for one policy (recomputed on set)."""

    def __init__(self, data: PolicyData, r_nom: float | None = None, threshold: str | None = None,
                 r_nom_source: str | None = None) -> None:
        from roboart.core.detector import Detector

        self.data = data
        r = data.r_nom if r_nom is None else r_nom
        self.r_nom: float | None = None if r is None else float(r)
        # where R_nom came from ("config scoring.r_nom", "dashboard slider", ...) or why it is unknown
        self.r_nom_source: str = data.r_nom_source if r_nom is None else (r_nom_source or SLIDER)
        self.detector = Detector(score=data.score_name, k=data.k, n_nom=data.n_nom, seed=data.seed,
                                 threshold=data.threshold if threshold is None else threshold)
        self.tau: float = math.inf
        self.warning: str | None = None
        self.predictions: Any = None  # roboart.core.predict.Predictions; None while R_nom is unknown
        self.metrics: dict[str, Any] | None = None  # evaluate(): {"spearman", "mean_abs_error", "per_factor"}
        self.history: list[tuple[float, float, float]] = []  # (unix time, r_nom, tau)
        self.recompute()

    @property
    def threshold(self) -> str:
        """The threshold rule: "conformal" (eq. 4) or "empirical" (the plain quantile)."""
        return self.detector.threshold

    @property
    def quantile_level(self) -> float | None:
        """The quantile level of eq. 4, ceil((n_val + 1) R_nom) / n_val (> 1 means tau = +inf)."""
        from roboart.core.conformal import conformal_rank, empirical_rank

        if self.r_nom is None:
            return None
        n = len(self.data.val_scores)
        rank = (empirical_rank if self.threshold == "empirical" else conformal_rank)(n, self.r_nom)
        return rank / max(n, 1)

    def set_threshold(self, threshold: str) -> bool:
        from roboart.core.conformal import THRESHOLDS

        if threshold not in THRESHOLDS:
            raise ValueError(f"unknown threshold {threshold!r}; expected one of {', '.join(THRESHOLDS)}")
        if threshold == self.threshold:
            return False
        self.detector.set_params(threshold=threshold)
        self.recompute()
        return True

    def set_r_nom(self, r_nom: float) -> bool:
        """Move the slider; returns True when something changed (and was recomputed)."""
        r_nom = float(r_nom)
        if not 0.0 < r_nom < 1.0:
            raise ValueError(f"R_nom must lie in (0, 1), got {r_nom}")
        if r_nom == self.r_nom and self.predictions is not None:
            return False
        self.r_nom, self.r_nom_source = r_nom, SLIDER
        self.recompute()
        return True

    def recompute(self) -> None:
        self.metrics = None
        if self.r_nom is None:  # nothing to threshold with: no invented R_nom
            self.tau, self.warning, self.predictions = math.inf, None, None
            return
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.detector.conformalize_scores(self.data.val_scores, self.r_nom)  # cached S_val scores
        self.tau = self.detector.tau_
        self.warning = str(caught[-1].message) if caught else None
        if self.data.truth_error:  # a truth file that is not valid: said on the page, not a crash
            self.warning = "; ".join(w for w in (self.warning, self.data.truth_error) if w)
        scores = {name: f.scores for name, f in self.data.factors.items()}
        discarded = {name: f.n_discarded for name, f in self.data.factors.items()}
        self.predictions = self.detector.predict_scores(scores, discarded)
        truth = self.data.truth
        if truth and truth.get("factors"):
            from roboart.core.evaluate import evaluate

            pred = self.predictions_json()
            common = [f for f in pred["ranking"] if f in truth["factors"]]
            if len(common) >= 2:
                pred = dict(pred, factors={f: pred["factors"][f] for f in common},
                            ranking=[f for f in pred["ranking"] if f in common])
                from roboart.core.errors import RoboartError

                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # constant inputs make rho nan: shown as "n/a"
                        self.metrics = evaluate(pred, {"factors": {f: truth["factors"][f] for f in common}},
                                                intervals=False)  # the slider redraws: no bootstrap per move
                except RoboartError as exc:  # a malformed truth file: predictions still shown
                    self.warning = f"truth file not usable: {exc}"
        self.history.append((time.time(), self.r_nom, self.tau))

    def predictions_json(self) -> dict[str, Any]:
        """The CLI's pred.json schema (``roboart predict``) for the current threshold."""
        return self.predictions.to_json(extra={"r_nom": self.r_nom, "r_nom_source": self.r_nom_source,
                                               "k": self.data.k, "n_val": int(len(self.data.val_scores)),
                                               "score": self.data.score_name, "threshold": self.threshold})

    @property
    def ranking(self) -> list[str]:
        return [] if self.predictions is None else list(self.predictions.ranking)

    def flags(self, factor: str) -> np.ndarray:
        """(n,) bool: which kept edits of ``factor`` score above tau (anomalous)."""
        if factor == NOMINAL:
            return np.zeros(len(self.data.nominal_ids), dtype=bool)
        return self.data.factors[factor].scores > self.tau

    def is_flagged(self, factor: str, obs_id: str) -> bool:
        s = self.data.score(factor, obs_id)
        return s is not None and s > self.tau

    def rows(self) -> list[dict[str, Any]]:
        """One row per factor, most adverse first: what the Threshold panel's table shows."""
        if self.predictions is None:
            return []
        truth = (self.data.truth or {}).get("factors", {})
        out = []
        for rank, name in enumerate(list(self.ranking) + list(self.predictions.unranked), 1):
            fp = self.predictions.factors[name]
            t = truth.get(name, {})
            out.append({"rank": rank if not fp.empty else None, "factor": name, "anomaly_rate": fp.anomaly_rate,
                        "predicted_success": fp.predicted_success, "ci_low": fp.ci_low, "ci_high": fp.ci_high,
                        "n_kept": fp.n_kept, "n_discarded": fp.n_discarded,
                        "true_success": t.get("success_rate"), "trials": t.get("trials")})
        return out


def true_ranks(truth: dict[str, Any], factors: Sequence[str]) -> dict[str, float]:
    """Rank 1 = lowest true success (most adverse), ties averaged (as Spearman does)."""
    names = [f for f in factors if f in truth.get("factors", {})]
    vals = [truth["factors"][f]["success_rate"] for f in names]
    return dict(zip(names, average_ranks(vals).tolist()))


def predicted_ranks(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    names = [r["factor"] for r in rows]
    return dict(zip(names, average_ranks([r["predicted_success"] for r in rows]).tolist()))

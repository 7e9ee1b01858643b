"""Predicted success per factor from anomaly scores (paper eq. 1, 3 and Algorithm 1).

For factor f with edited observations S_f (those the critic kept), alpha_f = |{s > tau}| / |S_f|
and the predicted success is 1 - alpha_f. Its uncertainty is the Wilson score interval of a
binomial proportion (``ci_level`` 0.95 by default): it stays inside [0, 1] and behaves at 0 and
n successes, unlike the normal (Wald) interval. The interval covers only the binomial noise of a
finite S_f, not the edit-realism or anomaly-to-failure gaps (paper section 5.3).

A factor whose edits were all discarded (n_kept = 0) has no prediction: ``predicted_success`` and
the interval are None and ``empty`` is True; it is listed in ``unranked``, not in ``ranking``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import RoboartError


class PredictionError(RoboartError):
    """Bad input to the prediction: non-finite scores, a bad level or count."""


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion successes/n at confidence ``level``.

    The floats of ``scipy.stats.binomtest(successes, n).proportion_ci(level, method="wilson")``
    (computed here, without importing scipy for the usual levels); n = 0 gives the uninformative (0.0, 1.0).
    """
    if not (0.0 < float(level) < 1.0):
        raise PredictionError(f"ci_level must lie strictly between 0 and 1, got {level!r}")
    if n < 0 or successes < 0 or successes > n:
        raise PredictionError(f"need 0 <= successes <= n, got successes = {successes}, n = {n}")
    if n == 0:
        return 0.0, 1.0
    return _wilson(int(successes), int(n), float(level))


# scipy.special.ndtri(0.5 + level / 2) for the usual levels, as scipy computes it (a test compares):
# with these an interval needs no scipy import (scipy.stats costs about a second of every CLI
# start, most of a cached run); another level asks scipy.
NORMAL_QUANTILES = {0.8: 1.2815515655446004, 0.9: 1.6448536269514722, 0.95: 1.959963984540054,
                    0.98: 2.3263478740408408, 0.99: 2.5758293035489004, 0.999: 3.2905267314919255}


@functools.lru_cache(maxsize=4096)
def _wilson(successes: int, n: int, level: float) -> tuple[float, float]:
    # scipy.stats.binomtest(successes, n).proportion_ci(level, method="wilson"), operation for
    # operation (scipy/stats/_binomtest.py, _binom_wilson_conf_int), so the floats are the same
    z = NORMAL_QUANTILES.get(level)
    if z is None:
        from scipy.special import ndtri

        z = ndtri(0.5 + 0.5 * level)
    p = successes / n
    denom = 2 * (n + z ** 2)
    center = (2 * n * p + z ** 2) / denom
    delta = z / denom * math.sqrt(4 * n * p * (1 - p) + z ** 2)
    # exact ends: rounding must not exclude the observed 0 or 1
    low = 0.0 if successes == 0 else max(0.0, float(center - delta))
    high = 1.0 if successes == n else min(1.0, float(center + delta))
    return low, high


@dataclass
class FactorPrediction:
    """One factor's prediction: n_kept edited observations scored, n_anomalous of them above tau.

    The None fields are None when the factor is ``empty`` (n_kept = 0).
    """

    n_anomalous: int
    anomaly_rate: float | None
    predicted_success: float | None
    ci_low: float | None
    ci_high: float | None
    n_kept: int
    n_discarded: int
    empty: bool = False  # True when n_kept == 0: no prediction possible

    def to_json(self) -> dict:
        """The pred.json entry. Its first key ``"n"`` repeats ``n_kept``: the schema's readers
        (``roboart evaluate``, saved runs) have always found the count there."""
        return {"n": self.n_kept, **asdict(self)}


@dataclass
class Predictions:
    """Predictions for all factors under one threshold tau (may be +inf)."""

    tau: float
    factors: dict[str, FactorPrediction]
    ranking: list[str]                       # most adverse (lowest predicted success) first
    unranked: list[str] = field(default_factory=list)  # factors with no observations
    ci_level: float = 0.95

    def to_json(self, extra: dict | None = None) -> dict:
        """A dict that ``json.dumps(..., allow_nan=False)`` accepts: the CLI's pred.json schema.

        ``tau`` = +inf is written as ``"tau": null`` with ``"tau_infinite": true`` (strict JSON has
        no infinity). ``extra`` adds keys such as ``r_nom``, ``k``, ``n_val``, ``score``; it may not
        replace ``tau``, ``factors`` or ``ranking``.
        """
        infinite = math.isinf(self.tau)
        out: dict = {"tau": None if infinite else float(self.tau), "tau_infinite": infinite}
        extra = dict(extra or {})
        clash = sorted(set(extra) & {"tau", "tau_infinite", "factors", "ranking", "unranked"})
        if clash:
            raise PredictionError(f"extra keys would overwrite prediction fields: {clash}")
        out.update(extra)
        out["ci_level"] = self.ci_level
        out["factors"] = {name: fp.to_json() for name, fp in self.factors.items()}
        out["ranking"] = list(self.ranking)
        out["unranked"] = list(self.unranked)
        return out


def predict_factors(tau: float, factor_scores: dict, discarded: dict | None = None,
                    ci_level: float = 0.95) -> Predictions:
    """alpha_f, 1 - alpha_f and its Wilson interval for every factor; the ranking, most adverse first.

    ``factor_scores``: name -> scores of the edited observations the critic kept.
    ``discarded``: name -> how many the critic rejected (a name absent from factor_scores is a
    factor whose edits were all rejected). Ties in predicted success rank by name.
    """
    tau = float(tau)
    if math.isnan(tau):
        raise PredictionError("tau is NaN")
    discarded = dict(discarded or {})
    for name, count in discarded.items():
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
            raise PredictionError(f"discarded count for factor {name!r} must be an integer >= 0, got {count!r}")
    names = list(factor_scores) + [nm for nm in discarded if nm not in factor_scores]  # input order
    factors: dict[str, FactorPrediction] = {}
    for name in names:
        s = np.asarray(factor_scores.get(name, []), dtype=np.float64).ravel()
        bad = np.flatnonzero(~np.isfinite(s))
        if len(bad):
            raise PredictionError(f"factor {name!r}: non-finite scores at positions {bad[:10].tolist()}")
        n = int(s.size)
        n_disc = int(discarded.get(name, 0))
        if n == 0:
            factors[name] = FactorPrediction(n_anomalous=0, anomaly_rate=None, predicted_success=None, ci_low=None,
                                             ci_high=None, n_kept=0, n_discarded=n_disc, empty=True)
            continue
        n_anom = int(np.count_nonzero(s > tau))
        low, high = wilson_interval(n - n_anom, n, ci_level)
        factors[name] = FactorPrediction(
            n_anomalous=n_anom, anomaly_rate=n_anom / n, predicted_success=(n - n_anom) / n,
            ci_low=low, ci_high=high, n_kept=n, n_discarded=n_disc,
        )
    ranked = [nm for nm in names if not factors[nm].empty]
    ranking = sorted(ranked, key=lambda nm: (factors[nm].predicted_success, nm))
    unranked = [nm for nm in names if factors[nm].empty]
    return Predictions(tau=tau, factors=factors, ranking=ranking, unranked=unranked, ci_level=float(ci_level))

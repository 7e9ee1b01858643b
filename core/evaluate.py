"""Predictions against real trials: Spearman rho, mean absolute error, and the ablation grid.

The paper (section 5.1, appendix D) judges a predictor by the Spearman rank correlation between
predicted and true success rates over the factors, and by the mean absolute difference of the
two. ``evaluate`` also reports what users of this field compare: Pearson's r, Kendall's tau-b and
SIMPLER's MMRV (mean maximum rank violation, Li et al. 2024: for each factor, the largest true-success
gap to a factor the prediction orders the other way, averaged; 0 = every pair ordered right, lower
is better), each with a 95% bootstrap interval over factors (``BOOTSTRAP`` resamples of the factors
with replacement, seeded; percentile interval), and the truth's **noise floor**: the mean absolute
error a perfect predictor would still have against truths of that many trials (the expected
``|Bin(n, p) / n - p|`` at each factor's measured rate p, exact), and the Spearman rho it would
reach (median over seeded binomial redraws of the truth). ``ablation_grid`` repeats the whole prediction over k x |S_nom| and ``format_ablation`` prints
it as appendix D's tables (rows |S_nom|, columns k).

Schemas: predictions as written by ``roboart predict`` (``{"factors": {NAME: {"predicted_success",
...}}}``); truth as ``{"factors": {NAME: {"success_rate", "trials", ...}}}``. A truth entry named
``nominal`` is not a factor and is ignored for ranking.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from .errors import RoboartError

NOMINAL = "nominal"


def truth_nominal_success(truth: dict | None) -> float | None:
    """Nominal success rate R_nom of a truth file, or None.

    The sample truth files keep it at the top level (``{"nominal": {...}, "factors": {...}}``); a
    ``factors.nominal`` entry is read too. Only a rate strictly inside (0, 1) can serve as R_nom.
    """
    if not truth:
        return None
    nom = truth.get(NOMINAL) or (truth.get("factors") or {}).get(NOMINAL) or {}
    r = nom.get("success_rate") if isinstance(nom, dict) else None
    return float(r) if isinstance(r, (int, float)) and 0 < r < 1 else None


class EvaluationError(RoboartError):
    """Malformed predictions or truth, or too few common factors to compare."""


# --------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------


def average_ranks(x) -> np.ndarray:
    """1-based ranks of finite x (smallest = 1), ties get the mean of their ranks (scipy's "average")."""
    from scipy.stats import rankdata  # here: scipy.stats costs about a second of every CLI start

    return rankdata(np.asarray(x, dtype=np.float64).ravel(), method="average")


def spearman(x, y) -> float:
    """Spearman rank correlation (ties averaged): ``scipy.stats.spearmanr(x, y)`` with checked input.

    NaN when either side is constant (the correlation is undefined), as scipy.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise EvaluationError(f"spearman: x has {x.size} values, y has {y.size}")
    if x.size < 2:
        raise EvaluationError(f"spearman needs at least 2 pairs, got {x.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise EvaluationError("spearman: values must be finite")
    if np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return math.nan  # scipy says the same, with a ConstantInputWarning
    from scipy.stats import spearmanr

    return float(np.clip(spearmanr(x, y).statistic, -1.0, 1.0))


def pearson(x, y) -> float:
    """Pearson's r (NaN when either side is constant)."""
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return math.nan
    return float(np.clip(np.corrcoef(x, y)[0, 1], -1.0, 1.0))


def kendall_tau(x, y) -> float:
    """Kendall's tau-b (ties on either side corrected, as ``scipy.stats.kendalltau``); NaN when constant."""
    return float(_kendall_rows(np.asarray(x, np.float64)[None], np.asarray(y, np.float64)[None])[0])


def mmrv(pred, true) -> float:
    """SIMPLER's mean maximum rank violation (module docstring): mean over factors i of
    max_j |true_i - true_j| * [pred orders (i, j) opposite to the truth]."""
    return float(_mmrv_rows(np.asarray(pred, np.float64)[None], np.asarray(true, np.float64)[None])[0])


def _kendall_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(B,) tau-b of each row pair of (B, n) arrays."""
    dx = np.sign(x[:, :, None] - x[:, None, :])
    dy = np.sign(y[:, :, None] - y[:, None, :])
    iu = np.triu_indices(x.shape[1], 1)
    dx, dy = dx[:, iu[0], iu[1]], dy[:, iu[0], iu[1]]
    num = (dx * dy).sum(1)
    den = np.sqrt((dx != 0).sum(1).astype(np.float64) * (dy != 0).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def _mmrv_rows(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(B,) MMRV of each row pair of (B, n) arrays (predicted, true)."""
    gap = np.abs(t[:, :, None] - t[:, None, :])
    wrong = (p[:, :, None] < p[:, None, :]) != (t[:, :, None] < t[:, None, :])
    return (gap * wrong).max(2).mean(1)


def _spearman_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata
    rx, ry = rankdata(x, axis=1), rankdata(y, axis=1)
    rx, ry = rx - rx.mean(1, keepdims=True), ry - ry.mean(1, keepdims=True)
    den = np.sqrt((rx * rx).sum(1) * (ry * ry).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (rx * ry).sum(1) / np.where(den > 0, den, 1.0), np.nan)


def _pearson_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x, y = x - x.mean(1, keepdims=True), y - y.mean(1, keepdims=True)
    den = np.sqrt((x * x).sum(1) * (y * y).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-12, (x * y).sum(1) / np.where(den > 1e-12, den, 1.0), np.nan)


BOOTSTRAP = 2000  # resamples of the factors for the intervals
METRICS = {"spearman": _spearman_rows, "pearson": _pearson_rows, "kendall_tau": _kendall_rows, "mmrv": _mmrv_rows,
           "mean_abs_error": lambda p, t: np.abs(p - t).mean(1)}


def bootstrap_intervals(pred, true, n_boot: int = BOOTSTRAP, seed: int = 0, level: float = 0.95) -> dict:
    """{metric: [lo, hi]}: percentile intervals over resamples of the factors (with replacement,
    seeded); a metric undefined in a resample (constant side) is left out of that one; None when
    fewer than 20 resamples define it."""
    p, t = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    idx = np.random.default_rng(seed).integers(0, len(p), size=(n_boot, len(p)))
    out = {}
    for name, fn in METRICS.items():
        v = fn(p[idx], t[idx])
        v = v[np.isfinite(v)]
        a = (1 - level) / 2
        out[name] = None if v.size < 20 else [float(np.quantile(v, a)), float(np.quantile(v, 1 - a))]
    return out


def noise_floor(true, trials, n_draws: int = 2000, seed: int = 0) -> dict:
    """What a perfect predictor (predicting each factor's true rate) would score against truths of
    ``trials`` trials each: the expected mean absolute error (exact binomial expectation at the
    measured rates) and the median Spearman rho over seeded redraws of the truth."""
    from scipy.stats import binom
    t = np.asarray(true, np.float64)
    n = np.asarray(trials, np.int64)
    errs = []
    for p, k in zip(t, n):
        x = np.arange(k + 1)
        errs.append(float((binom.pmf(x, k, p) * np.abs(x / k - p)).sum()))
    draws = np.random.default_rng(seed).binomial(n[None, :], t[None, :], size=(n_draws, len(t))) / n[None, :]
    rho = _spearman_rows(np.broadcast_to(t, draws.shape), draws)
    rho = rho[np.isfinite(rho)]
    return {"mean_abs_error": float(np.mean(errs)), "spearman": float(np.median(rho)) if rho.size else None,
            "trials": sorted({int(v) for v in n})}


def mean_abs_error(pred, true) -> float:
    """Mean of |pred - true|."""
    p = np.asarray(pred, dtype=np.float64).ravel()
    t = np.asarray(true, dtype=np.float64).ravel()
    if p.shape != t.shape or p.size == 0:
        raise EvaluationError(f"mean_abs_error: {p.size} predictions vs {t.size} true values")
    return float(np.mean(np.abs(p - t)))


# --------------------------------------------------------------------------------------------
# predictions vs truth
# --------------------------------------------------------------------------------------------


def agreement(pred, true) -> dict:
    """Spearman rho and mean absolute error of predicted against true success rates; both None with
    fewer than 2 factors, rho None when undefined (constant predictions)."""
    import math

    n = len(pred)
    if n < 2:
        return {"spearman": None, "mean_abs_error": None, "n_predicted": n}
    rho = spearman(pred, true)
    return {"spearman": rho if math.isfinite(rho) else None, "mean_abs_error": mean_abs_error(pred, true),
            "n_predicted": n}


def _factor_table(doc, what: str, key: str) -> dict:
    if not isinstance(doc, dict) or not isinstance(doc.get("factors"), dict):
        raise EvaluationError(f'{what}: expected an object with a "factors" object')
    out = {}
    for name, entry in doc["factors"].items():
        if not isinstance(entry, dict) or key not in entry:
            raise EvaluationError(f'{what}: factor {name!r} has no "{key}"')
        value = entry[key]
        if value is None:
            continue  # no prediction for this factor (all its edits discarded)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 <= value <= 1.0):
            raise EvaluationError(f'{what}: factor {name!r} "{key}" must be a number in [0, 1], got {value!r}')
        out[name] = float(value)
    return out


def evaluate(predictions: dict, truth: dict, intervals: bool = True) -> dict:
    """Spearman rho and mean absolute error over the factors present in both documents, and
    Pearson r, Kendall tau-b and MMRV; with ``intervals``, their bootstrap intervals over factors
    (``"intervals": {metric: [lo, hi]}``) and the truth's noise floor (``"noise_floor"``, from the
    truth's ``trials``; None when a factor lacks them).

    Returns ``{"spearman", "mean_abs_error", "pearson", "kendall_tau", "mmrv", "n_factors", "per_factor": {NAME: {
    "predicted_success", "true_success", "trials", "abs_error", "predicted_rank", "true_rank"}},
    "missing"}``. Ranks are 1-based, 1 = most adverse (lowest success), ties averaged.
    ``spearman`` is None when either side is constant. ``missing`` lists factors present in only
    one of the two (or without a prediction).
    """
    pred = _factor_table(predictions, "predictions", "predicted_success")
    true = _factor_table(truth, "truth", "success_rate")
    true.pop(NOMINAL, None)
    all_pred = set(predictions["factors"]) - {NOMINAL}
    all_true = set(truth["factors"]) - {NOMINAL}
    common = sorted(set(pred) & set(true))
    missing = sorted((all_pred | all_true) - set(common))
    if len(common) < 2:
        raise EvaluationError(
            f"need at least 2 factors in both predictions and truth, found {len(common)} "
            f"({', '.join(common) or 'none'}); missing from one side: {', '.join(missing) or 'none'}"
        )
    p = np.array([pred[n] for n in common])
    t = np.array([true[n] for n in common])
    p_rank, t_rank = average_ranks(p), average_ranks(t)
    rho = spearman(p, t)
    per_factor = {}
    for i, name in enumerate(common):
        trials = truth["factors"][name].get("trials")
        per_factor[name] = {
            "predicted_success": float(p[i]),
            "true_success": float(t[i]),
            "trials": trials,
            "abs_error": float(abs(p[i] - t[i])),
            "predicted_rank": float(p_rank[i]),
            "true_rank": float(t_rank[i]),
        }
    def defined(v: float) -> float | None:
        return None if math.isnan(v) else v

    out = {
        "spearman": defined(rho),
        "mean_abs_error": mean_abs_error(p, t),
        "pearson": defined(pearson(p, t)),
        "kendall_tau": defined(kendall_tau(p, t)),
        "mmrv": mmrv(p, t),
        "n_factors": len(common),
        "per_factor": per_factor,
        "missing": missing,
    }
    if intervals:
        out["intervals"] = bootstrap_intervals(p, t)
        trials = [truth["factors"][n].get("trials") for n in common]
        ok = all(isinstance(k, int) and not isinstance(k, bool) and k > 0 for k in trials)
        out["noise_floor"] = noise_floor(t, trials) if ok else None
    return out


# --------------------------------------------------------------------------------------------
# ablation over k x |S_nom| (appendix D)
# --------------------------------------------------------------------------------------------


def ablation_grid(nominal, val, factor_embeddings: dict, truth: dict, ks, n_noms, r_nom: float,
                  seed: int = 0, score: str = "knn-cosine", threshold: str = "conformal",
                  quiet: bool = True) -> list[dict]:
    """Spearman rho and mean absolute error for every (k, |S_nom|); infeasible cells are skipped.

    For each |S_nom| one seeded subsample of ``nominal`` is drawn (the same seed for every size)
    and searched once with the largest feasible k; each k then averages the first k distances, which
    is exactly what ``KNNScorer(k)`` scores. Rows: ``{"k", "n_nom", "spearman", "mean_abs_error",
    "tau"}``, or ``{"k", "n_nom", "skipped": reason}``.
    """
    from .detector import Detector
    from .progress import progress
    from .scoring import KNNScorer

    ks = [int(k) for k in ks]
    n_noms = [int(n) for n in n_noms]
    if not ks or not n_noms:
        raise EvaluationError("ablation needs at least one k and one |S_nom|")
    available = int(np.shape(nominal)[0])
    rows: list[dict] = []
    for n_nom in progress(n_noms, desc="ablation |S_nom|", quiet=quiet):
        if n_nom > available:
            rows += [{"k": k, "n_nom": n_nom, "skipped": f"|S_nom| = {n_nom} > {available} nominal rows"}
                     for k in ks]
            continue
        feasible = [k for k in ks if k <= n_nom]
        if not feasible:
            rows += [{"k": k, "n_nom": n_nom, "skipped": f"k = {k} > |S_nom| = {n_nom}"} for k in ks]
            continue
        kmax = max(feasible)
        fitted = Detector(score=score, k=kmax, n_nom=n_nom, threshold=threshold, seed=seed).fit(nominal)
        knn = isinstance(fitted.scorer_, KNNScorer)
        if knn:  # one search with the largest k serves every k
            val_d = fitted.scorer_.kneighbors(val, kmax)[0]                                    # (n_val, kmax)
            fac_d = {nm: fitted.scorer_.kneighbors(e, kmax)[0] for nm, e in factor_embeddings.items()}
        else:
            fixed_val = fitted.score_samples(val)                                             # (n_val,)
            fixed_fac = {nm: fitted.score_samples(e) for nm, e in factor_embeddings.items()}
        for k in ks:
            if k > n_nom:
                rows.append({"k": k, "n_nom": n_nom, "skipped": f"k = {k} > |S_nom| = {n_nom}"})
                continue
            if knn:  # the mean of the first k of kmax ascending distances = KNNScorer(k).score
                v = val_d[:, :k].mean(1)
                f = {nm: d[:, :k].mean(1) for nm, d in fac_d.items()}
            else:
                v, f = fixed_val, fixed_fac
            detector = Detector(score=score, k=k, n_nom=n_nom, threshold=threshold, seed=seed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # tau = +inf is reported in the row
                tau = detector.conformalize_scores(v, r_nom).tau_
            preds = detector.predict_scores(f).to_json()
            result = evaluate(preds, truth, intervals=False)
            rows.append({"k": k, "n_nom": n_nom, "spearman": result["spearman"],
                         "mean_abs_error": result["mean_abs_error"],
                         "tau": None if math.isinf(tau) else tau})
    return rows


def format_ablation(rows: list[dict]) -> str:
    """Two text tables like appendix D: rows |S_nom| (largest first), columns k; rho, then error."""
    ks = sorted({r["k"] for r in rows})
    n_noms = sorted({r["n_nom"] for r in rows}, reverse=True)
    cell = {(r["n_nom"], r["k"]): r for r in rows}

    def table(title: str, key: str, best) -> str:
        values = [r.get(key) for r in rows if "skipped" not in r and r.get(key) is not None]
        target = best(values) if values else None
        head = f"{'|S_nom|':>8} | " + " ".join(f"{'k=' + str(k):>8}" for k in ks)
        lines = [title, head, "-" * len(head)]
        for n in n_noms:
            parts = []
            for k in ks:
                r = cell.get((n, k))
                if r is None or "skipped" in r:
                    parts.append(f"{'-':>8}")
                elif r.get(key) is None:
                    parts.append(f"{'n/a':>8}")
                else:
                    mark = "*" if target is not None and r[key] == target else " "
                    parts.append(f"{r[key]:>7.2f}{mark}")
            lines.append(f"{n:>8} | " + " ".join(parts))
        return "\n".join(lines)

    return "\n\n".join([
        table("Spearman rho (higher is better; * = best)", "spearman", max),
        table("Average prediction error (lower is better; * = best)", "mean_abs_error", min),
    ]) + "\n(- = skipped: k > |S_nom| or |S_nom| larger than the nominal set; n/a = rho undefined)"

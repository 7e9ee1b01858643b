"""Spearman rho, mean absolute error, evaluate() and the ablation grid."""
import math

import numpy as np
import pytest
from scipy.stats import spearmanr

from roboart.core.evaluate import (
    EvaluationError,
    ablation_grid,
    average_ranks,
    evaluate,
    format_ablation,
    mean_abs_error,
    spearman,
)
from roboart.core.scoring import KNNScorer
from roboart.core.conformal import conformal_threshold
from roboart.core.predict import predict_factors


@pytest.mark.parametrize("seed", range(8))
def test_spearman_equals_scipy_with_ties(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 20))
    x = rng.integers(0, 4, n).astype(float)      # many ties
    y = rng.integers(0, 5, n) + 0.1 * rng.standard_normal(n) * (seed % 2)
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        x[0] += 1.0
    assert spearman(x, y) == pytest.approx(spearmanr(x, y)[0], abs=1e-12)


def test_spearman_constant_is_nan_and_sizes():
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    with pytest.raises(EvaluationError):
        spearman([1, 2], [1, 2, 3])
    with pytest.raises(EvaluationError):
        spearman([1], [1])


# (x, y, rho) as the hand-written rank correlation gave them before scipy computed it; None = constant side
SPEARMAN_PINNED = [
    ([1, 2, 3], [3, 2, 1], -1.0), ([1, 1, 1], [1, 2, 3], None), ([1, 2, 3], [5, 5, 5], None),
    ([1, 2], [2, 1], -1.0), ([2.0, 0.0], [1.0, 1.0], None), ([1, 2, 2, 3], [1, 3, 2, 2], 0.5),
    ([0.1, 0.5, 0.5, 0.9, 0.2], [0.2, 0.4, 0.6, 0.8, 0.1], 0.872081599272381),
    ([1.0, 3.0, 2.0, 1.0, 3.0, 2.0, 3.0], [-0.78, -1.81, 1.68, -0.22, 1.34, 0.42, 1.94], 0.32126980205784317),
    ([3.0, 1.0, 0.0, 2.0, 0.0, 0.0, 2.0, 2.0, 2.0, 3.0],
     [-0.37, -0.81, -0.34, 1.05, 0.89, -0.26, -1.25, 0.67, -1.45, -0.53], -0.3114644458202268),
    ([1.0, 3.0, 3.0, 3.0, 2.0, 3.0, 3.0, 1.0, 3.0], [0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 0.0, 2.0, 1.0], -0.0905075133749915),
    ([0.0, 0.0, 1.0, 2.0, 3.0, 2.0, 3.0, 2.0, 0.0, 2.0, 2.0, 2.0, 1.0],
     [0.0, 1.0, 0.0, 2.0, 0.0, 2.0, 1.0, 1.0, 0.0, 1.0, 2.0, 2.0, 1.0], 0.36166967464852723),
    ([0.0, 3.0, 1.0, 1.0, 3.0, 0.0], [-0.22, 0.37, 1.39, -1.34, -0.35, -0.16], 0.0),
]


@pytest.mark.parametrize("x,y,rho", SPEARMAN_PINNED)
def test_spearman_agrees_with_earlier_values(x, y, rho):
    got = spearman(x, y)
    if rho is None:
        assert math.isnan(got)
        assert evaluate({"factors": {f"f{i}": {"predicted_success": v / 4} for i, v in enumerate(x)}},
                        {"factors": {f"f{i}": {"success_rate": 0.5} for i in range(len(x))}})["spearman"] is None
    else:
        assert got == pytest.approx(rho, abs=1e-12)


def test_average_ranks_agrees_with_earlier_values():
    assert average_ranks([]).tolist() == [] and average_ranks([1.0]).tolist() == [1.0]
    assert average_ranks([3, 3, 3]).tolist() == [2.0, 2.0, 2.0]
    assert average_ranks([0.5, -1, 0.5, 2, -1, 0.5]).tolist() == [4.0, 1.5, 4.0, 6.0, 1.5, 4.0]
    assert average_ranks([[2, 1], [1, 3]]).tolist() == [3.0, 1.5, 1.5, 4.0]  # flattened, as before


def test_average_ranks_and_mae():
    np.testing.assert_array_equal(average_ranks([10, 20, 10, 5]), [2.5, 4, 2.5, 1])
    assert mean_abs_error([0.5, 0.8], [0.4, 1.0]) == pytest.approx(0.15)


PRED = {"tau": 0.3, "factors": {
    "a": {"predicted_success": 0.9}, "b": {"predicted_success": 0.4},
    "c": {"predicted_success": 0.6}, "d": {"predicted_success": None}, "e": {"predicted_success": 0.1}}}
TRUTH = {"factors": {
    "nominal": {"success_rate": 0.7, "trials": 100},
    "a": {"success_rate": 0.8, "trials": 50}, "b": {"success_rate": 0.2, "trials": 50},
    "c": {"success_rate": 0.5, "trials": 50}, "d": {"success_rate": 0.3, "trials": 50},
    "f": {"success_rate": 0.3, "trials": 50}}}


def test_evaluate_common_factors():
    r = evaluate(PRED, TRUTH)
    assert r["n_factors"] == 3 and set(r["per_factor"]) == {"a", "b", "c"}
    assert r["missing"] == ["d", "e", "f"]
    assert r["spearman"] == pytest.approx(1.0)
    assert r["mean_abs_error"] == pytest.approx((0.1 + 0.2 + 0.1) / 3)
    b = r["per_factor"]["b"]
    assert b == {"predicted_success": 0.4, "true_success": 0.2, "trials": 50,
                 "abs_error": pytest.approx(0.2), "predicted_rank": 1.0, "true_rank": 1.0}


def test_evaluate_errors():
    with pytest.raises(EvaluationError, match="at least 2"):
        evaluate({"factors": {"a": {"predicted_success": 0.5}}}, TRUTH)
    with pytest.raises(EvaluationError, match='"factors"'):
        evaluate({"tau": 1}, TRUTH)
    with pytest.raises(EvaluationError, match="'a' has no \"success_rate\""):
        evaluate(PRED, {"factors": {"a": {"rate": 0.5}}})
    with pytest.raises(EvaluationError, match=r"\[0, 1\]"):
        evaluate(PRED, {"factors": {"a": {"success_rate": 7}, "b": {"success_rate": 0.1}}})


def _synthetic(seed=0, dim=12):
    """Factors shifted further from nominal fail more: a predictor with something to find."""
    rng = np.random.default_rng(seed)
    nominal = rng.standard_normal((400, dim)).astype(np.float32) + 2.0
    val = rng.standard_normal((80, dim)).astype(np.float32) + 2.0
    shifts = {"f0": 0.0, "f1": 0.5, "f2": 1.0, "f3": 2.0}
    factors = {n: (rng.standard_normal((60, dim)) + 2.0 + s * rng.standard_normal(dim)).astype(np.float32)
               for n, s in shifts.items()}
    truth = {"factors": {n: {"success_rate": 0.7 - 0.15 * i, "trials": 50} for i, n in enumerate(shifts)}}
    return nominal, val, factors, truth


def test_ablation_grid_matches_direct_pipeline_and_skips():
    nominal, val, factors, truth = _synthetic()
    rows = ablation_grid(nominal, val, factors, truth, ks=[1, 5, 300], n_noms=[100, 250, 1000], r_nom=0.7, seed=3)
    skipped = {(r["k"], r["n_nom"]) for r in rows if "skipped" in r}
    assert skipped == {(300, 100), (300, 250), (1, 1000), (5, 1000), (300, 1000)}
    assert len(rows) == 9
    # every computed cell equals the plain pipeline with that k and |S_nom|
    for r in rows:
        if "skipped" in r:
            continue
        s = KNNScorer(k=r["k"], n_nom=r["n_nom"], seed=3).fit(nominal)
        tau = conformal_threshold(s.score(val), 0.7)
        pred = predict_factors(tau, {n: s.score(e) for n, e in factors.items()}).to_json()
        ref = evaluate(pred, truth)
        assert r["spearman"] == ref["spearman"] and r["mean_abs_error"] == pytest.approx(ref["mean_abs_error"])
    text = format_ablation(rows)
    assert "Spearman rho" in text and "Average prediction error" in text
    lines = text.splitlines()
    assert lines[1].split(" | ")[1].split() == ["k=1", "k=5", "k=300"]
    assert [ln.split(" | ")[0].strip() for ln in lines[3:6]] == ["1000", "250", "100"]


def test_ablation_mahalanobis_and_euclidean_run():
    nominal, val, factors, truth = _synthetic(1)
    for score in ("mahalanobis", "knn-euclidean"):
        rows = ablation_grid(nominal, val, factors, truth, ks=[1, 5], n_noms=[200], r_nom=0.6, score=score)
        assert all("spearman" in r for r in rows)
        assert rows[0]["spearman"] is None or -1 <= rows[0]["spearman"] <= 1


def test_agreement_names_what_is_undefined():
    from roboart.core.evaluate import agreement

    a = agreement([0.1, 0.5, 0.9], [0.0, 0.6, 0.8])
    assert a["spearman"] == pytest.approx(1.0) and a["mean_abs_error"] == pytest.approx(0.1) and a["n_predicted"] == 3
    assert agreement([0.0, 0.0, 0.0], [0.1, 0.5, 0.2])["spearman"] is None  # constant predictions
    assert agreement([0.3], [0.2]) == {"spearman": None, "mean_abs_error": None, "n_predicted": 1}


def test_pearson_kendall_and_mmrv_match_their_definitions():
    import scipy.stats as st

    from roboart.core.evaluate import kendall_tau, mmrv, pearson
    rng = np.random.default_rng(3)
    p, t = rng.random(12), rng.random(12)
    p[3] = p[4]  # a tie: tau-b corrects for it as scipy does
    assert kendall_tau(p, t) == pytest.approx(st.kendalltau(p, t).statistic)
    assert pearson(p, t) == pytest.approx(st.pearsonr(p, t).statistic)
    assert mmrv(t, t) == 0.0 and mmrv(t + 0.1, t) == 0.0  # every pair ordered right
    # one swapped pair (0.2 vs 0.6): factor 0's and factor 1's worst violation is 0.4, the others' 0
    assert mmrv([0.6, 0.2, 0.9], [0.2, 0.6, 0.9]) == pytest.approx((0.4 + 0.4 + 0.0) / 3)


def test_evaluate_reports_intervals_and_the_truths_noise_floor():
    from roboart.core.evaluate import evaluate
    rng = np.random.default_rng(0)
    true = rng.random(12)
    pred = np.clip(true + rng.normal(0, 0.1, 12), 0, 1)
    r = evaluate({"factors": {f"f{i}": {"predicted_success": float(v)} for i, v in enumerate(pred)}},
                 {"factors": {f"f{i}": {"success_rate": float(v), "trials": 50} for i, v in enumerate(true)}})
    for key in ("spearman", "pearson", "kendall_tau", "mmrv", "mean_abs_error"):
        lo, hi = r["intervals"][key]
        assert lo <= r[key] <= hi, key
    floor = r["noise_floor"]
    # a perfect predictor against 50-trial truths: E|Bin(50, p)/50 - p| ~ sqrt(2 p (1-p) / (50 pi))
    approx = np.mean(np.sqrt(2 * true * (1 - true) / (50 * np.pi)))
    assert floor["mean_abs_error"] == pytest.approx(approx, rel=0.15) and floor["trials"] == [50]
    assert 0.8 < floor["spearman"] <= 1.0
    no_trials = evaluate({"factors": {"a": {"predicted_success": 0.1}, "b": {"predicted_success": 0.9}}},
                         {"factors": {"a": {"success_rate": 0.2}, "b": {"success_rate": 0.8}}})
    assert no_trials["noise_floor"] is None

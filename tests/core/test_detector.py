"""The Detector: score -> threshold -> predictions, equal to the chain it composes."""
import math
import warnings

import numpy as np
import pytest

from roboart.core.conformal import THRESHOLDS, ConformalError, ConformalThreshold
from roboart.core.detector import Detector, NotFittedError
from roboart.core.predict import Predictions, predict_factors
from roboart.core.scoring import SCORES, ScoringError, make_scorer


def _data(seed=0, n_nom=200, n_val=60, d=16):
    rng = np.random.default_rng(seed)
    center = rng.normal(size=d)
    nominal = (center + rng.normal(size=(n_nom, d))).astype(np.float32)          # (N, D)
    val = (center + rng.normal(size=(n_val, d))).astype(np.float32)              # (n_val, D)
    factors = {f"f{i}": (center + (1 + 0.4 * i) * rng.normal(size=(30 + i, d))).astype(np.float32)
               for i in range(4)}                                                # name -> (n_f, D)
    return nominal, val, factors


@pytest.mark.parametrize("score", SCORES)
@pytest.mark.parametrize("threshold", THRESHOLDS)
@pytest.mark.parametrize("n_nom", [None, 120])
def test_detector_equals_the_chain_it_composes(score, threshold, n_nom):
    nominal, val, factors = _data()
    r_nom, k, seed = 0.7, 4, 3
    det = Detector(score=score, k=k, n_nom=n_nom, threshold=threshold, seed=seed, ci_level=0.9)
    assert det.fit(nominal) is det and det.conformalize(val, r_nom) is det
    # the old chain: scorer, ConformalThreshold, predict_factors
    scorer = make_scorer(score, k, n_nom, seed).fit(nominal)
    val_scores = scorer.score(val)
    thr = ConformalThreshold(r_nom, method=threshold).conformalize(val_scores)
    old = predict_factors(thr.tau_, {n: scorer.score(X) for n, X in factors.items()}, {"f1": 2, "gone": 5},
                          ci_level=0.9)
    new = det.predict(factors, discarded={"f1": 2, "gone": 5})
    assert isinstance(new, Predictions)
    np.testing.assert_array_equal(det.score_samples(val), val_scores)
    np.testing.assert_array_equal(det.val_scores_, val_scores)
    assert (det.tau_, det.rank_, det.n_val_, det.r_nom_) == (thr.tau_, thr.rank_, len(val), r_nom)
    assert det.val_anomaly_rate_ == float(np.mean(val_scores > thr.tau_))
    assert (det.n_nom_, det.dim_) == (scorer.n_nom_, scorer.dim_)
    assert new.to_json() == old.to_json()
    assert new.ranking == old.ranking and new.unranked == ["gone"]
    # the same from scores computed earlier, on a detector that was never fitted
    again = Detector(score=score, k=k, n_nom=n_nom, threshold=threshold, seed=seed, ci_level=0.9)
    again.conformalize_scores(val_scores, r_nom)
    scores = {n: det.score_samples(X) for n, X in factors.items()}
    assert again.predict_scores(scores, {"f1": 2, "gone": 5}).to_json() == old.to_json()


def test_one_score_per_row_higher_is_more_anomalous():
    nominal, val, factors = _data(1)
    det = Detector(k=3).fit(nominal)
    s = det.score_samples(factors["f3"])
    assert s.shape == (len(factors["f3"]),) and s.dtype == np.float64
    assert np.median(s) > np.median(det.score_samples(val))  # the widest factor is the most anomalous
    assert det.score_samples(np.zeros((0, nominal.shape[1]), np.float32)).shape == (0,)


def test_re_conformalizing_cached_scores_moves_tau_like_a_fresh_detector():
    nominal, val, factors = _data(2)
    det = Detector(k=5).fit(nominal).conformalize(val, 0.5)
    cached = det.val_scores_
    for r in (0.3, 0.6, 0.9):
        det.conformalize_scores(cached, r)
        fresh = Detector(k=5).fit(nominal).conformalize(val, r)
        assert (det.tau_, det.rank_, det.r_nom_) == (fresh.tau_, fresh.rank_, r)
        assert det.tau_ == np.sort(cached)[math.ceil((len(cached) + 1) * r) - 1]
    det.set_params(threshold="empirical").conformalize_scores(cached, 0.6)
    assert det.tau_ == np.sort(cached)[math.ceil(len(cached) * 0.6) - 1]


def test_not_fitted_errors_name_the_missing_step():
    nominal, val, factors = _data(3)
    det = Detector()
    with pytest.raises(NotFittedError, match=r"fit\(nominal_embeddings\)"):
        det.score_samples(val)
    with pytest.raises(NotFittedError, match="fit"):
        det.conformalize(val, 0.7)
    with pytest.raises(NotFittedError, match=r"conformalize\(val_embeddings, r_nom\)"):
        det.predict_scores({"f0": [0.1, 0.2]})
    det.fit(nominal)
    with pytest.raises(NotFittedError, match="conformalize"):
        det.predict(factors)
    assert not hasattr(det, "tau_")


def test_infinite_tau_flags_nothing_and_warns():
    nominal, _, factors = _data(4)
    val = nominal[:5] + 0.1  # n_val = 5: ceil(6 * 0.9) = 6 > 5
    det = Detector(k=3).fit(nominal)
    with pytest.warns(UserWarning, match="too small"):
        det.conformalize(val, 0.9)
    assert math.isinf(det.tau_) and det.rank_ is None and det.val_anomaly_rate_ == 0.0
    pred = det.predict(factors)
    assert math.isinf(pred.tau)
    assert all(fp.n_anomalous == 0 and fp.predicted_success == 1.0 for fp in pred.factors.values())
    doc = pred.to_json()
    assert doc["tau"] is None and doc["tau_infinite"] is True


def test_empty_validation_set_gives_infinite_tau_with_a_warning():
    det = Detector()
    with pytest.warns(UserWarning, match="S_val is empty"):
        det.conformalize_scores(np.zeros(0), 0.7)
    assert math.isinf(det.tau_) and det.n_val_ == 0 and det.val_anomaly_rate_ is None
    assert det.predict_scores({"f": [0.5, 2.0]}).factors["f"].predicted_success == 1.0


def test_bad_parameters_are_refused_where_they_are_used():
    nominal, val, _ = _data(5)
    with pytest.raises(ScoringError, match="unknown score"):
        Detector(score="faiss").fit(nominal)
    with pytest.raises(ConformalError, match="method must be one of conformal, empirical"):
        Detector(threshold="mapie").fit(nominal).conformalize(val, 0.7)
    with pytest.raises(ConformalError, match="threshold must be one of"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Detector(threshold="mapie").conformalize_scores([], 0.7)
    with pytest.raises(ConformalError, match="strictly between 0 and 1"):
        Detector().conformalize_scores([0.1, 0.2], 1.0)
    with pytest.raises(ValueError, match="no parameter"):  # scikit-learn's error for an unknown name
        Detector().set_params(alpha=0.1)


def test_params_in_init_like_scikit_learn():
    det = Detector(score="knn-euclidean", k=7, n_nom=50, threshold="empirical", seed=2, ci_level=0.8)
    assert det.get_params() == {"score": "knn-euclidean", "k": 7, "n_nom": 50, "threshold": "empirical",
                                "seed": 2, "ci_level": 0.8, "index": "auto", "index_params": None}
    assert repr(det).startswith("Detector(score='knn-euclidean', k=7")
    assert not [a for a in vars(det) if a.endswith("_")]  # nothing fitted by __init__



@pytest.mark.parametrize("check", ["check_get_params_invariance", "check_set_params",
                                   "check_parameters_default_constructible", "check_no_attributes_set_in_init",
                                   "check_estimator_repr"])
def test_scikit_learn_estimator_checks_that_apply(check):
    """The checks of sklearn.utils.estimator_checks about parameters (the rest assume fit(X, y) -> predict(X))."""
    from sklearn.utils import estimator_checks

    getattr(estimator_checks, check)("Detector", Detector(k=7, n_nom=4, index="exact"))


def test_clone_copies_parameters_and_nothing_fitted():
    from sklearn.base import clone

    nominal, val, factors = _data(5)
    det = Detector(k=3, threshold="empirical", index_params={"nprobe": 4}).fit(nominal).conformalize(val, 0.7)
    twin = clone(det)
    assert twin is not det and twin.get_params() == det.get_params() == det.get_params(deep=False)
    assert twin.index_params == {"nprobe": 4} and twin.index_params is not det.index_params  # deep-copied
    assert not [a for a in vars(twin) if a.endswith("_")]
    twin.fit(nominal).conformalize(val, 0.7)
    assert twin.tau_ == det.tau_
    assert twin.predict(factors).factors == det.predict(factors).factors
    assert clone(det).set_params(k=1).fit(nominal).score_samples(val).tolist() != det.score_samples(val).tolist()

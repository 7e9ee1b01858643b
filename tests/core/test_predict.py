"""Per-factor predictions: anomaly rates, Wilson intervals, ranking, JSON."""
import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest

from roboart.core.predict import FactorPrediction, PredictionError, Predictions, predict_factors, wilson_interval


@pytest.mark.parametrize("successes,n", [(0, 10), (3, 10), (10, 10), (65, 100), (1, 1), (499, 500)])
@pytest.mark.parametrize("level", [0.9, 0.95])
def test_wilson_matches_scipy(successes, n, level):
    ci = binomtest(successes, n).proportion_ci(confidence_level=level, method="wilson")
    low, high = wilson_interval(successes, n, level)
    assert low == pytest.approx(ci.low, abs=1e-12) and high == pytest.approx(ci.high, abs=1e-12)
    assert 0.0 <= low <= successes / n <= high <= 1.0


def test_wilson_edge_and_bad_input():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(PredictionError, match="ci_level"):
        wilson_interval(1, 2, 1.0)
    with pytest.raises(PredictionError, match="successes"):
        wilson_interval(3, 2)


def test_predict_factors_rates_ranking_and_counts():
    tau = 0.5
    scores = {
        "light_red": [0.1, 0.6, 0.7, 0.9],    # 3 of 4 anomalous -> success 0.25
        "laptop": [0.1, 0.2, 0.5, 0.6],       # 0.5 is not > tau -> 1 of 4 -> 0.75
        "candle": [0.6, 0.1, 0.2, 0.3],       # 1 of 4 -> 0.75, ties with laptop: by name
        "mat_red": np.array([0.51, 0.52]),    # 2 of 2 -> 0.0
    }
    p = predict_factors(tau, scores, discarded={"laptop": 2, "person": 5})
    assert p.ranking == ["mat_red", "light_red", "candle", "laptop"]
    assert p.unranked == ["person"]
    lr = p.factors["light_red"]
    assert (lr.n, lr.n_anomalous, lr.anomaly_rate, lr.predicted_success) == (4, 3, 0.75, 0.25)
    assert (lr.ci_low, lr.ci_high) == wilson_interval(1, 4, 0.95)
    assert p.factors["laptop"].n_discarded == 2 and p.factors["laptop"].n_kept == 4
    person = p.factors["person"]
    assert person.empty and person.n == 0 and person.predicted_success is None and person.n_discarded == 5


def test_infinite_tau_and_strict_json():
    p = predict_factors(math.inf, {"a": [1e30, 2.0], "b": []})
    doc = p.to_json({"r_nom": 0.65, "k": 5, "n_val": 3})
    text = json.dumps(doc, allow_nan=False)
    back = json.loads(text)
    assert back["tau"] is None and back["tau_infinite"] is True
    assert back["factors"]["a"]["predicted_success"] == 1.0
    assert back["factors"]["b"]["predicted_success"] is None and back["factors"]["b"]["empty"] is True
    assert back["ranking"] == ["a"] and back["r_nom"] == 0.65
    for key in ("n", "anomaly_rate", "predicted_success", "ci_low", "ci_high"):
        assert key in back["factors"]["a"]
    with pytest.raises(PredictionError, match="overwrite"):
        p.to_json({"ranking": []})


def test_finite_tau_json_and_types():
    p = predict_factors(np.float32(0.25), {"x": np.array([0.1, 0.3], np.float32)})
    assert isinstance(p, Predictions) and isinstance(p.factors["x"], FactorPrediction)
    doc = json.loads(json.dumps(p.to_json(), allow_nan=False))
    assert doc["tau"] == pytest.approx(0.25) and doc["tau_infinite"] is False
    assert doc["factors"]["x"]["n_anomalous"] == 1


def test_bad_prediction_input():
    with pytest.raises(PredictionError, match=r"'f'.*non-finite"):
        predict_factors(0.5, {"f": [0.1, np.nan]})
    with pytest.raises(PredictionError, match="NaN"):
        predict_factors(float("nan"), {"f": [0.1]})
    with pytest.raises(PredictionError, match="discarded"):
        predict_factors(0.5, {"f": [0.1]}, discarded={"f": -1})

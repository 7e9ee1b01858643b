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


# (successes, n, level, low, high) as the hand-written Wilson formula gave them before scipy computed it
WILSON_PINNED = [
    (0, 1, 0.8, 0.0, 0.6215524967746473), (0, 1, 0.95, 0.0, 0.7934506856227626),
    (1, 1, 0.95, 0.20654931437723745, 1.0), (1, 1, 0.99, 0.13097754328018585, 1.0),
    (1, 3, 0.8, 0.10577563612172286, 0.6788173521696517), (1, 3, 0.99, 0.04042662929608465, 0.855783984952333),
    (0, 10, 0.95, 0.0, 0.27753279986288915), (3, 10, 0.8, 0.15379917807596724, 0.5026282947602492),
    (3, 10, 0.95, 0.10779126740630104, 0.6032218525388545), (10, 10, 0.99, 0.6011459066950919, 1.0),
    (12, 37, 0.95, 0.19633266528144183, 0.48536332758027795), (36, 37, 0.8, 0.9138610487425546, 0.9918803951962057),
    (33, 100, 0.99, 0.2228113166758602, 0.45834371714751965), (50, 100, 0.95, 0.4038315303659957, 0.5961684696340044),
    (166, 500, 0.8, 0.30559829726274107, 0.3595017649162838), (499, 500, 0.95, 0.9887592932948532, 0.9996468636054407),
]


@pytest.mark.parametrize("successes,n,level,low,high", WILSON_PINNED)
def test_wilson_agrees_with_earlier_values(successes, n, level, low, high):
    got = wilson_interval(successes, n, level)
    assert got == pytest.approx((low, high), abs=1e-12)
    assert (successes > 0 or got[0] == 0.0) and (successes < n or got[1] == 1.0)  # exact ends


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
    assert (lr.n_kept, lr.n_anomalous, lr.anomaly_rate, lr.predicted_success) == (4, 3, 0.75, 0.25)
    assert (lr.ci_low, lr.ci_high) == wilson_interval(1, 4, 0.95)
    assert p.factors["laptop"].n_discarded == 2 and p.factors["laptop"].n_kept == 4
    person = p.factors["person"]
    assert person.empty and person.n_kept == 0 and person.predicted_success is None and person.n_discarded == 5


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

"""The threshold of eq. 4: exact ranks on hand-made cases, and its guarantee on random data."""
import math
import warnings

import numpy as np
import pytest

from roboart.core.conformal import (
    ConformalError,
    ConformalThreshold,
    conformal_rank,
    conformal_threshold,
    empirical_threshold,
)
from roboart.core.errors import RoboartError
from roboart.core.scoring import KNNScorer


def test_conformal_rank_exact_hand_made():
    scores = [0.5, 0.1, 0.4, 0.2, 0.3]           # sorted: 0.1 0.2 0.3 0.4 0.5
    # n_val = 5, R = 0.5: ceil(6 * 0.5) = 3 -> 3rd smallest
    assert conformal_threshold(scores, 0.5) == 0.3
    # R = 0.6: ceil(3.6) = 4 -> 0.4 ; R = 0.34: ceil(2.04) = 3 -> 0.3 ; R = 0.1: ceil(0.6) = 1 -> 0.1
    assert conformal_threshold(scores, 0.6) == 0.4
    assert conformal_threshold(scores, 0.34) == 0.3
    assert conformal_threshold(scores, 0.1) == 0.1
    # R = 0.8: ceil(4.8) = 5 -> the maximum; ties count once each
    assert conformal_threshold(scores, 0.8) == 0.5
    assert conformal_threshold([2.0, 1.0, 2.0, 2.0, 3.0], 0.5) == 2.0


def test_decimal_r_nom_is_not_rounded_up():
    # (99 + 1) * 0.65 is 65.00000000000001 in binary floating point; eq. 4 means 65.
    scores = np.arange(1, 100, dtype=float)     # 1..99
    assert conformal_rank(99, 0.65) == 65
    assert conformal_threshold(scores, 0.65) == 65.0
    assert empirical_threshold(np.arange(1, 101, dtype=float), 0.65) == 65.0  # ceil(100 * 0.65)


def test_infinite_tau_warns_with_both_numbers():
    with pytest.warns(UserWarning, match=r"n_val = 3 .*r_nom = 0.8"):
        assert math.isinf(conformal_threshold([1.0, 2.0, 3.0], 0.8))   # ceil(4 * 0.8) = 4 > 3
    with pytest.warns(UserWarning, match=r"n_val = 70"):
        t = ConformalThreshold(confidence_level=0.99).conformalize(np.arange(70.0))
    assert math.isinf(t.tau_) and t.rank_ is None and t.n_val_ == 70
    assert not t.predict([1e9, 1e300]).any()
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # the largest R_nom that still fits: no warning
        assert conformal_threshold([1.0, 2.0, 3.0], 0.75) == 3.0        # ceil(4 * 0.75) = 3


def test_empirical_threshold_convention():
    scores = np.array([0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.4, 0.6, 1.0])  # 0.1 .. 1.0
    assert empirical_threshold(scores, 0.65) == 0.7     # ceil(10 * 0.65) = 7
    assert np.mean(scores > empirical_threshold(scores, 0.65)) == pytest.approx(0.3)
    assert empirical_threshold(scores, 0.01) == 0.1     # ceil(0.1) = 1
    assert empirical_threshold(scores, 0.99) == 1.0     # never +inf
    t = ConformalThreshold(0.65, method="empirical").conformalize(scores)
    assert (t.tau_, t.rank_, t.n_val_) == (0.7, 7, 10)


def test_conformal_threshold_object():
    scores = np.arange(1.0, 20.0)                       # n = 19, R = 0.65: ceil(13) = 13
    t = ConformalThreshold(0.65).conformalize(scores)
    assert (t.tau_, t.rank_, t.n_val_) == (13.0, 13, 19)
    np.testing.assert_array_equal(t.predict([12.0, 13.0, 13.5]), [False, False, True])


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.2, 1.5, float("nan"), "0.5", True, None])
def test_r_nom_out_of_range_names_r_nom(bad):
    with pytest.raises(ConformalError, match="r_nom"):
        conformal_threshold([1.0, 2.0], bad)
    with pytest.raises(ConformalError, match="r_nom"):
        empirical_threshold([1.0, 2.0], bad)
    with pytest.raises(RoboartError, match="r_nom"):
        ConformalThreshold(bad).conformalize([1.0, 2.0])


def test_bad_scores_and_method():
    with pytest.raises(ConformalError, match="empty"):
        conformal_threshold([], 0.5)
    with pytest.raises(ConformalError, match=r"not finite at positions \[1\]"):
        conformal_threshold([1.0, np.nan], 0.5)
    with pytest.raises(ConformalError, match="method"):
        ConformalThreshold(0.5, method="mapie").conformalize([1.0])
    with pytest.raises(ConformalError, match="not fitted"):
        ConformalThreshold(0.5).predict([1.0])


@pytest.fixture()
def one_thread():
    """Hundreds of tiny products: threads only add barrier waits (badly so on a shared machine)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_unseen_nominal_exceedance_is_bounded(one_thread):
    """Over many seeded draws, P(unseen nominal score > tau) <= 1 - R_nom (+ sampling slack)."""
    rng = np.random.default_rng(12345)
    r_nom, n_val, n_test, draws = 0.65, 30, 200, 300
    exceed = []
    for _ in range(draws):
        dim = 6
        scale = rng.uniform(0.5, 2.0, dim)
        nominal = rng.standard_normal((150, dim)) * scale + 1.0
        val = rng.standard_normal((n_val, dim)) * scale + 1.0
        test = rng.standard_normal((n_test, dim)) * scale + 1.0
        scores = KNNScorer(k=3).fit(nominal.astype(np.float32)).score(np.vstack([val, test]).astype(np.float32))
        tau = conformal_threshold(scores[:n_val], r_nom)
        exceed.append(np.mean(scores[n_val:] > tau))
    exceed = np.asarray(exceed)
    mean, se = exceed.mean(), exceed.std(ddof=1) / math.sqrt(draws)
    # guarantee: E[exceedance] <= 1 - R_nom; and >= 1 - R_nom - 1/(n_val + 1) without ties
    assert mean <= (1 - r_nom) + 3 * se + 0.005, (mean, se)
    assert mean >= (1 - r_nom) - 1 / (n_val + 1) - 3 * se - 0.005, (mean, se)

"""The dashboard's plain state classes, without a browser."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from scipy.stats import rankdata, spearmanr
from sklearn.neighbors import NearestNeighbors

from roboart.dashboard.state import (EmbeddingMap, FactorData, JobRunner, PolicyData, ReviewItem, ReviewState,
                                     Selection, ThresholdState, average_ranks, nearest_on_ray, neighbours)


def _policy(rng, n_nom=50, n_val=40, n=30, d=8, shifts=(0.1, 0.5, 1.5), truth=True) -> PolicyData:
    center = rng.normal(size=d)
    nom = (center + 0.5 * rng.normal(size=(n_nom, d))).astype(np.float32)
    val_scores = rng.uniform(0.0, 1.0, n_val)
    factors = {}
    for i, s in enumerate(shifts):
        name = f"f{i}"
        emb = (center + (0.5 + s) * rng.normal(size=(n, d))).astype(np.float32)
        scores = np.clip(rng.normal(0.3 + s / 2, 0.2, n), 0, None)
        factors[name] = FactorData(name, [f"o{j}" for j in range(n)], scores, emb, n_discarded=i)
    t = {"factors": {f"f{i}": {"success_rate": 0.8 - 0.3 * i, "trials": 50} for i in range(len(shifts))}} if truth else None
    return PolicyData("p", [f"nom{j}" for j in range(n_nom)], nom, val_scores, factors, k=3, r_nom=0.6, truth=t)


def test_threshold_slider_recomputes_tau_predictions_ranking_and_metrics():
    rng = np.random.default_rng(0)
    data = _policy(rng)
    th = ThresholdState(data)
    n_val = len(data.val_scores)
    sorted_val = np.sort(data.val_scores)
    for r in (0.3, 0.6, 0.9):
        assert th.set_r_nom(r)
        rank = math.ceil((n_val + 1) * r)  # eq. 4, 1-based
        assert th.tau == pytest.approx(sorted_val[rank - 1])
        assert th.quantile_level == pytest.approx(rank / n_val)
        for name, f in data.factors.items():
            fp = th.predictions.factors[name]
            alpha = float(np.mean(f.scores > th.tau))
            assert fp.anomaly_rate == pytest.approx(alpha)
            assert fp.predicted_success == pytest.approx(1 - alpha)
            assert fp.ci_low <= fp.predicted_success <= fp.ci_high
            assert fp.n_discarded == f.n_discarded
            np.testing.assert_array_equal(th.flags(name), f.scores > th.tau)
        succ = {n: th.predictions.factors[n].predicted_success for n in data.factors}
        assert [succ[n] for n in th.ranking] == sorted(succ.values())  # most adverse first
        truth = [data.truth["factors"][n]["success_rate"] for n in data.factors]
        pred = [succ[n] for n in data.factors]
        rho = spearmanr(pred, truth).statistic
        if np.isfinite(rho):
            assert th.metrics["spearman"] == pytest.approx(rho)
        assert th.metrics["mean_abs_error"] == pytest.approx(np.mean(np.abs(np.subtract(pred, truth))))
    assert not th.set_r_nom(0.9)  # unchanged: nothing recomputed
    assert [h[1] for h in th.history][-3:] == [0.3, 0.6, 0.9]
    # a tau that grows with R_nom flags fewer edits
    th.set_r_nom(0.2)
    low = th.predictions.factors["f2"].anomaly_rate
    th.set_r_nom(0.95)
    assert th.predictions.factors["f2"].anomaly_rate <= low
    with pytest.raises(ValueError):
        th.set_r_nom(1.0)


def test_threshold_too_few_validation_scores_gives_infinite_tau_and_a_warning():
    rng = np.random.default_rng(1)
    data = _policy(rng, n_val=5, truth=False)
    th = ThresholdState(data, r_nom=0.9)  # ceil(6 * 0.9) = 6 > 5
    assert math.isinf(th.tau) and th.warning and "too small" in th.warning
    assert all(th.predictions.factors[n].predicted_success == 1.0 for n in data.factors)
    assert th.metrics is None
    assert th.predictions_json()["tau"] is None and th.predictions_json()["tau_infinite"]


def test_empirical_method_matches_plain_quantile():
    rng = np.random.default_rng(2)
    data = _policy(rng)
    th = ThresholdState(data, r_nom=0.6, threshold="empirical")
    rank = math.ceil(len(data.val_scores) * 0.6)
    assert th.tau == pytest.approx(np.sort(data.val_scores)[rank - 1])
    assert th.set_threshold("conformal")
    assert th.tau == pytest.approx(np.sort(data.val_scores)[math.ceil(41 * 0.6) - 1])


def test_average_ranks_equal_scipy():
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = rng.integers(0, 5, rng.integers(1, 12)).astype(float)
        np.testing.assert_allclose(average_ranks(v), rankdata(v))


def test_selection_from_a_clicked_point():
    rng = np.random.default_rng(4)
    data = _policy(rng)
    emap = EmbeddingMap(data).fit()
    assert emap.points.shape == (50 + 3 * 30, 3)
    assert emap.labels[0][0] == "nominal" and emap.labels[-1] == ("f2", "o29")
    target = 57
    p = emap.points[target].astype(np.float64)
    origin = p + np.array([0.0, 0.0, 5.0])
    # a ray from above, straight down through the point (tiny offset: a click is never exact)
    hit = emap.pick(origin + [1e-3, 0, 0], [0.0, 0.0, -1.0], max_distance=1e-2)
    on_ray = [i for i, q in enumerate(emap.points)
              if np.hypot(q[0] - p[0] - 1e-3, q[1] - p[1]) <= 1e-2 and q[2] < origin[2]]
    assert hit == emap.labels[target] or emap.labels.index(hit) in on_ray
    assert emap.pick(origin + [50.0, 0, 0], [0.0, 0.0, -1.0], max_distance=1e-2) is None  # a miss
    assert emap.pick(origin, [0.0, 0.0, 1.0], max_distance=1e-2) is None  # behind the camera
    sel = Selection()
    assert sel.select(factor=hit[0], obs_id=hit[1])
    assert (sel.factor, sel.obs_id) == hit
    assert not sel.select(factor=hit[0], obs_id=hit[1])
    # colours: by factor, and by flag with the threshold's flags
    th = ThresholdState(data)
    by_flag = emap.colors({f: th.flags(f) for f in data.factors}, mode="flag")
    i = emap.labels.index(("f2", "o0"))
    expected = (230, 30, 30) if th.flags("f2")[0] else (40, 170, 60)
    assert tuple(by_flag[i]) == expected
    by_factor = emap.colors(mode="factor")
    assert tuple(by_factor[0]) == (150, 150, 150)
    assert len({tuple(by_factor[emap.labels.index((f, "o0"))]) for f in data.factors}) == 3


def test_nearest_on_ray_picks_closest_to_the_ray():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    assert nearest_on_ray(pts, [1, 0, 10], [0, 0, -1], 0.1) == 1
    assert nearest_on_ray(pts, [0.05, 0.95, 10], [0, 0, -1], 0.1) == 2
    assert nearest_on_ray(pts, [5, 5, 10], [0, 0, -1], 0.1) is None


def test_neighbours_equal_sklearn_brute_force():
    rng = np.random.default_rng(5)
    data = _policy(rng)
    q = data.factors["f1"].embeddings[3]
    dist, ids = neighbours(data, q, k=4)
    nn = NearestNeighbors(n_neighbors=4, metric="cosine", algorithm="brute").fit(data.nominal_embeddings)
    d_ref, i_ref = nn.kneighbors(q[None])
    np.testing.assert_allclose(dist, d_ref[0], atol=1e-5)
    assert ids == [data.nominal_ids[i] for i in i_ref[0]]


def test_review_filters_navigation_and_overrides_win(synthetic_run):
    store = synthetic_run
    obs = store.observation_ids("edit")
    items = [ReviewItem(o, f, c) for f in ("light_red", "laptop") for o in obs for c in ("overhead", "wrist")]
    flagged = {("laptop", obs[0]), ("laptop", obs[2])}
    rv = ReviewState(store, items, lambda f, o: (f, o) in flagged)
    assert len(rv.visible) == len(items) and rv.current == items[0]
    assert rv.prev() == items[-1] and rv.next() == items[0] and rv.next() == items[1]
    rv.set_filters(rejected_only=True)
    assert rv.visible and all(not store.effective_decision(i.obs_id, i.factor, i.camera).accepted for i in rv.visible)
    # accept a rejected one: persisted as a human override that wins over the critic
    it = rv.current
    rv.accept(2)
    dec = store.effective_decision(it.obs_id, it.factor, it.camera)
    assert dec.accepted and dec.best == 2 and dec.source == "human"
    assert store.critic_decision(it.obs_id, it.factor, it.camera).accepted is False
    assert it not in rv.visible  # no longer rejected
    rv.set_filters(rejected_only=False, overridden_only=True)
    assert rv.visible == [it]
    rv.reject("bad edit")
    d2 = store.effective_decision(it.obs_id, it.factor, it.camera)
    assert not d2.accepted and d2.source == "human" and d2.reasoning == "bad edit"
    rv.choose(3)
    assert store.effective_decision(it.obs_id, it.factor, it.camera).best == 3
    assert len(store.overrides(obs_id=it.obs_id, factor=it.factor, camera=it.camera)) == 3
    rv.set_filters(overridden_only=False, flagged_only=True)
    assert {(i.factor, i.obs_id) for i in rv.visible} == flagged
    rv.set_filters(flagged_only=False, factor="light_red")
    assert {i.factor for i in rv.visible} == {"light_red"}
    assert rv.go_to(obs[4], "laptop", "wrist") and rv.current == ReviewItem(obs[4], "laptop", "wrist")
    rv.set_filters(rejected_only=True, factor=None)
    again = rv.current
    rv.reject("still bad")  # a human confirms the critic: still rejected, so still shown
    assert rv.current == again and store.effective_decision(again.obs_id, again.factor, again.camera).source == "human"


def test_job_runner_runs_in_background_with_progress():
    seen = []
    release = threading.Event()
    runner = JobRunner(on_change=lambda s: seen.append((s.state, round(s.progress, 2))))

    def job(on_progress):
        for i in range(1, 5):
            on_progress("edit", i, 4)
        release.wait(5)

    st = runner.submit("a", job)
    assert runner.submit("a", job) is st  # a second click while it runs does not run it twice
    time.sleep(0.05)
    assert runner.busy  # the caller (a GUI callback) returned at once
    release.set()
    assert runner.wait(5)
    assert st.state == "done" and st.progress == 1.0
    assert ("running", 0.5) in seen
    bad = runner.submit("b", lambda p: 1 / 0)
    runner.wait(5)
    assert bad.state == "failed" and "ZeroDivisionError" in bad.message


def test_embedding_map_for_very_high_dimensional_embeddings():
    """The diffusion policy's flattened tokens: PCA on a seeded coordinate subset, small memory."""
    rng = np.random.default_rng(6)
    data = _policy(rng, n_nom=30, n=10, d=EmbeddingMap.MAX_DIM + 500, truth=False)
    emap = EmbeddingMap(data).fit()
    assert emap.points.shape == (30 + 30, 3) and np.isfinite(emap.points).all()
    again = EmbeddingMap(data).fit()
    np.testing.assert_array_equal(emap.points, again.points)  # seeded: the same map every time

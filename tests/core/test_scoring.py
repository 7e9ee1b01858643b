"""kNN and Mahalanobis scores against scikit-learn's brute-force references."""
import numpy as np
import pytest
from sklearn.covariance import LedoitWolf, ShrunkCovariance
from sklearn.neighbors import NearestNeighbors

from roboart.core.errors import RoboartError
from roboart.core.scoring import SCORES, KNNScorer, MahalanobisScorer, ScoringError, make_scorer


def _data(n_nom, n_q, dim, seed=0, near=0):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n_nom, dim)).astype(np.float32)
    Q = rng.standard_normal((n_q, dim)).astype(np.float32)
    # some queries right next to nominal rows: the regime where cancellation would show
    Q[:near] = X[:near] + 0.01 * rng.standard_normal((near, dim)).astype(np.float32)
    return X, Q


def _sklearn(X, Q, k, metric):
    nn = NearestNeighbors(n_neighbors=k, metric=metric, algorithm="brute").fit(X.astype(np.float64))
    return nn.kneighbors(Q.astype(np.float64))


@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
@pytest.mark.parametrize("k,chunk_size", [(1, None), (5, None), (17, None), (1, 7), (5, 16), (17, 13)])
def test_knn_matches_sklearn_brute_force(metric, k, chunk_size):
    # chunked runs (blocks smaller than k, uneven last blocks) on fewer rows, to stay fast
    X, Q = _data(300 if chunk_size is None else 60, 60 if chunk_size is None else 20, 48, seed=k, near=10)
    scorer = KNNScorer(k=k, metric=metric, chunk_size=chunk_size).fit(X)
    dist, idx = scorer.kneighbors(Q)
    ref_d, ref_i = _sklearn(X, Q, k, metric)
    assert dist.dtype == np.float64 and dist.shape == (len(Q), k)
    np.testing.assert_allclose(dist, ref_d, atol=1e-5, rtol=1e-5 if metric == "euclidean" else 0)
    np.testing.assert_array_equal(idx, ref_i)
    np.testing.assert_allclose(scorer.score(Q), ref_d.mean(1), atol=1e-5)
    assert np.all(np.diff(dist, axis=1) >= 0)


@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_knn_many_nominal_blocks(metric):
    # 3-row blocks: 134 blocks per query block, so candidates are merged in rounds of 64
    X, Q = _data(400, 10, 8, seed=9)
    dist, idx = KNNScorer(k=7, metric=metric, chunk_size=3).fit(X).kneighbors(Q)
    ref_d, ref_i = _sklearn(X, Q, 7, metric)
    np.testing.assert_allclose(dist, ref_d, atol=1e-5)
    np.testing.assert_array_equal(idx, ref_i)


@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_knn_high_dimension_matches_sklearn(metric):
    X, Q = _data(40, 12, 120_000, seed=3, near=4)
    for k in (1, 10):
        dist, idx = KNNScorer(k=k, metric=metric).fit(X).kneighbors(Q)
        ref_d, ref_i = _sklearn(X, Q, k, metric)
        np.testing.assert_allclose(dist, ref_d, atol=1e-5, rtol=1e-5 if metric == "euclidean" else 0)
        np.testing.assert_array_equal(idx, ref_i)


def test_subsample_is_seeded_and_indexes_original_rows():
    X, Q = _data(200, 20, 16, seed=1)
    a = KNNScorer(k=3, n_nom=50, seed=4).fit(X)
    b = KNNScorer(k=3, n_nom=50, seed=4).fit(X)
    c = KNNScorer(k=3, n_nom=50, seed=5).fit(X)
    np.testing.assert_array_equal(a.nominal_index_, b.nominal_index_)
    assert not np.array_equal(a.nominal_index_, c.nominal_index_)
    assert a.n_nom_ == 50 and a.dim_ == 16 and len(np.unique(a.nominal_index_)) == 50
    dist, idx = a.kneighbors(Q)
    assert np.isin(idx, a.nominal_index_).all()
    ref_d, ref_i = _sklearn(X[a.nominal_index_], Q, 3, "cosine")
    np.testing.assert_array_equal(idx, a.nominal_index_[ref_i])
    np.testing.assert_allclose(dist, ref_d, atol=1e-5)


def test_memmap_and_float64_inputs(tmp_path):
    X, Q = _data(120, 10, 64, seed=2)
    np.save(tmp_path / "x.npy", X)
    mm = np.load(tmp_path / "x.npy", mmap_mode="r")
    ref = KNNScorer(k=4).fit(X).score(Q)
    np.testing.assert_allclose(KNNScorer(k=4).fit(mm).score(Q), ref, atol=1e-6)
    np.testing.assert_allclose(KNNScorer(k=4, chunk_size=9).fit(X.astype(np.float64)).score(Q.astype(np.float64)),
                               ref, atol=1e-5)


def test_self_distance_is_zero_and_duplicates_rank_first():
    X, _ = _data(30, 1, 8, seed=5)
    dist, idx = KNNScorer(k=1).fit(X).kneighbors(X)
    np.testing.assert_array_equal(idx[:, 0], np.arange(30))
    assert np.abs(dist).max() < 1e-6


# -- bad input -----------------------------------------------------------------------------


def test_k_larger_than_nominal_set():
    X, Q = _data(10, 3, 4)
    with pytest.raises(ScoringError, match=r"k = 11 .*\|S_nom\| = 10"):
        KNNScorer(k=11).fit(X)
    with pytest.raises(ScoringError, match=r"k = 6 .*\|S_nom\| = 5"):
        KNNScorer(k=6, n_nom=5).fit(X)
    with pytest.raises(ScoringError, match="k = 12"):
        KNNScorer(k=2).fit(X).kneighbors(Q, k=12)


def test_zero_norm_rows_are_named():
    X, Q = _data(10, 3, 4)
    X[[2, 7]] = 0.0
    with pytest.raises(ScoringError, match=r"zero-norm rows \[2, 7\]"):
        KNNScorer(k=1).fit(X)
    KNNScorer(k=1, metric="euclidean").fit(X)  # fine for euclidean
    Q[1] = 0.0
    X[[2, 7]] = 1.0
    with pytest.raises(ScoringError, match=r"query embeddings: zero-norm rows \[1\]"):
        KNNScorer(k=1).fit(X).score(Q)


def test_non_finite_rows_are_named():
    X, Q = _data(10, 3, 4)
    X[3, 1] = np.nan
    X[8, 0] = np.inf
    for metric in ("cosine", "euclidean"):
        with pytest.raises(ScoringError, match=r"non-finite.*\[3, 8\]"):
            KNNScorer(k=1, metric=metric).fit(X)
    with pytest.raises(ScoringError, match=r"non-finite.*\[3, 8\]"):
        MahalanobisScorer().fit(X)
    X[3, 1] = X[8, 0] = 1.0
    Q[2, 3] = -np.inf
    with pytest.raises(ScoringError, match=r"query embeddings: non-finite.*\[2\]"):
        KNNScorer(k=1).fit(X).score(Q)


def test_subsample_errors_name_original_rows():
    X, _ = _data(50, 1, 4)
    X[:] = 0.0  # every row bad: whichever are drawn, the message must use original row numbers
    scorer = KNNScorer(k=1, n_nom=5, seed=0)
    with pytest.raises(ScoringError) as err:
        scorer.fit(X)
    index = np.sort(np.random.default_rng(0).choice(50, 5, replace=False))
    assert str(index.tolist()).replace(" ", "") in str(err.value).replace(" ", "")


def test_dimension_mismatch_names_both_sizes():
    X, _ = _data(10, 1, 8)
    for scorer in (KNNScorer(k=1), MahalanobisScorer()):
        with pytest.raises(ScoringError, match=r"D = 5.*D = 8"):
            scorer.fit(X).score(np.ones((2, 5), np.float32))


def test_not_fitted_and_bad_params():
    with pytest.raises(ScoringError, match="not fitted"):
        KNNScorer().score(np.ones((1, 2)))
    with pytest.raises(ScoringError, match="not fitted"):
        MahalanobisScorer().score(np.ones((1, 2)))
    with pytest.raises(ScoringError, match="metric"):
        KNNScorer(metric="manhattan").fit(np.ones((3, 2)))
    with pytest.raises(ScoringError, match="k must be"):
        KNNScorer(k=0).fit(np.ones((3, 2)))
    with pytest.raises(ScoringError, match="n_nom = 9 is larger than the 3"):
        KNNScorer(k=1, n_nom=9).fit(np.ones((3, 2)))
    with pytest.raises(ScoringError, match="2-D"):
        KNNScorer(k=1).fit(np.ones(3))
    assert issubclass(ScoringError, RoboartError)


def test_make_scorer_names():
    assert SCORES == ("knn-cosine", "knn-euclidean", "mahalanobis")
    assert make_scorer("knn-cosine", 3).metric == "cosine"
    s = make_scorer("knn-euclidean", 4, n_nom=7, seed=2)
    assert (s.metric, s.k, s.n_nom, s.seed) == ("euclidean", 4, 7, 2)
    assert isinstance(make_scorer("mahalanobis", 5), MahalanobisScorer)
    with pytest.raises(ScoringError, match="knn-cosine, knn-euclidean, mahalanobis"):
        make_scorer("lof", 5)


# -- Mahalanobis ---------------------------------------------------------------------------


@pytest.mark.parametrize("n_nom,dim", [(200, 8), (60, 300)])  # primal (D <= N) and dual (D > N)
@pytest.mark.parametrize("chunk_size", [None, 16])
def test_mahalanobis_equals_sklearn_ledoit_wolf(n_nom, dim, chunk_size):
    rng = np.random.default_rng(dim)
    X = (rng.standard_normal((n_nom, dim)) * rng.uniform(0.5, 3.0, dim) + 1.0).astype(np.float32)
    Q = (2.0 * rng.standard_normal((25, dim))).astype(np.float32)
    lw = LedoitWolf().fit(X.astype(np.float64))
    m = MahalanobisScorer(chunk_size=chunk_size).fit(X)
    assert m._dual == (dim > n_nom)
    assert m.shrinkage_ == pytest.approx(lw.shrinkage_, rel=1e-9)
    np.testing.assert_allclose(m.score(Q), lw.mahalanobis(Q.astype(np.float64)), rtol=1e-8)
    fixed = MahalanobisScorer(shrinkage=0.3).fit(X).score(Q)
    ref = ShrunkCovariance(shrinkage=0.3).fit(X.astype(np.float64)).mahalanobis(Q.astype(np.float64))
    np.testing.assert_allclose(fixed, ref, rtol=1e-8)


def test_mahalanobis_dual_needs_shrinkage():
    X, _ = _data(10, 1, 50)
    with pytest.raises(ScoringError, match="shrinkage > 0"):
        MahalanobisScorer(shrinkage=0.0).fit(X)
    with pytest.raises(ScoringError, match="shrinkage must be"):
        MahalanobisScorer(shrinkage=1.5).fit(X)

"""Approximate kNN search (core/ann.py) behind KNNScorer: agreement with exact on structured data,
memory-mapped input, "auto", config fields, one scorer for tau and factors, a missing faiss."""
import sys

import numpy as np
import pytest

from roboart.core import ann
from roboart.core.config import ConfigError, RunConfig
from roboart.core.detector import Detector
from roboart.core.scoring import KNNScorer, ScoringError, make_scorer

pytest.importorskip("faiss")


def _structured(n: int, n_q: int, dim: int = 64, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Embedding-like rows (not isotropic): a shared direction, 6 strong clustered directions and a
    fast-decaying tail, as the sample policies' embeddings (benchmarks/bench_scale.py)."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.standard_normal((dim, dim)))[0].astype(np.float32)     # (D, D)
    centres = rng.standard_normal((8, 6)).astype(np.float32) * 0.2                  # (8, 6)
    tail = (0.02 * np.arange(1, dim - 6) ** -1.0).astype(np.float32)                # (D - 7,)

    def rows(m: int) -> np.ndarray:
        head = centres[rng.integers(0, 8, m)] + 0.03 * rng.standard_normal((m, 6), dtype=np.float32)
        coords = np.concatenate([np.ones((m, 1), np.float32), head,
                                 rng.standard_normal((m, dim - 7), dtype=np.float32) * tail], axis=1)
        return coords @ basis.T                                                      # (m, D)
    return rows(n), rows(n_q)


@pytest.fixture(scope="module")
def data():
    return _structured(3000, 300)


@pytest.fixture(scope="module")
def exact(data):
    nominal, queries = data
    return KNNScorer(k=5, index="exact").fit(nominal).kneighbors(queries)


def _recall(idx, exact_idx):
    return float(np.mean([len(set(a) & set(b)) / len(b) for a, b in zip(idx, exact_idx)]))


@pytest.mark.parametrize("index, params", [("ivf-flat", None), ("ivf-sq8", None), ("hnsw", None),
                                           ("ivf-flat", {"nlist": 16, "nprobe": 4})])
@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_approximate_scores_agree_with_exact_on_structured_data(data, index, params, metric):
    nominal, queries = data
    ex_d, ex_i = KNNScorer(k=5, metric=metric, index="exact").fit(nominal).kneighbors(queries)
    scorer = KNNScorer(k=5, metric=metric, index=index, index_params=params).fit(nominal)
    assert scorer.index_ == index and scorer.index_params_["nlist" if index != "hnsw" else "m"] >= 1
    d, i = scorer.kneighbors(queries)
    assert _recall(i, ex_i) >= 0.99
    # a found neighbour's distance is the exact one; a missed one can only raise the score
    assert np.all(d.mean(1) >= ex_d.mean(1) - 1e-6)
    same = (np.sort(i, 1) == np.sort(ex_i, 1)).all(1)
    np.testing.assert_allclose(d[same], ex_d[same], atol=2e-6)


def test_ivf_pq_proposes_valid_candidates(data, exact):
    nominal, queries = data
    scorer = KNNScorer(k=5, index="ivf-pq", index_params={"pq_m": 8, "refine": 20, "nlist": 16}).fit(nominal)
    d, i = scorer.kneighbors(queries)
    assert i.min() >= 0 and np.all(np.diff(d, axis=1) >= 0)
    assert np.all(d.mean(1) >= exact[0].mean(1) - 1e-6)


def test_too_few_candidates_fall_back_to_exact(data, exact):
    nominal, queries = data
    # 200 rows in 50 cells, one probed: many queries see fewer than k rows
    scorer = KNNScorer(k=5, index="ivf-flat", index_params={"nlist": 50, "nprobe": 1}).fit(nominal[:200])
    d, i = scorer.kneighbors(queries)
    ex_d, _ = KNNScorer(k=5, index="exact").fit(nominal[:200]).kneighbors(queries)
    assert i.min() >= 0 and np.all(d.mean(1) >= ex_d.mean(1) - 1e-6)


def test_memory_mapped_nominal_float32_and_float16(tmp_path, data):
    nominal, queries = data
    ref = KNNScorer(k=5, index="ivf-flat").fit(nominal).score(queries)
    np.save(tmp_path / "nom32.npy", nominal)
    np.save(tmp_path / "nom16.npy", nominal.astype(np.float16))
    mm = np.load(tmp_path / "nom32.npy", mmap_mode="r")
    # chunk_size 256: the index is filled from 12 chunks of the memmap, never the whole array
    got = KNNScorer(k=5, index="ivf-flat", chunk_size=256).fit(mm).score(queries)
    np.testing.assert_allclose(got, ref, atol=1e-6)
    mm16 = np.load(tmp_path / "nom16.npy", mmap_mode="r")
    exact16 = KNNScorer(k=5, index="exact").fit(mm16).score(queries)
    got16 = KNNScorer(k=5, index="ivf-flat", chunk_size=256).fit(mm16).score(queries)
    assert np.all(got16 >= exact16 - 1e-6) and np.mean(np.abs(got16 - exact16) < 1e-6) >= 0.95


def test_subsampled_nominal_returns_original_row_numbers(data):
    nominal, queries = data
    ex = KNNScorer(k=3, n_nom=1000, seed=4, index="exact").fit(nominal)
    ap = KNNScorer(k=3, n_nom=1000, seed=4, index="ivf-flat").fit(nominal)
    assert _recall(ap.kneighbors(queries)[1], ex.kneighbors(queries)[1]) >= 0.99


def test_auto_is_exact_below_min_rows_and_ivf_flat_above(data, monkeypatch):
    nominal, queries = data
    assert ann.AUTO_MIN_ROWS > 3000                      # the paper's sizes stay exact by default
    assert KNNScorer(k=5).fit(nominal).index_ == "exact"
    assert KNNScorer(k=5, index_params={"min_rows": 3001}).fit(nominal).index_ == "exact"
    above = KNNScorer(k=5, index_params={"min_rows": 3000, "nprobe": 8}).fit(nominal)
    assert above.index_ == "ivf-flat" and above.index_params_["nprobe"] == 8
    monkeypatch.setattr(ann, "AUTO_MIN_ROWS", 1000)
    assert KNNScorer(k=5).fit(nominal).index_ == "ivf-flat"
    assert KNNScorer(k=5, n_nom=999).fit(nominal).index_ == "exact"   # |S_nom| after the subsample


def test_missing_faiss_is_one_clear_line(data, monkeypatch):
    nominal, _ = data
    monkeypatch.setitem(sys.modules, "faiss", None)      # `import faiss` now raises ImportError
    with pytest.raises(ScoringError) as info:
        KNNScorer(k=5, index="hnsw").fit(nominal)
    msg = str(info.value)
    assert "\n" not in msg and "faiss-cpu" in msg and "pip install 'roboart[ann]'" in msg
    with pytest.warns(UserWarning, match="faiss is not installed"):   # auto: exact, said once
        assert KNNScorer(k=5, index_params={"min_rows": 10}).fit(nominal).index_ == "exact"
    assert KNNScorer(k=5).fit(nominal).index_ == "exact"             # small: no faiss needed, no warning


@pytest.mark.parametrize("kwargs, message", [
    ({"index": "ivf"}, "index must be one of auto, exact, ivf-flat"),
    ({"index": "hnsw", "index_params": {"nprobe": 4}}, "index_params 'nprobe' is not a parameter of index 'hnsw'"),
    ({"index": "ivf-flat", "index_params": {"nlist": 0}}, "index_params 'nlist' must be >= 1"),
    ({"index": "exact", "index_params": {"nlist": 4}}, "is not a parameter of index 'exact' (it takes none)"),
])
def test_bad_index_parameters(data, kwargs, message):
    with pytest.raises(ScoringError) as info:
        KNNScorer(k=5, **kwargs).fit(data[0])
    assert message in str(info.value)


def test_nlist_larger_than_s_nom(data):
    with pytest.raises(ScoringError, match="nlist = 500 cells is more than"):
        KNNScorer(k=5, index="ivf-flat", index_params={"nlist": 500}).fit(data[0][:100])


def test_scores_without_an_index_refuse_one():
    with pytest.raises(ScoringError, match="score 'mahalanobis' has no approximate search"):
        make_scorer("mahalanobis", 5, index="hnsw")
    assert make_scorer("mahalanobis", 5, index="exact") is not None


def test_tau_and_factor_scores_come_from_the_same_scorer(data):
    nominal, queries = data
    val, factor = queries[:200], queries[200:] + 0.05
    det = Detector(k=5, index="ivf-flat", index_params={"nlist": 32, "nprobe": 2}).fit(nominal)
    assert det.index_ == "ivf-flat" and det.get_params()["index"] == "ivf-flat"
    det.conformalize(val, 0.7)
    np.testing.assert_array_equal(det.val_scores_, det.scorer_.score(val))
    pred = det.predict({"f": factor})
    expected = np.mean(det.scorer_.score(factor) > det.tau_)
    assert pred.factors["f"].anomaly_rate == expected


# -- run config -------------------------------------------------------------------------------


def _config(scoring=None, policy=None):
    pol = {"name": "p", "embedder": "policy", "r_nom": 0.5, **(policy or {})}
    return RunConfig.from_dict({"observations": {"nominal": "a", "val": "b"}, "policies": [pol],
                                "scoring": scoring or {}}, check_paths=False)


@pytest.mark.parametrize("scoring, policy, message", [
    ({"index": "faiss"}, None, "config field 'scoring.index' must be one of auto, exact, ivf-flat"),
    ({"index": "ivf-flat", "index_params": {"nprobe": 0}}, None,
     "config field 'scoring.index_params.nprobe' must be >= 1, got 0"),
    ({"index": "ivf-flat", "index_params": {"M": 16}}, None,
     "config field 'scoring.index_params.M' is not a parameter of index 'ivf-flat'"),
    ({"index_params": 8}, None, "config field 'scoring.index_params' must be a table, got 8"),
    (None, {"index": "annoy"}, "config field 'policies[0].index' must be one of"),
    (None, {"index_params": {"ef_search": 64}}, "config field 'policies[0].index_params.ef_search' is not a "
                                                "parameter of index 'auto'"),
    ({"score": "mahalanobis", "index": "hnsw"}, None, "config field 'scoring.index' applies to the kNN scores"),
])
def test_config_errors_name_the_field(scoring, policy, message):
    with pytest.raises(ConfigError) as info:
        _config(scoring, policy)
    assert message in str(info.value)


def test_config_index_per_policy_overrides_scoring_and_round_trips():
    from roboart.core.settings import Settings

    def index(config):
        st = Settings.resolve(config, truth=lambda name: None)["p"]
        return st.index, dict(st.index_params)

    cfg = _config({"index": "ivf-flat", "index_params": {"nprobe": 8}}, {"index": "hnsw", "index_params": {"m": 16}})
    assert index(cfg) == ("hnsw", {"m": 16})
    again = RunConfig.from_json(cfg.to_json())
    assert index(again) == ("hnsw", {"m": 16}) and again.scoring.index_params == {"nprobe": 8}
    assert index(_config()) == ("auto", {})


def test_pipeline_scores_val_and_factors_with_the_configured_index(tmp_path):
    from pipeline_doubles import FakeCritic, FakeEditor, FakeEmbedder, make_sets, register_doubles, write_config
    from roboart.core.run import Run
    from roboart.core.runstore import RunStore

    register_doubles()
    sets = make_sets(tmp_path / "sets")

    def run(extra: str):
        cfg = RunConfig.load(write_config(tmp_path, sets, extra=extra))
        pipe = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                        embedders={"toy": FakeEmbedder(batch_size=5)}, audit=False, allow_config_change=True)
        return pipe, pipe.run()["toy"]

    pipe, exact = run("")
    assert exact["index"] == "exact"
    pipe, approx = run('index = "ivf-flat"\nindex_params = { nlist = 4, nprobe = 1 }')
    assert approx["index"] == "ivf-flat"
    # every score of the approximate run is new (no exact score reused under its tau) ...
    assert pipe.stats["score_cache_hits"] == 0 and pipe.stats["score_calls"] == 1 + len(approx["factors"])
    # ... and they are the scores of one ivf-flat Detector, S_val's (tau) and the factors' alike
    _, X_nom = pipe.store.embeddings("toy", "nominal")
    _, X_val = pipe.store.embeddings("toy", "val")
    det = Detector(k=3, index="ivf-flat", index_params={"nlist": 4, "nprobe": 1}).fit(X_nom)
    det.conformalize(X_val, 0.75)
    assert approx["tau"] == pytest.approx(det.tau_, abs=1e-12)

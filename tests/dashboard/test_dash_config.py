"""The dashboard reads the run's configuration through RunConfig and resolves R_nom as the pipeline
does (policy entry > scoring.r_nom > truth file), says where it came from, and invents nothing."""
from __future__ import annotations

import json

import numpy as np
import pytest

from roboart.core.config import RunConfig
from roboart.core.run import Run
from roboart.core.runstore import RunStore
from roboart.dashboard.model import DashboardModel
from roboart.dashboard.runload import load_policy, read_config, resolve_r_nom


def _config(tmp_path, policy_r=None, scoring_r=None, truth_r=None, truth_file=True):
    cfg = {"observations": {"nominal": str(tmp_path / "src"), "val": str(tmp_path / "src")},
           "policies": [{"name": "p", "embedder": "fake", "params": {}, "r_nom": policy_r}],
           "scoring": {"score": "knn-cosine", "k": 3, "r_nom": scoring_r, "threshold": "empirical", "seed": 2}}
    if truth_r is not None:
        path = tmp_path / "truth.json"
        if truth_file:
            path.write_text(json.dumps({"nominal": {"success_rate": truth_r, "trials": 40},
                                        "factors": {"a": {"success_rate": 0.5, "trials": 20}}}))
        cfg["truth"] = {"p": str(path)}
    return cfg


def _store(tmp_path, config) -> RunStore:
    """A run whose embeddings and S_val scores are stored but no threshold is recorded yet."""
    rng = np.random.default_rng(0)
    store = RunStore.open(tmp_path / "run")
    if config is not None:
        store.save_config(config)
    ids = [f"n{i}" for i in range(12)]
    store.save_embeddings("nom", "p", {"name": "p"}, "nominal", ids, ids, [rng.normal(size=(12, 4)).astype(np.float32)])
    vids = [f"v{i}" for i in range(9)]
    store.save_scores("sval", "p", "val", "val", "nom", "knn-cosine", 3, None, 2, vids, rng.uniform(0, 1, 9))
    return store


CASES = {  # name: (policies[].r_nom, scoring.r_nom, truth file's nominal success rate)
    "policy entry first": (0.55, 0.7, 0.62),
    "then scoring.r_nom": (None, 0.7, 0.62),
    "then the truth file": (None, None, 0.62),
}


@pytest.mark.parametrize("case", list(CASES))
def test_r_nom_resolution_agrees_with_the_pipeline(tmp_path, case):
    raw = _config(tmp_path, *CASES[case])
    store = _store(tmp_path, raw)
    want = Run(RunConfig.from_json(store.config), store, quiet=True).resolve_r_nom("p")
    config, error = read_config(store)
    assert error is None and isinstance(config, RunConfig)
    data = load_policy(store, "p", config)
    assert (data.r_nom, data.r_nom_source) == want
    assert data.threshold == "empirical" and data.seed == 2 and data.k == 3  # scoring read through RunConfig
    m = DashboardModel(store, audit=False)
    assert m.threshold.r_nom == want[0] and m.threshold.r_nom_source == want[1]


def test_the_page_says_where_r_nom_came_from(tmp_path):
    store = _store(tmp_path, _config(tmp_path, None, None, 0.62))
    page = _page(DashboardModel(store, audit=False))
    assert "R_nom = **0.62** (from truth file " in page["threshold"].gui_summary.content


def test_a_recorded_threshold_wins_and_keeps_its_source(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    assert m.threshold.r_nom == 0.7 and m.threshold.r_nom_source == "the threshold recorded by pipeline"
    m.set_r_nom(0.8)
    assert m.threshold.r_nom_source == "dashboard slider"
    m.flush_thresholds(0.0)
    assert synthetic_run.latest_predictions(m.current_policy)["r_nom_source"] == "dashboard slider"
    again = DashboardModel(synthetic_run, audit=False)
    assert again.threshold.r_nom == 0.8 and again.threshold.r_nom_source == "dashboard slider"


@pytest.mark.parametrize("raw, why", [(None, "the run has no configuration yet"),
                                      ({"policies": []}, "the run's configuration is not usable")])
def test_no_usable_config_says_so_instead_of_inventing_r_nom(tmp_path, raw, why):
    store = _store(tmp_path, raw)
    assert read_config(store)[0] is None and why in read_config(store)[1]
    m = DashboardModel(store, audit=False)
    th = m.threshold
    assert th.r_nom is None and why in th.r_nom_source and th.predictions is None and th.rows() == []
    assert th.ranking == [] and th.quantile_level is None and th.tau == float("inf")
    page = _page(m)  # every panel renders, figures included
    summary = page["threshold"].gui_summary.content
    assert "R_nom is not known" in summary and why in summary.replace("\\", "")
    assert "R_nom –" in page["policies"].gui_table.content
    assert m.set_r_nom(0.6)  # the user chooses: predictions from then on
    assert m.threshold.r_nom == 0.6 and m.threshold.predictions is not None
    assert m.threshold.r_nom_source == "dashboard slider"


def test_a_missing_truth_file_is_the_pipelines_message(tmp_path):
    store = _store(tmp_path, _config(tmp_path, None, None, 0.62, truth_file=False))
    r_nom, source = resolve_r_nom(store, "p", *read_config(store))
    assert r_nom is None and source.endswith("truth.json: truth file not found")


def test_a_relative_truth_path_is_relative_to_the_run(synthetic_run):
    config, _ = read_config(synthetic_run)
    assert all(p.is_absolute() and p.parent == synthetic_run.root for p in config.truth.values())
    m = DashboardModel(synthetic_run, audit=False)
    assert m.threshold.data.truth is not None and m.threshold.metrics is not None


def _page(model):
    """The panels after one full render (figures too) of a real viser server; no browser."""
    from roboart.dashboard.app import DashboardApp

    app = DashboardApp(model, host="127.0.0.1", port=0)
    try:
        model.dirty.take()
        app.render(set(app.panels) | {"status"})
        app.render_slow()
        assert not app.render_errors, app.render_errors
        return app.panels
    finally:
        app.server.stop()

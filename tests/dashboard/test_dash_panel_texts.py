"""Panel texts follow the state they describe: read on a real viser server after
the state changes, no browser. A cold fill's first map replaces "No embeddings in this run yet.";
an observation rejected by hand loses its neighbour list together with its embedding."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
import pipeline_doubles as doubles  # noqa: E402

from roboart.core.config import RunConfig  # noqa: E402
from roboart.core.run import Run  # noqa: E402
from roboart.core.runstore import RunStore  # noqa: E402
from roboart.dashboard.model import DashboardModel  # noqa: E402
from roboart.dashboard.panels.embedding_map import CLICK_HINT, NO_EMBEDDINGS  # noqa: E402
from roboart.dashboard.text import plain  # noqa: E402
from dash_app import app_factory, render  # noqa: E402


@pytest.fixture
def app_on(tmp_path):
    """A started-and-rendered DashboardApp factory (port 0); every server is stopped afterwards."""
    with app_factory() as make:
        yield make


def _pipeline(tmp_path):
    doubles.register_doubles()
    sets = doubles.make_sets(tmp_path, n_nom=24, n_val=16)
    cfg = RunConfig.load(doubles.write_config(tmp_path, sets, r_nom=0.75))
    store = RunStore.open(tmp_path / "run")
    return store, Run(cfg, store, quiet=True)


def test_the_map_text_follows_a_cold_fill(tmp_path, app_on):
    store, pipe = _pipeline(tmp_path)
    try:
        m = DashboardModel(store, audit=False)
        app = app_on(m)
        emap = app.panels["embedding_map"]
        assert emap.gui_info.content == NO_EMBEDDINGS and not emap._clouds
        pipe.run(factors=["light_red"])  # the background fill's first factor
        m.reload()
        render(app)
        assert emap._clouds, "the map is drawn"
        assert "No embeddings" not in emap.gui_info.content
        sel = m.selection
        assert emap.gui_info.content == (f"Selected **{plain(sel.obs_id)}** ({plain(sel.factor)}) — see Review and Neighbours."
                                         if sel.obs_id else CLICK_HINT)
    finally:
        store.close()


def test_the_neighbours_text_follows_a_rejection(tmp_path, app_on):
    store, pipe = _pipeline(tmp_path)
    try:
        pipe.run()
        m = DashboardModel(store, job_fn=lambda model, f, p: pipe.run_factor(f, on_progress=p), audit=False)
        m.review.set_filters(factor="mat_blue")
        m.select_current_review()
        app = app_on(m)
        nb = app.panels["neighbours"]
        it = m.review.current
        assert store.effective_decision(it.obs_id, it.factor, it.camera).accepted
        assert "score **" in nb.gui_summary.content and nb.gui_ids.content.count("cosine distance") == 3
        assert nb.gui_images.visible
        m.override("reject")
        assert m.jobs.wait(60)
        assert all(j.state == "done" for j in m.jobs.jobs.values()), [j.message for j in m.jobs.jobs.values()]
        m.reload()
        assert (m.selection.factor, m.selection.obs_id) == (it.factor, it.obs_id)
        render(app)
        text = nb.gui_summary.content
        assert f"**{plain(it.obs_id)}** ({plain('mat_blue')}) has no embedding for toy" in text
        assert plain("you rejected it (a human override)") in text and "critic" not in text
        assert nb.gui_ids.content == "" and not nb.gui_images.visible  # no neighbours listed any more
    finally:
        store.close()


REPO = Path(__file__).resolve().parents[2]


def test_the_sample_runs_the_published_experiments_detector_per_policy():
    """core/data/example_run.toml (the dashboard's sample) and sample_data/experiment (the README's
    numbers) use the same k and |S_nom| per policy: diffusion k 10 / 500, hybrid k 5 / 1000."""
    from roboart.cli.commands.dashboard import load_published
    from roboart.core.datasets.sources import open_observations

    published = load_published(REPO / "sample_data")
    assert set(published) == {"hybrid", "diffusion"}
    config = RunConfig.load(REPO / "core" / "data" / "example_run.toml", check_paths=False)
    n_set = len(open_observations(config.observations.nominal))
    from roboart.core.settings import Settings

    settings = Settings.resolve(config, truth=lambda name: None)
    for policy, pub in published.items():
        k, n_nom = settings[policy].k, settings[policy].n_nom
        det = pub["detector"]
        assert (k, min(n_nom or n_set, n_set)) == (det["k"], det["n_nom"]), policy
        assert config.scoring.score == det["score"] and config.scoring.threshold == det["threshold"]
    assert (settings["diffusion"].k, settings["diffusion"].n_nom) == (10, 500)
    assert settings["hybrid"].k == 5


def test_the_threshold_panel_says_why_it_differs_from_the_published_numbers(synthetic_run, app_on):
    m = DashboardModel(synthetic_run, audit=False)
    policy = m.current_policy
    factors = list(m.threshold.data.factors)
    det = {"score": "knn-cosine", "threshold": "conformal", "k": 3, "n_nom": len(m.threshold.data.nominal_ids),
           "r_nom": 0.7}
    m.published = {policy: {"detector": det, "spearman": 0.73, "mean_abs_error": 0.08,
                            "factors": {f: {} for f in factors}}}
    app = app_on(m)
    panel = app.panels["threshold"]
    line = "Published experiment (README, sample_data/experiment): ρ 0.73 / error 0.080 over"
    assert line in panel.gui_metrics.content and "same settings as here." in panel.gui_metrics.content
    m.set_r_nom(0.8)  # the slider moved away from the published R_nom
    render(app)
    assert "differs because R_nom 0.80 here, 0.70 there." in panel.gui_metrics.content
    m.published[policy] = {**m.published[policy], "detector": {**det, "k": 10, "n_nom": 500, "r_nom": 0.8},
                           "factors": {f: {} for f in factors + ["extra_a", "extra_b"]}}
    m.dirty.mark("threshold")
    render(app)
    text = panel.gui_metrics.content
    assert (f"differs because {len(factors)} of its {len(factors) + 2} factors scored here, k 3 here, 10 there, "
            f"|S_nom| {det['n_nom']} here, 500 there.") in text
    m.published = {}
    render(app)
    assert "Published experiment" not in panel.gui_metrics.content


def test_a_render_never_undoes_a_slider_move_in_flight(synthetic_run, app_on):
    """A keystroke on the R_nom slider that arrives while a render of the previous value is under way
    must not be pushed back to the old value (seen as a lost ArrowRight in the browser test)."""
    m = DashboardModel(synthetic_run, audit=False)
    app = app_on(m)
    panel = app.panels["threshold"]
    start = m.threshold.r_nom
    panel.gui_r_nom.value = round(start + 0.01, 4)  # the client's newer value reached the handle;
    render(app)                                      # a render of the model's older value runs now
    assert panel.gui_r_nom.value == pytest.approx(start + 0.01)
    m.set_r_nom(0.5)
    m.reload()  # a new threshold state (a reload, another policy): the slider follows the model
    render(app)
    assert panel.gui_r_nom.value == pytest.approx(m.threshold.r_nom) == pytest.approx(0.5)

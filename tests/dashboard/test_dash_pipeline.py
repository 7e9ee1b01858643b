"""The dashboard on a run made by the real pipeline (with the core's test doubles for backends)."""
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


@pytest.fixture
def pipeline_run(tmp_path):
    doubles.register_doubles()
    sets = doubles.make_sets(tmp_path, n_nom=24, n_val=16)
    cfg = RunConfig.load(doubles.write_config(tmp_path, sets, r_nom=0.75))
    store = RunStore.open(tmp_path / "run")
    pipe = Run(cfg, store, quiet=True)
    pipe.run()
    yield store, pipe
    store.close()


def test_pipeline_run_opens_in_the_dashboard_and_overrides_count(pipeline_run):
    store, pipe = pipeline_run
    assert (store.root / "audit.rrd").is_file()  # the pipeline wrote the audit through core/audit.py
    jobs = []

    def job(model, factor, on_progress):
        jobs.append(factor.name)
        pipe.run_factor(factor, on_progress=on_progress)

    m = DashboardModel(store, job_fn=job, audit=False)
    assert list(m.policies) == ["toy"]
    th = m.threshold
    assert set(th.data.factors) == {"light_red", "mat_blue"}
    pred = store.latest_predictions("toy")
    assert th.tau == pytest.approx(pred["tau"])
    assert th.ranking == pred["ranking"]
    n_kept = th.predictions.factors["mat_blue"].n_kept
    # reject one kept observation by hand: after the background re-run it no longer counts
    m.review.set_filters(factor="mat_blue")
    it = m.review.current
    assert store.effective_decision(it.obs_id, it.factor, it.camera).accepted
    m.override("reject")
    assert m.jobs.wait(60)
    assert jobs == ["mat_blue"]
    assert all(j.state == "done" for j in m.jobs.jobs.values()), [j.message for j in m.jobs.jobs.values()]
    fp = m.threshold.predictions.factors["mat_blue"]
    assert fp.n_kept == n_kept - 1 and fp.n_discarded == th.predictions.factors["mat_blue"].n_discarded + 1
    assert it.obs_id not in m.threshold.data.factors["mat_blue"].obs_ids


def test_typed_factor_runs_through_the_pipeline(pipeline_run):
    store, pipe = pipeline_run
    m = DashboardModel(store, job_fn=lambda model, f, p: pipe.run_factor(f, on_progress=p), audit=False)
    factor, _why = m.interpret("green light")
    st = m.run_factor(factor)
    assert m.jobs.wait(60) and st.state == "done", st.message
    assert factor.name in m.threshold.data.factors
    assert factor.name in (store.latest_predictions("toy") or {})["factors"]


def _sample(tmp_path, monkeypatch):
    """A bundled sample made of the doubles: (sample_data dir, its sets, its config path)."""
    doubles.register_doubles()
    data = tmp_path / "sample_data"
    sets = doubles.make_sets(data / "observations", n_nom=24, n_val=16)
    config = doubles.write_config(tmp_path, sets, r_nom=0.75)
    monkeypatch.setenv("ROBOART_SAMPLE_DATA", str(data))
    monkeypatch.setenv("ROBOART_SAMPLE_CONFIG", str(config))
    return data, sets, config


def test_sample_fills_in_factor_by_factor_in_the_background(tmp_path, monkeypatch):
    """`roboart dashboard` with no RUN_DIR: the page model exists at once, factors fill in."""
    from roboart.cli.commands import dashboard as cmd

    _sample(tmp_path, monkeypatch)
    monkeypatch.setenv("ROBOART_SAMPLE_RUN", str(tmp_path / "sample-run"))
    seen = []
    model = cmd.open_sample(fill=False)
    assert model.policies == {} and model.message == ""
    model.jobs.on_change = lambda s: seen.append((s.name, s.state, sorted(model.threshold.data.factors)
                                                  if model.threshold else [], model.message))
    model.page_served.set()  # no browser here: the fill need not wait for the first paint
    cmd.fill_in_background(model, model.sample_config)
    assert "background (2 of 2 factor(s) still to compute" in model.message
    assert model.jobs.wait(120)
    assert all(j.state == "done" for j in model.jobs.jobs.values()), [j.message for j in model.jobs.jobs.values()]
    assert set(model.threshold.data.factors) == {"light_red", "mat_blue"}
    # the first factor was on the page before the second was done, and the message said what was left
    assert any(x[:3] == ("mat_blue", "running", ["light_red"]) and "(1 of 2 factor(s) still to compute" in x[3]
               for x in seen), seen
    assert model.message == ""
    # a second start finds everything cached: nothing to fill in
    again = cmd.open_sample(fill=True)
    assert not again.jobs.jobs and set(again.threshold.data.factors) == {"light_red", "mat_blue"}


def test_sample_without_truth_files_yet_runs_with_the_papers_r_nom(tmp_path, monkeypatch):
    from roboart.cli.commands import dashboard as cmd

    doubles.register_doubles()
    data = tmp_path / "sample_data"
    sets = doubles.make_sets(data / "observations", n_nom=24, n_val=16)
    config = doubles.write_config(tmp_path, sets, r_nom=0.75)
    text = config.read_text().replace("r_nom = 0.75", "") + '\n[truth]\ntoy = "sample_data/no-truth-yet.json"\n'
    config.write_text(text)
    monkeypatch.setenv("ROBOART_SAMPLE_DATA", str(data))
    monkeypatch.setenv("ROBOART_SAMPLE_CONFIG", str(config))
    cfg, note = cmd.load_sample_config()
    assert cfg is not None and cfg.policy("toy").r_nom is None and cfg.truth == {}  # the config invents nothing
    assert "No truth file yet" in note
    pipe = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True, audit=False)
    cmd.sample_settings(pipe)  # the paper's R_nom, as a setting that names its source
    assert pipe.resolve_r_nom("toy") == (0.65, "the paper's R_nom (section 5): the sample has no truth file yet")


def test_an_empty_sample_run_starts_from_the_bundled_snapshot(tmp_path, monkeypatch):
    """A fresh checkout: the snapshot of the sample's results seeds the empty run, so every factor's
    predictions are there before anything is computed; the fill then recomputes them (same numbers)
    with the images, verdicts and embeddings. A snapshot of other data or settings is not used."""
    from roboart.cli.commands import dashboard as cmd
    from roboart.dashboard import snapshot

    data, sets, config_path = _sample(tmp_path, monkeypatch)
    config = RunConfig.load(config_path)
    made = RunStore.open(tmp_path / "made")
    Run(config, made, quiet=True, audit=False).run()
    path = snapshot.write_snapshot(made, config, snapshot.default_path(data))
    want = made.latest_predictions("toy")
    made.close()
    assert path.stat().st_size < 20_000

    monkeypatch.setenv("ROBOART_SAMPLE_RUN", str(tmp_path / "fresh"))
    model = cmd.open_sample(fill=False)
    th = model.threshold
    assert set(th.data.factors) == {"light_red", "mat_blue"} and not model.review.all_items
    assert th.tau == pytest.approx(want["tau"])
    for name, fp in th.predictions.factors.items():
        assert fp.predicted_success == pytest.approx(want["factors"][name]["predicted_success"])
    assert "bundled snapshot" in model.message
    assert model.embedding_map() is None and model.neighbours(factor="light_red",
                                                              obs_id=th.data.factors["light_red"].obs_ids[0])["missing"]
    model.page_served.set()
    cmd.fill_in_background(model, model.sample_config)  # the snapshot's factors have no edits yet: filled in
    assert model.jobs.wait(120) and all(j.state == "done" for j in model.jobs.jobs.values())
    assert model.review.all_items and model.embedding_map() is not None
    assert model.threshold.tau == pytest.approx(want["tau"])
    assert model.message == ""

    # other data: the snapshot does not fit, the run starts empty and fills in
    (sets["val"] / "manifest.json").write_text((sets["val"] / "manifest.json").read_text() + " ")
    monkeypatch.setenv("ROBOART_SAMPLE_RUN", str(tmp_path / "other"))
    assert cmd.open_sample(fill=False).policies == {}

"""The dashboard model on a synthetic run store: what a browser user does, as method calls."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dash_synthetic import CAMERAS, add_factor_edits, add_policy_factor
from roboart.core.factors import Factor, written_factor
from roboart.dashboard.model import DashboardModel


def test_model_loads_policies_truth_and_threshold(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    assert list(m.policies) == ["hybrid", "diffusion"] and m.current_policy == "hybrid"
    th = m.threshold
    assert th.r_nom == 0.7 and th.data.k == 3
    val = np.sort(synthetic_run.scores("hybrid", "val")[1])
    assert th.tau == pytest.approx(val[math.ceil(41 * 0.7) - 1])
    assert set(th.data.factors) == {"light_red", "mat_blue", "laptop"}
    assert th.data.truth is not None and th.metrics is not None
    assert th.ranking[0] == "laptop"  # the largest embedding shift is the most adverse
    assert th.data.factors["laptop"].n_discarded == 4  # every 5th of 20 rejected by the critic
    assert m.cameras == CAMERAS
    assert len(m.review.all_items) == 3 * 20 * 2


def test_slider_persists_threshold_and_predictions(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    before = len(synthetic_run.thresholds("hybrid"))
    tau0 = m.threshold.tau
    assert m.set_r_nom(0.9)
    assert m.threshold.tau > tau0
    assert {"threshold", "review"} <= m.dirty.take()
    assert m.flush_thresholds(settle_s=10.0) == 0  # still moving: not recorded yet
    assert m.flush_thresholds(settle_s=0.0) == 1
    rows = synthetic_run.thresholds("hybrid")
    assert len(rows) == before + 1 and rows[-1]["r_nom"] == 0.9 and rows[-1]["source"] == "dashboard"
    assert rows[-1]["tau"] == pytest.approx(m.threshold.tau)
    pred = synthetic_run.latest_predictions("hybrid")
    assert pred["r_nom"] == 0.9 and pred["ranking"] == m.threshold.ranking
    # a reopened dashboard (another process, a reconnect) starts from the recorded R_nom
    m2 = DashboardModel(synthetic_run, audit=False)
    assert m2.threshold.r_nom == 0.9 and m2.threshold.tau == pytest.approx(m.threshold.tau)


def test_threshold_choice_survives_a_reload(synthetic_run):
    # a prediction saved by an older dashboard named the rule "method": it must not linger
    synthetic_run.save_predictions("hybrid", {"method": "conformal"})
    m = DashboardModel(synthetic_run, audit=False)
    assert m.threshold.threshold == "conformal"
    assert m.set_threshold("empirical") and not m.set_threshold("empirical")
    m.reload()  # a background run finished before the choice was recorded: the choice stays
    assert m.threshold.threshold == "empirical"
    assert m.flush_thresholds(settle_s=0.0) == 1
    row = synthetic_run.thresholds("hybrid")[-1]
    assert row["threshold"] == "empirical" and "method" not in row and row["source"] == "dashboard"
    pred = synthetic_run.latest_predictions("hybrid")
    assert pred["threshold"] == "empirical" and "method" not in pred
    # a reopened dashboard (another process, a reconnect) starts from the recorded choice
    m2 = DashboardModel(synthetic_run, audit=False)
    th = m2.threshold
    assert th.threshold == "empirical"
    val = np.sort(th.data.val_scores)
    assert th.tau == val[math.ceil(len(val) * th.r_nom) - 1]  # the plain quantile, not eq. 4


def test_override_is_persisted_and_shown_as_human(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    m.review.set_filters(rejected_only=True)
    it = m.review.current
    assert it is not None
    m.override("choose", 2)
    dec = synthetic_run.effective_decision(it.obs_id, it.factor, it.camera)
    assert dec.accepted and dec.best == 2 and dec.source == "human"
    rows = synthetic_run.overrides(obs_id=it.obs_id, factor=it.factor, camera=it.camera)
    assert rows[-1]["accepted"] and rows[-1]["best"] == 2 and rows[-1]["created_at"]
    with pytest.raises(ValueError):
        m.override("maybe")


def test_pick_selects_and_neighbours_report_score_against_tau(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    emap = m.embedding_map()
    i = emap.labels.index(("mat_blue", m.policies["hybrid"].factors["mat_blue"].obs_ids[0]))
    p = emap.points[i].astype(float)
    hit = m.pick(p + [0, 0, 3.0], [0, 0, -1.0], max_distance=1e-3)
    assert hit == emap.labels[i]
    assert (m.selection.factor, m.selection.obs_id) == hit
    assert m.review.current.obs_id == hit[1] and m.review.current.factor == "mat_blue"
    nb = m.neighbours()
    assert len(nb["ids"]) == 3 and nb["distances"] == sorted(nb["distances"])
    assert nb["score"] == pytest.approx(np.mean(nb["distances"]), abs=1e-6)  # the kNN score is their mean
    assert nb["flagged"] == (nb["score"] > m.threshold.tau)
    m.select("nominal", "nominal_005")
    nb = m.neighbours()
    assert "nominal_005" not in nb["ids"] and len(nb["ids"]) == 3


def test_policies_switch_and_compare(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    m.set_r_nom(0.8)
    m.set_policy("diffusion")
    assert m.threshold.data.name == "diffusion" and m.threshold.r_nom == 0.7
    m.set_policy("hybrid")
    assert m.threshold.r_nom == 0.8  # each policy keeps its own threshold
    m.set_compare(True)
    assert m.compare
    with pytest.raises(KeyError):
        m.set_policy("nope")


def test_run_factor_in_background_fills_in_the_new_factor(synthetic_run):
    """The "Run" button: a background job (a test double for the pipeline) and a reload."""
    store = synthetic_run
    rng = np.random.default_rng(9)

    def fake_pipeline(model, factor, on_progress):
        obs = store.observation_ids("edit")
        _f, kept = add_factor_edits(store, rng, factor.name, factor.identity["category"], obs, factor=factor)
        on_progress("edit", 1, 2)
        for p in ("hybrid", "diffusion"):
            _ids, nominal = store.embeddings(p, "nominal")
            add_policy_factor(store, p, factor.name, kept, 2.0, np.asarray(nominal), 3, rng)
        on_progress("score", 2, 2)

    m = DashboardModel(store, job_fn=fake_pipeline, audit=False)
    f = written_factor("light_yellow", "lighting", {"target_color": "yellow"}, {c: "yellow light" for c in CAMERAS}, "yellow")
    st = m.run_factor(f)
    assert m.jobs.wait(30) and st.state == "done", st.message
    assert "light_yellow" in m.threshold.data.factors
    assert "light_yellow" in m.threshold.ranking
    assert m.threshold.predictions.factors["light_yellow"].predicted_success <= 0.2  # a big shift: anomalous
    assert store.factor("light_yellow").prompts == {c: "yellow light" for c in CAMERAS}
    assert any(i.factor == "light_yellow" for i in m.review.all_items)


def test_interpret_typed_prompt(synthetic_run):
    m = DashboardModel(synthetic_run, audit=False)
    f, why = m.interpret("purple mat")
    assert f.kind == "background" and set(f.prompts) == set(CAMERAS) and why
    with pytest.raises(Exception) as e:
        m.interpret("qwertyuiop")
    assert str(e.value)
    assert m.library_names()[:3] == ["light_red", "mat_blue", "laptop"]
    assert "table_height" in m.library_names()


def test_audit_rewritten_after_override(synthetic_run):
    m = DashboardModel(synthetic_run, audit=True)
    m.review.set_filters(rejected_only=True)
    m.override("accept", 0)
    assert m.flush_audit(settle_s=0.0)
    assert (synthetic_run.root / "audit.rrd").stat().st_size > 0
    assert not m.flush_audit(settle_s=0.0)  # nothing new
    assert m.audit_error is None and m.audit_writes == 1 and "audit written 1×" in m.audit_status()


def test_audit_failure_is_on_the_page_and_the_button_reports_it(synthetic_run, monkeypatch):
    from roboart.core import audit

    m = DashboardModel(synthetic_run, audit=True)
    monkeypatch.setattr(audit, "write_run_recording",
                        lambda store, path, candidates="all", blueprint=None: (_ for _ in ()).throw(TypeError("no 'expanded'")))
    m.request_audit()  # the button
    assert m.flush_audit(settle_s=10.0, force=True)
    assert m.audit_error.startswith("TypeError: no 'expanded'") and "NOT written" in m.audit_status()
    assert m.message.startswith("Audit recording could not be written: TypeError")
    assert "status" in m.dirty.take()

    monkeypatch.undo()  # the cause is fixed: the next press writes it and says so
    m.request_audit()
    assert m.flush_audit(settle_s=10.0, force=True)
    assert m.audit_error is None and m.message.startswith("Audit recording written: ")
    assert (synthetic_run.root / "audit.rrd").is_file()


def test_an_audit_written_by_a_pipeline_run_shows_on_the_page(synthetic_run):
    m = DashboardModel(synthetic_run, audit=True)
    assert m.audit_status() == "audit not written yet"
    (synthetic_run.root / "audit.rrd").write_bytes(b"x")  # e.g. `roboart run` wrote it
    assert m.audit_status().startswith("audit on disk (written ")
    m.note_audit("TypeError: no 'expanded' (rerun-sdk 0.46.1)")  # the sample fill's run could not
    assert "NOT written" in m.audit_status() and m.audit_error.startswith("TypeError")
    m.note_audit(None)
    assert m.audit_status().startswith("audit written")

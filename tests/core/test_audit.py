"""The audit recording, read back through Rerun's own API (rerun.chunk.RrdReader)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dashboard"))
from dash_synthetic import make_synthetic_run  # noqa: E402

# rerun-sdk is a core dependency: an import failure here is a broken install and must fail, not skip
import rerun as rr  # noqa: E402
from roboart.core.audit import write_run_recording  # noqa: E402
from roboart.layouts.audit import blueprint_for  # noqa: E402


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    store = make_synthetic_run(tmp_path_factory.mktemp("audit") / "run", n_nom=20, n_val=20, n_edit=6)
    obs = store.observation_ids("edit")
    store.set_override(obs[4], "laptop", "wrist", True, 3, "the laptop is clearly there")
    store.add_threshold("hybrid", 0.8, 3, None, "knn-cosine", 0.2, n_val=20, source="dashboard")
    path = write_run_recording(store, store.root / "audit.rrd", blueprint=blueprint_for(store))
    reader = rr.chunk.RrdReader(path)
    chunks = list(reader.stream())
    yield store, path, reader, chunks
    store.close()


def _entities(chunks):
    out = {}
    for c in chunks:
        out.setdefault(c.entity_path, set()).update(c.timeline_names)
    return out


def test_recording_has_per_observation_timelines(recorded):
    store, path, reader, chunks = recorded
    assert path.is_file() and not list(path.parent.glob(".audit.rrd.tmp*"))
    [rec] = reader.recordings()
    assert rec.application_id == "roboart"
    ents = _entities(chunks)
    obs = store.observation_ids("edit")[0]
    base = f"/edits/laptop/{obs}"
    for cam in ("overhead", "wrist"):
        assert {"stage", "observation"} <= ents[f"/observations/{obs}/{cam}"]
        assert "stage" in ents[f"{base}/{cam}/candidates"]  # the 4 candidates as one strip
        assert "stage" in ents[f"{base}/{cam}/decision"]
    for policy in ("hybrid", "diffusion"):
        assert "stage" in ents[f"{base}/embedding/{policy}"]
        assert "stage" in ents[f"{base}/score/{policy}"]
        assert "stage" in ents[f"{base}/flag/{policy}"]
    # the per-factor overview, on the observation timeline
    for e in ("/overview/laptop/score/hybrid", "/overview/laptop/overhead"):
        assert "observation" in ents[e] and "stage" not in ents[e]
    # static documents: configuration and prompts
    static = {c.entity_path for c in chunks if c.is_static}
    assert "/run/config" in static and "/factors/laptop/prompt/overhead" in static


def test_stages_are_in_order(recorded):
    _store, _path, _reader, chunks = recorded
    stage_of = {}
    for c in chunks:
        if "stage" not in c.timeline_names:
            continue
        col = c.to_record_batch().column("stage").to_pylist()
        key = ("original" if c.entity_path.startswith("/observations/") else
               "candidates" if c.entity_path.endswith("/candidates") else c.entity_path.rsplit("/", 1)[-1])
        stage_of.setdefault(key, set()).update(col)
    assert stage_of["original"] == {0} and stage_of["candidates"] == {1} and stage_of["decision"] == {2}
    assert stage_of["hybrid"] >= {3, 4, 5}  # embedding, score, flag paths end in the policy name


def test_overrides_and_thresholds_have_time_stamps(recorded):
    store, _path, _reader, chunks = recorded
    ents = _entities(chunks)
    obs = store.observation_ids("edit")[4]
    assert "time" in ents[f"/edits/laptop/{obs}/wrist/override"]
    assert "time" in ents["/thresholds/hybrid/tau"] and "time" in ents["/thresholds/hybrid/r_nom"]
    n_tau = sum(c.num_rows for c in chunks if c.entity_path == "/thresholds/hybrid/r_nom")
    assert n_tau == len(store.thresholds("hybrid")) == 2


def test_scores_in_recording_equal_run_store(recorded):
    store, _path, _reader, chunks = recorded
    ids, scores = store.scores("hybrid", "mat_blue")
    want = dict(zip(ids, scores))
    got = {}
    for c in chunks:
        if c.entity_path.startswith("/edits/mat_blue/") and c.entity_path.endswith("/score/hybrid"):
            obs = c.entity_path.split("/")[3]
            batch = c.to_record_batch()
            col = [n for n in batch.schema.names if "Scalars" in n][0]
            got[obs] = float(np.ravel(batch.column(col).to_pylist()[0])[0])
    assert got.keys() == want.keys()
    for k in want:
        assert got[k] == pytest.approx(want[k])


def test_default_blueprint_is_stored(recorded):
    _store, _path, reader, _chunks = recorded
    assert reader.blueprints(), "the default layout from roboart.layouts travels with the recording"


def test_blueprints_are_pure_functions_returning_blueprints():
    import rerun.blueprint as rrb

    from roboart.layouts.audit import observation_blueprint, run_blueprint
    from roboart.layouts.dashboard import PANELS, dashboard_layout

    bp = run_blueprint(["light_red", "laptop"], ["overhead", "wrist"], ["hybrid"])
    assert isinstance(bp, rrb.Blueprint)
    assert isinstance(observation_blueprint("laptop", "val_001", ["overhead"], ["hybrid"]), rrb.Blueprint)
    assert [p[0] for p in dashboard_layout()["panels"]] == [p.key for p in PANELS]
    assert {p.key for p in PANELS} == {"threshold", "factors", "review", "neighbours", "embedding_map", "policies"}


def test_rerun_cli_verifies_and_reads_the_recording(recorded):
    """The recording as Rerun's own CLI sees it (the check a user runs: ``rerun rrd stats``)."""
    import subprocess

    _store, path, _reader, _chunks = recorded
    verify = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                            capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr[-2000:]
    stats = subprocess.run([sys.executable, "-m", "rerun", "rrd", "stats", str(path)],
                           capture_output=True, text=True, timeout=120)
    assert stats.returncode == 0 and stats.stdout.strip(), stats.stderr[-2000:]


# --- one observation, followed stage by stage (`roboart audit RUN --observation ID`) -------------
def _by_entity(path):
    """entity -> [(stage, {column: first value})] of a recording, through Rerun's own reader."""
    out = {}
    for c in rr.chunk.RrdReader(path).stream():
        if c.is_static:
            continue
        b = c.to_record_batch()
        names = [n for n in b.schema.names if ":" in n]
        stages = b.column("stage").to_pylist() if "stage" in b.schema.names else [None] * b.num_rows
        for i, st in enumerate(stages):
            row = {}
            for n in names:
                v = b.column(n)[i].as_py()
                row[n] = v[0] if isinstance(v, list) and v and n.endswith((":text", ":scalars", ":media_type")) else v
            out.setdefault(c.entity_path, []).append((st, row))
    return out


@pytest.fixture(scope="module")
def observed(tmp_path_factory):
    from roboart.core.observation_audit import write_observation_recording
    from roboart.core.critics.base import Decision
    from roboart.layouts.audit import observation_blueprint_for

    store = make_synthetic_run(tmp_path_factory.mktemp("obs-audit") / "run", n_nom=20, n_val=20, n_edit=4)
    obs = store.observation_ids("edit")[0]
    key = store.latest_edit_key(obs, "laptop", "overhead")
    checks = [[{"name": "laptop area", "value": 0.01 * (i + 1), "limit": 0.02, "op": ">=", "passed": i >= 1}]
              for i in range(4)]
    store.save_decision("checked", key, obs, "laptop", "overhead", Decision(True, 2, "measured", "critic", checks),
                        {"name": "checking"})
    path, counts = write_observation_recording(store, store.root / "audit-obs" / f"{obs}.rrd", obs, ["laptop"],
                                               blueprint=observation_blueprint_for(store, obs, ["laptop"]))
    yield store, obs, path, counts
    store.close()


def test_one_observation_is_followed_on_the_stage_timeline(observed):
    store, obs, path, counts = observed
    ents = _by_entity(path)
    base = f"/edits/laptop/{obs}"
    # 0 the originals, PNG as stored
    for cam in ("overhead", "wrist"):
        [(stage, row)] = ents[f"/observations/{obs}/{cam}"]
        assert stage == 0 and row["EncodedImage:media_type"] == "image/png"
    # 1 every candidate, a JPEG thumbnail of its own
    for cam in ("overhead", "wrist"):
        for i in range(4):
            [(stage, row)] = ents[f"{base}/{cam}/candidates/{i}"]
            assert stage == 1 and row["EncodedImage:media_type"] == "image/jpeg"
    # 2 the critic's checks, per candidate: what was measured against which limit
    [(stage, row)] = ents[f"{base}/overhead/checks"]
    text = row["TextDocument:text"]
    assert stage == 2 and "keeps candidate 2" in text and "| laptop area | 0.03 | >= 0.02 | pass |" in text
    assert "| laptop area | 0.01 | >= 0.02 | FAIL |" in text
    assert ents[f"{base}/overhead/chosen"][0][0] == 2
    # 3 the nearest S_nom observations under each policy, with their distances
    for policy in ("hybrid", "diffusion"):
        [(stage, row)] = ents[f"{base}/neighbours/{policy}/list"]
        lines = row["TextDocument:text"].splitlines()
        assert stage == 3 and len(lines) == 3 and all("nominal_" in ln and "distance" in ln for ln in lines)
        assert {f"{base}/neighbours/{policy}/{r}" for r in (1, 2, 3)} <= set(ents)
    # 4 the score against tau: the stored score and the latest threshold
    for policy in ("hybrid", "diffusion"):
        ids, scores = store.scores(policy, "laptop")
        score = float(dict(zip(ids, scores))[obs])
        [(stage, row)] = ents[f"{base}/score/{policy}"]
        assert stage == 4 and row["Scalars:scalars"] == pytest.approx(score)
        tau = store.thresholds(policy)[-1]["tau"]
        assert ents[f"{base}/tau/{policy}"][0][1]["Scalars:scalars"] == pytest.approx(tau)
        verdict = ents[f"{base}/verdict/{policy}"][0][1]["TextDocument:text"]
        assert ("ANOMALOUS" in verdict) == (score > tau)
    # nothing of another observation or factor, and every entity's data is on screen at the last stage
    assert not [e for e in ents if e.startswith("/edits/") and not e.startswith(base)]
    assert all(st is not None and st <= 4 for rows in ents.values() for st, _r in rows)
    assert counts == {"original": 2, "candidates": 8, "checks": 2, "neighbours": 6, "score": 2}


def test_the_observation_layout_is_the_recordings_default(observed):
    _store, _obs, path, _counts = observed
    reader = rr.chunk.RrdReader(path)
    assert reader.blueprints(), "no default blueprint stored with the recording"

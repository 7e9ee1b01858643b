"""Decision.checks and the reviewer are persisted (schema 2; a schema-1 store migrates and its
decisions still read, as text); human decisions go out as JSON / CSV and into another run only
where the observation, factor, camera and candidates are the same."""
from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from roboart.core.critics.base import Decision
from roboart.core.review_decisions import (DecisionsFileError, content_key, decisions_csv, export_decisions,
                                           import_decisions, read_decisions, write_decisions)
from roboart.core.runstore import RunStore

CHECKS = [[{"name": "light shift", "value": 0.31, "limit": 0.2, "op": ">=", "passed": True, "role": "change"},
           {"name": "top-40% MAE", "value": 9.0, "limit": 12.0, "op": "<=", "passed": True, "role": "keep"}],
          [{"name": "light shift", "value": 0.05, "limit": 0.2, "op": ">=", "passed": False, "role": "change"}]]


def _img(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (8, 8, 3), dtype=np.uint8)


def _cell(store, obs="o1", factor="light_red", cam="overhead", seed=1, decision=None):
    key = f"edit-{obs}-{factor}-{cam}-{seed}"
    store.save_edit(key, obs, factor, cam, "orig", "prompt", {"name": "ed"}, 2, seed,
                    [(_img(seed * 10 + j), {"j": j}) for j in range(2)])
    store.save_decision(f"dec-{key}", key, obs, factor, cam,
                        decision or Decision(True, 0, "candidate 0 passes", checks=CHECKS), {"name": "c"})
    return key


def test_checks_and_reviewer_are_stored(tmp_path):
    store = RunStore.open(tmp_path / "run")
    key = _cell(store)
    assert store.find_decision(f"dec-{key}").checks == CHECKS
    assert store.critic_decision("o1", "light_red", "overhead").checks == CHECKS
    assert store.critic_decision_record("o1", "light_red", "overhead")["checks"] == CHECKS
    _cell(store, cam="wrist", decision=Decision(False, None, "a VLM says: no"))  # a text-only critic
    assert store.critic_decision("o1", "light_red", "wrist").checks is None
    store.set_override("o1", "light_red", "overhead", True, 1, "the other one", reviewer="alice")
    row = store.override_record("o1", "light_red", "overhead")
    assert row["reviewer"] == "alice" and row["best"] == 1 and row["created_at"]
    cells = store.review_cells()
    assert cells[("o1", "light_red", "overhead")]["critic"].checks == CHECKS
    assert cells[("o1", "light_red", "overhead")]["override"]["reviewer"] == "alice"
    assert cells[("o1", "light_red", "wrist")]["override"] is None
    store.close()


def test_a_schema_1_store_migrates_and_its_decisions_still_read(tmp_path):
    run = tmp_path / "run"
    store = RunStore.open(run)
    _cell(store, decision=Decision(True, 1, "old reasoning, as text"))
    store.set_override("o1", "light_red", "overhead", False, None, "old override")
    store.close()
    con = sqlite3.connect(run / "run.sqlite")  # what a store written by schema 1 looks like
    con.execute("ALTER TABLE decisions DROP COLUMN checks")
    con.execute("ALTER TABLE overrides DROP COLUMN reviewer")
    con.execute("ALTER TABLE overrides DROP COLUMN undone_at")  # and of schema 2
    con.execute("DROP TABLE decision_history")
    con.execute("DROP TABLE edit_failures")
    con.execute("UPDATE counters SET value = 1 WHERE name = 'schema_version'")
    con.commit()
    con.close()
    store = RunStore.open(run)
    dec = store.critic_decision("o1", "light_red", "overhead")
    assert dec.reasoning == "old reasoning, as text" and dec.checks is None
    assert store.override_record("o1", "light_red", "overhead")["reviewer"] is None
    assert store.effective_decision("o1", "light_red", "overhead").source == "human"
    store.set_override("o1", "light_red", "overhead", True, 0, reviewer="bob")  # writes work after it
    assert store.override_record("o1", "light_red", "overhead")["reviewer"] == "bob"
    # the override made before is the history's first entry (what it replaced was not recorded then)
    old, new = store.history("o1", "light_red", "overhead")
    assert (old["action"], old["accepted"], old["previous"]) == ("reject", False, None)
    assert (new["action"], new["reviewer"], new["previous"]["accepted"]) == ("accept", "bob", False)
    version = store._con().execute("SELECT value FROM counters WHERE name = 'schema_version'").fetchone()[0]
    assert version == 3
    store.close()


def test_export_and_import_match_on_observation_factor_camera_and_candidates(tmp_path):
    a = RunStore.open(tmp_path / "a")
    for obs in ("o1", "o2", "o3"):
        _cell(a, obs=obs)
    a.set_override("o1", "light_red", "overhead", False, None, "too dark", reviewer="alice")
    a.set_override("o2", "light_red", "overhead", True, 1, reviewer="alice")
    a.set_override("o3", "light_red", "overhead", True, 1, reviewer="alice")
    records = export_decisions(a)
    assert [r["obs_id"] for r in records] == ["o1", "o2", "o3"]
    assert records[0]["content_key"] == content_key([b for _i, b, _p in a.candidates("o1", "light_red", "overhead")])
    j, c, n = write_decisions(a)
    assert n == 3 and j.name == "decisions.json" and c.name == "decisions.csv"
    assert read_decisions(j) == read_decisions(c)  # the two formats carry the same decisions
    assert json.loads(j.read_text())["format"] == "roboart-decisions"

    b = RunStore.open(tmp_path / "b")
    _cell(b, obs="o1")            # the same candidates
    _cell(b, obs="o2", seed=7)    # other candidates: index 1 would be another image
    report = import_decisions(b, read_decisions(c), source="decisions.csv")  # o3 is not edited in b
    assert (report.applied, report.unchanged, dict(report.skipped)) == (
        1, 0, {"other candidates": 1, "not edited in this run": 1})
    assert report.line() == ("decisions from decisions.csv: 1 applied, 0 already there, 2 skipped "
                             "(1 not edited in this run, 1 other candidates)")
    row = b.override_record("o1", "light_red", "overhead")
    assert not row["accepted"] and row["reviewer"] == "alice" and "too dark" in row["reason"]
    assert b.override_record("o2", "light_red", "overhead") is None
    again = import_decisions(b, read_decisions(j), source="decisions.json")
    assert (again.applied, again.unchanged) == (0, 1)  # idempotent
    a.close()
    b.close()


def test_bad_decisions_files_are_one_line(tmp_path):
    p = tmp_path / "d.json"
    p.write_text("{not json")
    with pytest.raises(DecisionsFileError, match="not valid JSON"):
        read_decisions(p)
    p.write_text(json.dumps({"decisions": []}))
    with pytest.raises(DecisionsFileError, match="not a roboart decisions file"):
        read_decisions(p)
    rec = {"obs_id": "o", "factor": "f", "camera": "c", "accepted": True, "best": None, "content_key": "k"}
    p.write_text(json.dumps({"format": "roboart-decisions", "decisions": [rec]}))
    with pytest.raises(DecisionsFileError, match="decision 1: an accepting decision needs 'best'"):
        read_decisions(p)
    q = tmp_path / "d.csv"
    q.write_text(decisions_csv([dict(rec, best=2)]).replace("true", "maybe"))
    with pytest.raises(DecisionsFileError, match="field 'accepted' must be true or false"):
        read_decisions(q)
    with pytest.raises(DecisionsFileError, match="cannot read"):
        read_decisions(tmp_path / "missing.json")

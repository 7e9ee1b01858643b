"""The run store: content-addressed blobs, transactions, cache keys, overrides, concurrent use."""
import json
import multiprocessing as mp
import sqlite3
import threading

import numpy as np
import pytest

from roboart.core import rundb
from roboart.cli import main
from roboart.core.critics.base import Decision
from roboart.core.factors import Factor, written_factor
from roboart.core.cachekeys import cache_key, sha256_bytes
from roboart.core.png import encode_png
from roboart.core.runstore import SCHEMA_VERSION, RunStore, RunStoreError, RunStoreVersionError


def _img(v, size=8):
    rng = np.random.default_rng(v)
    return rng.integers(0, 256, (size, size, 3), dtype=np.uint8)


def test_cache_key_is_canonical():
    a = cache_key(image="ab", prompt="p", editor={"name": "x", "s": 1.0}, n=4, seed=3)
    b = cache_key(seed=3, n=4, editor={"s": 1.0, "name": "x"}, prompt="p", image="ab")
    assert a == b and len(a) == 64
    assert a != cache_key(image="ab", prompt="p", editor={"name": "x", "s": 1.0}, n=4, seed=4)
    assert cache_key(x=np.int64(3), y=(1, 2)) == cache_key(x=3, y=[1, 2])
    with pytest.raises(TypeError):
        cache_key(x=object())


def test_blobs_are_content_addressed_and_lossless(tmp_path):
    store = RunStore.open(tmp_path / "run")
    img = _img(1)
    h = store.put_image(img)
    assert h == sha256_bytes(encode_png(img))
    path = store.blob_path(h)
    assert path == tmp_path / "run" / "blobs" / h[:2] / f"{h[2:]}.png"
    np.testing.assert_array_equal(store.load_image(h), img)
    assert store.put_image(img) == h  # idempotent
    path.write_bytes(path.read_bytes()[:20])
    with pytest.raises(RunStoreError, match="damaged"):
        store.load_image(h)
    with pytest.raises(RunStoreError, match="missing"):
        store.load_image("0" * 64)


def test_open_creates_and_reopens(tmp_path):
    store = RunStore.open(tmp_path / "new" / "run")
    assert (tmp_path / "new" / "run" / "run.sqlite").is_file()
    assert store.config == {}
    store.save_config({"a": 1, "b": [1, 2]})
    store.save_config({"b": [1, 2], "a": 1})  # unchanged: no new row
    store.close()
    again = RunStore.open(tmp_path / "new" / "run")
    assert again.config == {"a": 1, "b": [1, 2]} and again.counts()["runs"] == 1
    assert json.loads((tmp_path / "new" / "run" / "config.json").read_text()) == {"a": 1, "b": [1, 2]}
    assert again._con().execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunStoreError):
        RunStore.open(tmp_path / "file")


def _stored_version(run_dir, set_to=None):
    """The schema version a store records (a plain sqlite3 client); ``set_to`` rewrites it first."""
    con = sqlite3.connect(run_dir / "run.sqlite")
    if set_to is not None:
        con.execute("UPDATE counters SET value = ? WHERE name = 'schema_version'", (set_to,))
        con.commit()
    version = con.execute("SELECT value FROM counters WHERE name = 'schema_version'").fetchone()[0]
    con.close()
    return version


def test_a_new_store_records_the_schema_version(tmp_path):
    RunStore.open(tmp_path / "run").close()
    assert _stored_version(tmp_path / "run") == SCHEMA_VERSION
    RunStore.open(tmp_path / "run").close()  # the same version opens as before
    assert _stored_version(tmp_path / "run") == SCHEMA_VERSION


@pytest.mark.parametrize("version, says", [(SCHEMA_VERSION + 1, "newer than this roboart's"),
                                           (0, "older than this roboart's")])  # no step from version 0
def test_a_store_of_another_schema_version_is_refused_in_one_line(tmp_path, capsys, version, says):
    run = tmp_path / "run"
    store = RunStore.open(run)
    store.save_config({"a": 1})
    store.close()
    _stored_version(run, set_to=version)
    with pytest.raises(RunStoreVersionError, match=f"schema version {version}, {says}"):
        RunStore.open(run)
    assert _stored_version(run) == version  # refused before anything was written
    assert main(["rescore", str(run), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("roboart: error: ") and f"schema version {version}" in err[0], err


def test_an_older_store_is_migrated_on_open(tmp_path, monkeypatch):
    run = tmp_path / "run"
    store = RunStore.open(run)
    store.add_threshold("pol", 0.7, 5, None, "knn-cosine", 0.12)
    store.close()
    monkeypatch.setattr(rundb, "SCHEMA_VERSION", SCHEMA_VERSION + 1)
    monkeypatch.setitem(rundb.MIGRATIONS, SCHEMA_VERSION, ("ALTER TABLE thresholds ADD COLUMN note TEXT",))
    store = RunStore.open(run)
    assert _stored_version(run) == SCHEMA_VERSION + 1
    assert [t["r_nom"] for t in store.thresholds("pol")] == [0.7] and "note" in store.thresholds("pol")[0]
    store.close()


def test_a_failing_migration_leaves_the_store_as_it_was(tmp_path, monkeypatch):
    run = tmp_path / "run"
    RunStore.open(run).close()
    monkeypatch.setattr(rundb, "SCHEMA_VERSION", SCHEMA_VERSION + 1)
    monkeypatch.setitem(rundb.MIGRATIONS, SCHEMA_VERSION, ("ALTER TABLE thresholds ADD COLUMN note TEXT",
                                                            "UPDATE no_such_table SET x = 1"))
    with pytest.raises(sqlite3.OperationalError, match="no_such_table"):
        RunStore.open(run)
    con = sqlite3.connect(run / "run.sqlite")
    assert "note" not in [c[1] for c in con.execute("PRAGMA table_info(thresholds)")]
    con.close()
    assert _stored_version(run) == SCHEMA_VERSION


def _edit(store, key="k1", obs="o1", factor="f", cam="overhead", n=3, seed=5):
    return store.save_edit(key, obs, factor, cam, "orig", "prompt", {"name": "ed"}, n, seed,
                           [(_img(seed * 10 + j), {"j": j}) for j in range(n)])


def test_edit_is_stored_whole_and_found_by_key(tmp_path):
    store = RunStore.open(tmp_path / "run")
    assert store.find_edit("k1") is None
    out = _edit(store)
    assert [i for i, _, _ in out] == [0, 1, 2]
    assert store.find_edit("k1") == out
    assert store.candidates("o1", "f", "overhead") == out
    for _, h, _ in out:
        assert store.has_blob(h)
    assert store.check_integrity() == []


def test_a_failing_transaction_leaves_no_rows(tmp_path, monkeypatch):
    store = RunStore.open(tmp_path / "run")
    original = store._tick

    def boom(con):
        con.execute("INSERT INTO candidates VALUES ('k1', 'o1', 'f', 'overhead', 0, 'x', '{}', '{}', 0)")
        raise RuntimeError("crash between the rows")

    monkeypatch.setattr(store, "_tick", boom)
    with pytest.raises(RuntimeError):
        _edit(store)
    monkeypatch.setattr(store, "_tick", original)
    assert store.counts()["edits"] == 0 and store.counts()["candidates"] == 0
    assert store.find_edit("k1") is None


def test_latest_edit_and_decisions(tmp_path):
    store = RunStore.open(tmp_path / "run")
    a = _edit(store, key="ka", seed=1)
    b = _edit(store, key="kb", seed=2)
    assert store.candidates("o1", "f", "overhead") == b  # latest
    store.save_decision("da", "ka", "o1", "f", "overhead", Decision(True, 1, "a is fine"), {"name": "c"})
    store.save_decision("db", "kb", "o1", "f", "overhead", Decision(False, None, "b is bad"), {"name": "c"})
    assert store.critic_decision("o1", "f", "overhead").reasoning == "b is bad"
    assert store.find_edit("ka") == a  # using an edit again makes it the latest
    assert store.critic_decision("o1", "f", "overhead") == Decision(True, 1, "a is fine", "critic")
    rec = store.critic_decision_record("o1", "f", "overhead")
    assert rec["critic_config"] == {"name": "c"} and rec["created_at"]
    assert store.critic_decision("o2", "f", "overhead") is None


def test_override_wins_keeps_history_and_binds_to_candidates(tmp_path):
    store = RunStore.open(tmp_path / "run")
    _edit(store, key="ka")
    store.save_decision("da", "ka", "o1", "f", "overhead", Decision(False, None, "rejected"), {"name": "c"})
    assert store.effective_decision("o1", "f", "overhead").source == "critic"
    store.set_override("o1", "f", "overhead", True, 2, "candidate 2 is good")
    store.set_override("o1", "f", "overhead", True, 1, "on second thought, 1")
    d = store.effective_decision("o1", "f", "overhead")
    assert d == Decision(True, 1, "on second thought, 1", "human")
    hist = store.overrides("o1", "f", "overhead")
    assert [h["best"] for h in hist] == [2, 1] and all(h["created_at"] for h in hist)
    assert len(store.overrides(latest_only=True)) == 1
    store.set_override("o1", "f", "overhead", False, 2, "reject after all")  # best ignored when rejected
    assert store.effective_decision("o1", "f", "overhead") == Decision(False, None, "reject after all", "human")
    with pytest.raises(RunStoreError, match="'best'"):
        store.set_override("o1", "f", "overhead", True, 7, "no such candidate")
    # new candidates (another editor config): the old override no longer applies
    _edit(store, key="kb", seed=9)
    store.save_decision("db", "kb", "o1", "f", "overhead", Decision(True, 0, "new ok"), {"name": "c"})
    assert store.effective_decision("o1", "f", "overhead").source == "critic"


def test_factors_observations_thresholds_predictions(tmp_path):
    store = RunStore.open(tmp_path / "run")
    f1 = written_factor("light_red", "lighting", {"target_color": "red"}, {"overhead": "p1"}, "i1")
    f2 = written_factor("typed", "background", {}, {"overhead": "p2"}, "i2")
    store.save_factor(f1)
    store.save_factor(f2)
    store.save_factor(written_factor("light_red", "lighting", {"target_color": "red"}, {"overhead": "p1 edited"}, "i1"))
    assert [f.name for f in store.factors()] == ["light_red", "typed"]  # position kept
    assert store.factor("light_red").prompts == {"overhead": "p1 edited"}
    store.record_observations("edit", tmp_path, [("b", 1, {"overhead": "h1"}, "fp1"), ("a", 0, {"overhead": "h0"}, "fp0")])
    assert store.observation_ids("edit") == ["a", "b"]
    assert store.observation("edit", "b")["images"] == {"overhead": "h1"}
    store.add_threshold("pol", 0.7, 5, None, "knn-cosine", 0.12, n_val=10)
    store.add_threshold("pol", 0.9, 5, None, "knn-cosine", float("inf"), n_val=10, source="dashboard")
    th = store.thresholds("pol")
    assert [t["r_nom"] for t in th] == [0.7, 0.9] and th[1]["tau"] == float("inf") and th[1]["source"] == "dashboard"
    assert store.latest_predictions("pol") is None
    store.save_predictions("pol", {"tau": 1.0, "factors": {}})
    store.save_predictions("pol", {"tau": 2.0, "factors": {}})
    assert store.latest_predictions("pol")["tau"] == 2.0


def test_embeddings_written_in_batches(tmp_path):
    store = RunStore.open(tmp_path / "run")
    X = np.random.default_rng(0).normal(size=(7, 5)).astype(np.float32)
    batches = (X[i:i + 3] for i in range(0, 7, 3))
    store.save_embeddings("ek", "pol", {"name": "e"}, "nominal", list("abcdefg"), ["fp"] * 7, batches)
    ids, A = store.embeddings("pol", "nominal")
    assert ids == list("abcdefg") and A.dtype == np.float32
    np.testing.assert_array_equal(A, X)
    ids2, B = store.embeddings("pol", "ek")  # by cache key too
    np.testing.assert_array_equal(B, X)
    assert store.embedding_sets("pol") == ["nominal"]
    with pytest.raises(RunStoreError, match="got 2 rows for 3"):
        store.save_embeddings("bad", "pol", {}, "val", ["a", "b", "c"], ["x"] * 3, iter([X[:2]]))
    assert store.find_embeddings("bad") is None
    assert not list((tmp_path / "run" / "embeddings").glob(".tmp-*"))
    with pytest.raises(RunStoreError, match="no embeddings of 'val'"):
        store.embeddings("pol", "val")


def test_two_threads_write_at_once(tmp_path):
    store = RunStore.open(tmp_path / "run")
    errors = []

    def work(t):
        try:
            for i in range(20):
                store.set_override(f"o{t}", "f", "cam", False, None, f"thread {t} #{i}")
                store.add_threshold(f"p{t}", 0.5, 1, None, "knn-cosine", 0.1)
                store.overrides(f"o{t}")
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert store.counts()["overrides"] == 80 and store.counts()["thresholds"] == 80
    assert len(store._conns) >= 4  # one connection per thread


def _writer_process(run_dir, tag, n):
    store = RunStore.open(run_dir)
    for i in range(n):
        store.add_threshold(tag, 0.5, 1, None, "knn-cosine", float(i))
        store.save_predictions(tag, {"i": i})
    store.close()


def test_two_processes_use_one_run(tmp_path):
    run_dir = tmp_path / "run"
    RunStore.open(run_dir).close()
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer_process, args=(str(run_dir), f"p{k}", 30)) for k in range(2)]
    for p in procs:
        p.start()
    reader = RunStore.open(run_dir)
    seen = 0
    while any(p.is_alive() for p in procs):
        seen = max(seen, len(reader.thresholds()))  # reads while the others write
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert len(reader.thresholds("p0")) == 30 and len(reader.thresholds("p1")) == 30
    assert reader.latest_predictions("p1") == {"i": 29}
    # a plain sqlite3 client sees a consistent database too
    con = sqlite3.connect(run_dir / "run.sqlite")
    assert con.execute("SELECT COUNT(*) FROM predictions").fetchone()[0] == 60
    con.close()


def test_a_stored_factor_that_does_not_read_as_a_program_is_left_out_with_a_warning(tmp_path, caplog):
    store = RunStore.open(tmp_path / "run")
    store.save_factor(written_factor("light_red", "lighting", {"target_color": "red"}, {"overhead": "p"}, "i"))
    store.save_factor(written_factor("mat", "background", {}, {"overhead": "p"}, "i"))
    with store.transaction() as con:  # a changed (or a newer release's) file
        con.execute("UPDATE factors SET category = 'a newer kind' WHERE name = 'mat'")
    again = RunStore.open(tmp_path / "run")
    with caplog.at_level("WARNING", logger="roboart.runstore"):
        assert [f.name for f in again.factors()] == ["light_red"] and again.factor("mat") is None
        again.factors()
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1 and "factor 'mat': category 'a newer kind' has no edit program" in warned[0]

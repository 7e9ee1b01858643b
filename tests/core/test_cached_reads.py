"""What a cached rerun skips, it may skip: unchanged image files are not read again, records that
are already the latest used are not rewritten, and a memoised read follows every change."""
import os
import time

import numpy as np

from pipeline_doubles import FakeCritic, FakeEditor, FakeEmbedder, make_sets, register_doubles, write_config
from roboart.core.config import RunConfig
from roboart.core.critics.base import Decision
from roboart.core.filedigests import RACY_NS
from roboart.core.lazymodule import lazy
from roboart.core.observations import ObservationSet
from roboart.core.run import Run
from roboart.core.runstore import RunStore

register_doubles()


def _pipe(tmp_path, sets):
    config = RunConfig.load(write_config(tmp_path, sets))
    return Run(config, RunStore.open(tmp_path / "run"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": FakeEmbedder()}, audit=False)


def _age(folder, seconds=60):
    """Every file under ``folder`` last modified ``seconds`` ago (not racy: its digest is kept)."""
    past = time.time() - seconds
    for p in folder.rglob("*"):
        if p.is_file():
            os.utime(p, (past, past))


def _reads(monkeypatch):
    seen = []
    real = ObservationSet.image_bytes

    def counted(self, i, camera):
        seen.append((self.root.name, i, camera))
        return real(self, i, camera)

    monkeypatch.setattr(ObservationSet, "image_bytes", counted)
    return seen


def test_unchanged_images_are_not_read_again_and_a_changed_one_is(tmp_path, monkeypatch):
    sets = make_sets(tmp_path / "sets")
    _age(tmp_path / "sets")
    first = _pipe(tmp_path, sets)
    hashes = first.sets.observation_set("nominal").image_hashes
    seen = _reads(monkeypatch)
    again = _pipe(tmp_path, sets)
    assert again.sets.observation_set("nominal").image_hashes == hashes and seen == []

    # another image in place of one (same size even): its stat changed, so it is read and hashed
    data = ObservationSet(sets["nominal"])
    a, b = data.image_path(0, "overhead"), data.image_path(1, "overhead")
    a.write_bytes(b.read_bytes())
    third = _pipe(tmp_path, sets)
    got = third.sets.observation_set("nominal").image_hashes
    assert seen == [("nominal", 0, "overhead")]
    assert got[0]["overhead"] == hashes[1]["overhead"] and got[1:] == hashes[1:]


def test_a_file_hashed_right_after_it_was_written_is_hashed_again(tmp_path, monkeypatch):
    sets = make_sets(tmp_path / "sets")  # just written: racy (RACY_NS) when hashed now
    assert RACY_NS >= 1_000_000_000
    _pipe(tmp_path, sets).sets.observation_set("val")
    seen = _reads(monkeypatch)
    _pipe(tmp_path, sets).sets.observation_set("val")
    assert len(seen) == 2 * len(ObservationSet(sets["val"]))


def test_a_cached_rerun_rewrites_no_latest_use_and_a_switch_back_is_the_latest_again(tmp_path):
    sets = make_sets(tmp_path / "sets")
    pipe = _pipe(tmp_path, sets)
    pipe.run()
    store = pipe.store

    def uses():
        return [sorted(tuple(r) for r in store._query(f"SELECT cache_key, last_used FROM {t}"))
                for t in ("edits", "decisions")]

    before = uses()
    _pipe(tmp_path, sets).run()
    assert uses() == before  # nothing rewritten: every edit and decision already was the latest used

    # edits of another edit seed, then the first seed again: its edits are the latest once more
    factor = pipe.sets.selected_factors()[0]
    oid = pipe.sets.observation_set("edit").data.ids[pipe.sets.edit_indices()[0]]
    first_key = store.latest_edit_key(oid, factor.name, "overhead")
    other = RunConfig.load(write_config(tmp_path, sets))
    other.edit.seed += 1
    Run(other, store, quiet=True, editor=FakeEditor(), critic=FakeCritic(), embedders={"toy": FakeEmbedder()},
             audit=False, allow_config_change=True).run()
    assert store.latest_edit_key(oid, factor.name, "overhead") != first_key
    Run(RunConfig.load(write_config(tmp_path, sets)), store, quiet=True, editor=FakeEditor(), critic=FakeCritic(),
             embedders={"toy": FakeEmbedder()}, audit=False, allow_config_change=True).run()
    assert store.latest_edit_key(oid, factor.name, "overhead") == first_key
    assert store.review_cells()[(oid, factor.name, "overhead")]["edit_key"] == first_key


def test_the_memoised_review_cells_follow_every_change(tmp_path):
    sets = make_sets(tmp_path / "sets")
    pipe = _pipe(tmp_path, sets)
    pipe.run()
    store = pipe.store
    cells = store.review_cells()
    assert store.review_cells() is cells  # nothing changed: the same read
    (oid, factor, cam), cell = next(iter(sorted(cells.items())))
    store.set_override(oid, factor, cam, False, None, reviewer="me")
    assert store.review_cells()[(oid, factor, cam)]["override"]["reviewer"] == "me"
    # a change made through another connection (another process, the dashboard) is seen too
    other = RunStore.open(store.root)
    other.save_decision("k-new", cell["edit_key"], oid, factor, cam, Decision(True, 0, "again", "critic"), {})
    assert store.review_cells()[(oid, factor, cam)]["critic"].reasoning == ""
    assert store.review_cells() is not cells
    other.close()


def test_a_lazy_module_imports_on_first_use():
    m = lazy("json")
    assert "not" not in repr(m) and "imported" not in repr(m)
    assert m.dumps([1]) == "[1]" and "(imported)" in repr(m)
    assert np.asarray(lazy("numpy").zeros(2)).shape == (2,)

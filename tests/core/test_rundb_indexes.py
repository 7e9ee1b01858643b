"""The run store's per-cell lookups use an index: the audit and review ask them for every cell, so a
table scan each made the multi-timestep experiment's predict step minutes slower
(benchmarks/README_scale.md)."""
import sqlite3

import pytest

from roboart.core.runstore import RunStore

# the statements the per-cell reads of editrecords.py run, with one placeholder value each
PER_CELL = {
    "latest_edit_key": ("SELECT cache_key FROM edits WHERE obs_id = ? AND factor = ? AND camera = ? "
                        "ORDER BY last_used DESC LIMIT 1", ("o", "f", "c")),
    "critic_decision": ("SELECT accepted, best, reasoning, source, checks FROM decisions WHERE edit_key = ? "
                        "ORDER BY last_used DESC LIMIT 1", ("k",)),
    "override_for": ("SELECT * FROM overrides WHERE obs_id = ? AND factor = ? AND camera = ? ORDER BY id DESC "
                     "LIMIT 1", ("o", "f", "c")),
}


@pytest.mark.parametrize("name", sorted(PER_CELL))
def test_per_cell_lookups_search_an_index(tmp_path, name):
    RunStore.open(tmp_path / "run").close()
    sql, args = PER_CELL[name]
    with sqlite3.connect(tmp_path / "run" / "run.sqlite") as con:
        plan = " | ".join(row[-1] for row in con.execute("EXPLAIN QUERY PLAN " + sql, args))
    assert "USING INDEX" in plan and "SCAN" not in plan, plan


def test_an_existing_store_gains_the_index_on_open(tmp_path):
    RunStore.open(tmp_path / "run").close()
    with sqlite3.connect(tmp_path / "run" / "run.sqlite") as con:
        con.execute("DROP INDEX decisions_by_edit")        # a store written before the index existed
    RunStore.open(tmp_path / "run").close()
    with sqlite3.connect(tmp_path / "run" / "run.sqlite") as con:
        names = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'index'")}
    assert "decisions_by_edit" in names

"""Review records: edits and their candidate images, the critic's decisions, and human overrides.

An edit is stored whole (its candidate blobs first, then its rows in one transaction) under the
cache key of its inputs; ``find_edit`` marks it as the latest used, so the read API shows the
candidates the last run used. The critic's verdict on those candidates is a decision row; a human
override is appended (history kept, the latest wins).

An override refers to the candidates it was made on: ``set_override`` records the key of the latest
edit of that observation x factor x camera, and ``effective_decision`` (and the pipeline) apply it
only while those candidates are current, so an index never points at a different image.
"""
from __future__ import annotations

import json
import sqlite3
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from .blobstore import BlobStore
from .cachekeys import canonical_json
from .critics.base import Decision
from .rundb import RunDatabase, RunStoreError, now


def _human_decision(row: Mapping[str, Any]) -> Decision:
    """The decision an override row stands for (source "human")."""
    return Decision(bool(row["accepted"]), row["best"], row["reason"] or "human override", "human")


class Verdict(NamedTuple):
    """A decision without its reasoning and checks: what assembling and cache lookups read."""

    accepted: bool
    best: int | None
    source: str


class EditRecords(BlobStore, RunDatabase):
    """The edits, decisions and overrides tables of a run; part of :class:`roboart.core.runstore.RunStore`."""

    # --- edits and candidates ---------------------------------------------------------------
    def find_edit(self, key: str, touch: bool = True) -> list[tuple[int, str, dict[str, Any]]] | None:
        """The candidates of a finished edit with this cache key, or None (marks it latest-used)."""
        con = self._con()
        if con.execute("SELECT 1 FROM edits WHERE cache_key = ?", (key,)).fetchone() is None:
            return None
        if touch:
            self._touch("edits", key)
        rows = con.execute("SELECT idx, blob, params FROM candidates WHERE cache_key = ? ORDER BY idx", (key,)).fetchall()
        return [(r["idx"], r["blob"], json.loads(r["params"])) for r in rows]

    def find_edits(self, keys: Sequence[str], touch: bool = False) -> dict[str, list[str]]:
        """``find_edit`` for many keys at once: each key with a finished edit -> its candidate blobs in
        index order (their params left out), in a few queries; ``touch`` marks them latest used in
        the order of ``keys``."""
        edited = {r["cache_key"] for r in self._rows_for_keys("SELECT cache_key FROM edits", keys)}
        out: dict[str, list[str]] = {k: [] for k in keys if k in edited}
        for r in sorted(self._rows_for_keys("SELECT cache_key, idx, blob FROM candidates", list(out)),
                        key=lambda r: (r["cache_key"], r["idx"])):
            out[r["cache_key"]].append(r["blob"])
        if touch:
            self._touch_latest("edits", list(out), ("obs_id", "factor", "camera"))
        return out

    def save_edit(self, key: str, obs_id: str, factor: str, camera: str, original: str, prompt: str,
                  editor_config: Mapping[str, Any], n: int, seed: int,
                  candidates: Sequence[tuple[np.ndarray, Mapping[str, Any]]]) -> list[tuple[int, str, dict[str, Any]]]:
        """Store the candidate images (blobs first), then the edit and its candidates in one transaction.
        An image may be given as its PNG bytes (``core.png.encode_png``: a worker encoded it)."""
        blobs = [self.put_png_bytes(bytes(img)) if isinstance(img, (bytes, bytearray)) else self.put_image(img)
                 for img, _ in candidates]
        cfg = canonical_json(editor_config)
        out = [(i, h, dict(p)) for i, (h, (_, p)) in enumerate(zip(blobs, candidates))]
        with self.transaction() as con:
            con.execute("DELETE FROM candidates WHERE cache_key = ?", (key,))
            con.execute("INSERT OR REPLACE INTO edits VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, obs_id, factor, camera, original, prompt, cfg, int(n), int(seed), now(), self._tick(con)))
            con.executemany("INSERT INTO candidates VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                            [(key, obs_id, factor, camera, i, h, cfg, canonical_json(p), int(seed)) for i, h, p in out])
        return out

    def edited_factors(self) -> list[str]:
        """Names of the factors with at least one finished edit."""
        return [r["factor"] for r in self._query("SELECT DISTINCT factor FROM edits")]

    def latest_edit_key(self, obs_id: str, factor: str, camera: str) -> str | None:
        rows = self._query("SELECT cache_key FROM edits WHERE obs_id = ? AND factor = ? AND camera = ? "
                           "ORDER BY last_used DESC LIMIT 1", (obs_id, factor, camera))
        return rows[0]["cache_key"] if rows else None

    def candidates(self, obs_id: str, factor: str, camera: str) -> list[tuple[int, str, dict[str, Any]]]:
        """The latest edit's candidates: [(index, blob_hash, params)] (empty if none)."""
        key = self.latest_edit_key(obs_id, factor, camera)
        return [] if key is None else (self.find_edit(key, touch=False) or [])

    # --- decisions --------------------------------------------------------------------------
    def find_decision(self, key: str, touch: bool = True) -> Decision | None:
        rows = self._query("SELECT accepted, best, reasoning, source, checks FROM decisions WHERE cache_key = ?", (key,))
        if not rows:
            return None
        if touch:
            self._touch("decisions", key)
        return self._decision(rows[0])

    def find_verdicts(self, keys: Sequence[str], touch: bool = False) -> dict[str, Verdict]:
        """``find_decision`` for many keys at once, the verdict only (accepted, best, source: no
        reasoning or checks to decode); ``touch`` marks them latest used in the order of ``keys``."""
        rows = self._rows_for_keys("SELECT cache_key, accepted, best, source FROM decisions", keys)
        found = {r["cache_key"]: Verdict(bool(r["accepted"]), r["best"], r["source"]) for r in rows}
        out = {k: found[k] for k in keys if k in found}
        if touch:
            self._touch_latest("decisions", list(out), ("edit_key",))
        return out

    def save_decision(self, key: str, edit_key: str, obs_id: str, factor: str, camera: str, decision: Decision,
                      critic_config: Mapping[str, Any]) -> None:
        checks = None if decision.checks is None else canonical_json(decision.checks)
        with self.transaction() as con:
            con.execute("INSERT OR REPLACE INTO decisions (cache_key, edit_key, obs_id, factor, camera, accepted, best, "
                        "reasoning, source, critic_config, created_at, last_used, checks) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, edit_key, obs_id, factor, camera, int(bool(decision.accepted)),
                         None if decision.best is None else int(decision.best), str(decision.reasoning),
                         decision.source, canonical_json(critic_config), now(), self._tick(con), checks))

    @staticmethod
    def _decision(r: sqlite3.Row) -> Decision:
        checks = r["checks"] if "checks" in r.keys() else None
        return Decision(bool(r["accepted"]), r["best"], r["reasoning"], r["source"],
                        None if checks is None else json.loads(checks))

    def critic_decision(self, obs_id: str, factor: str, camera: str) -> Decision | None:
        """The critic's latest verdict on the current candidates (source critic | critic-failure)."""
        key = self.latest_edit_key(obs_id, factor, camera)
        if key is None:
            return None
        rows = self._query("SELECT accepted, best, reasoning, source, checks FROM decisions WHERE edit_key = ? "
                           "ORDER BY last_used DESC LIMIT 1", (key,))
        return self._decision(rows[0]) if rows else None

    def critic_decision_record(self, obs_id: str, factor: str, camera: str) -> dict[str, Any] | None:
        """Like critic_decision, with created_at and the critic configuration."""
        key = self.latest_edit_key(obs_id, factor, camera)
        rows = self._query("SELECT * FROM decisions WHERE edit_key = ? ORDER BY last_used DESC LIMIT 1", (key,))
        if not rows:
            return None
        d = dict(rows[0])
        d["accepted"], d["critic_config"] = bool(d["accepted"]), json.loads(d["critic_config"])
        d["checks"] = None if d.get("checks") is None else json.loads(d["checks"])
        return d

    # --- overrides --------------------------------------------------------------------------
    def set_override(self, obs_id: str, factor: str, camera: str, accepted: bool, best: int | None,
                     reason: str = "", reviewer: str | None = None, action: str | None = None) -> int:
        """Record a human decision (appended: history is kept, the latest wins) and who made it
        (``reviewer``; None: not said), with an entry in the review history (``action``: accept |
        reject | choose | import; default from ``accepted``) naming the decision it replaced. Returns its id."""
        edit_key = self.latest_edit_key(obs_id, factor, camera)
        if accepted:
            cands = [] if edit_key is None else (self.find_edit(edit_key, touch=False) or [])
            if best is None or not 0 <= int(best) < len(cands):
                raise RunStoreError(f"override of {obs_id}/{factor}/{camera}: 'best' must index one of the "
                                    f"{len(cands)} candidates, got {best!r}")
        else:
            best = None
        best = None if best is None else int(best)
        with self.transaction() as con:
            previous = self._in_effect(obs_id, factor, camera, edit_key)
            cur = con.execute("INSERT INTO overrides (obs_id, factor, camera, accepted, best, reason, edit_key, "
                              "created_at, reviewer) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                              (obs_id, factor, camera, int(bool(accepted)), best,
                               str(reason), edit_key, now(), None if reviewer is None else str(reviewer)))
            oid = int(cur.lastrowid)
            self._log_history(con, obs_id, factor, camera, action or ("accept" if accepted else "reject"),
                              {"accepted": bool(accepted), "best": best, "source": "human"}, previous,
                              reviewer, oid, edit_key)
            return oid

    def undo_override(self, obs_id: str, factor: str, camera: str, reviewer: str | None = None) -> dict[str, Any] | None:
        """Undo the latest human decision of a cell still in effect: it is marked undone (kept in the
        store), the one before it (or the critic's) holds again, and the undo is a history entry.
        Returns the decision now in effect (as ``history`` writes it), or None: nothing to undo."""
        edit_key = self.latest_edit_key(obs_id, factor, camera)
        with self.transaction() as con:
            rows = con.execute("SELECT id FROM overrides WHERE obs_id = ? AND factor = ? AND camera = ? AND "
                               "undone_at IS NULL ORDER BY id DESC LIMIT 1", (obs_id, factor, camera)).fetchall()
            if not rows:
                return None
            previous = self._in_effect(obs_id, factor, camera, edit_key)
            con.execute("UPDATE overrides SET undone_at = ? WHERE id = ?", (now(), rows[0]["id"]))
            after = self._in_effect(obs_id, factor, camera, edit_key) or {"accepted": None, "best": None,
                                                                          "source": "none"}
            self._log_history(con, obs_id, factor, camera, "undo", after, previous, reviewer, int(rows[0]["id"]),
                              edit_key)
            return after

    def _in_effect(self, obs_id: str, factor: str, camera: str, edit_key: str | None) -> dict[str, Any] | None:
        """The decision in effect on a cell, as a history value: accepted, best, source (and reviewer)."""
        r = self.override_record(obs_id, factor, camera, edit_key)
        if r is not None:
            return {"accepted": bool(r["accepted"]), "best": r["best"], "source": "human",
                    "reviewer": r.get("reviewer"), "at": r.get("created_at")}
        d = self.critic_decision(obs_id, factor, camera)
        return None if d is None else {"accepted": bool(d.accepted), "best": d.best, "source": d.source}

    def _log_history(self, con: sqlite3.Connection, obs_id: str, factor: str, camera: str, action: str,
                     value: Mapping[str, Any], previous: Mapping[str, Any] | None, reviewer: str | None,
                     override_id: int | None, edit_key: str | None) -> None:
        acc = value.get("accepted")
        con.execute("INSERT INTO decision_history (obs_id, factor, camera, action, accepted, best, source, previous, "
                    "reviewer, created_at, override_id, edit_key) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (obs_id, factor, camera, action, None if acc is None else int(bool(acc)), value.get("best"),
                     str(value.get("source") or "none"), None if previous is None else canonical_json(previous),
                     None if reviewer is None else str(reviewer), now(), override_id, edit_key))

    def history(self, obs_id: str | None = None, factor: str | None = None,
                camera: str | None = None) -> list[dict[str, Any]]:
        """The review history (oldest first), filtered: every accept / reject / choose / undo / import
        with who, when, the decision it left in effect (accepted, best, source) and the one it replaced
        (``previous``: a dict, or None where nothing was decided or it was not recorded)."""
        where, args = [], []
        for col, val in (("obs_id", obs_id), ("factor", factor), ("camera", camera)):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        rows = [dict(r) for r in self._query("SELECT * FROM decision_history" +
                                             (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY id", args)]
        for r in rows:
            r["accepted"] = None if r["accepted"] is None else bool(r["accepted"])
            r["previous"] = None if r["previous"] is None else json.loads(r["previous"])
        return rows

    def overrides(self, obs_id: str | None = None, factor: str | None = None, camera: str | None = None,
                  latest_only: bool = False) -> list[dict[str, Any]]:
        """Override rows (oldest first, undone ones with ``undone_at``), filtered; ``latest_only`` keeps
        the winner per cell (an undone one never wins)."""
        where, args = [], []
        for col, val in (("obs_id", obs_id), ("factor", factor), ("camera", camera)):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        sql = "SELECT * FROM overrides" + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY id"
        rows = [dict(r) for r in self._query(sql, args)]
        for r in rows:
            r["accepted"] = bool(r["accepted"])
        if latest_only:
            latest: dict[tuple[str, str, str], dict[str, Any]] = {}
            for r in rows:
                if r.get("undone_at") is not None:
                    continue
                latest[(r["obs_id"], r["factor"], r["camera"])] = r
            rows = list(latest.values())
        return rows

    def overrides_in_effect(self, factor: str) -> dict[tuple[str, str], tuple[str | None, Decision]]:
        """The latest override (not undone) of each (obs_id, camera) of ``factor``: the edit key it was
        made on and the decision ``override_for`` gives for it. One query for a whole factor."""
        out: dict[tuple[str, str], tuple[str | None, Decision]] = {}
        for r in self._query("SELECT * FROM overrides WHERE factor = ? AND undone_at IS NULL ORDER BY id", (factor,)):
            out[(r["obs_id"], r["camera"])] = (r["edit_key"], _human_decision(r))
        return out

    def override_for(self, obs_id: str, factor: str, camera: str, edit_key: str | None) -> Decision | None:
        """The latest human override of this cell made on the candidates ``edit_key`` (or on none recorded)."""
        r = self.override_record(obs_id, factor, camera, edit_key)
        if r is None:
            return None
        return _human_decision(r)

    def override_record(self, obs_id: str, factor: str, camera: str, edit_key: str | None = None) -> dict[str, Any] | None:
        """The row of the override that ``override_for`` applies (id, accepted, best, reason, edit_key,
        created_at, reviewer), or None; ``edit_key`` None: the cell's latest edit."""
        if edit_key is None:
            edit_key = self.latest_edit_key(obs_id, factor, camera)
        rows = self._query("SELECT * FROM overrides WHERE obs_id = ? AND factor = ? AND camera = ? "
                           "AND undone_at IS NULL ORDER BY id DESC LIMIT 1", (obs_id, factor, camera))
        if not rows:
            return None
        r = dict(rows[0])
        if r["edit_key"] is not None and edit_key is not None and r["edit_key"] != edit_key:
            return None  # made on other candidates: the index would point at a different image
        r["accepted"] = bool(r["accepted"])
        return r

    def review_cells(self) -> dict[tuple[str, str, str], dict[str, Any]]:
        """Every edited (obs_id, factor, camera) at once, for a review queue: its latest edit's key and
        candidate blobs, the critic's latest decision on them (``Decision``, reasoning left out) and the
        override ``override_for`` applies (its row, or None). Three queries, however large the run,
        made again only when the run changed since (``_memo``: the value is shared, read-only)."""
        return self._memo("review_cells", self._review_cells)

    def _review_cells(self) -> dict[tuple[str, str, str], dict[str, Any]]:
        cells: dict[tuple[str, str, str], dict[str, Any]] = {}
        for r in self._query("SELECT obs_id, factor, camera, cache_key FROM edits ORDER BY last_used"):
            cells[(r["obs_id"], r["factor"], r["camera"])] = {"edit_key": r["cache_key"], "blobs": [],
                                                               "critic": None, "override": None}
        by_key = {c["edit_key"]: c for c in cells.values()}
        for r in self._query("SELECT cache_key, blob FROM candidates ORDER BY cache_key, idx"):
            c = by_key.get(r["cache_key"])
            if c is not None:
                c["blobs"].append(r["blob"])
        for r in self._query("SELECT edit_key, accepted, best, '' AS reasoning, source, checks FROM decisions "
                             "ORDER BY last_used"):
            c = by_key.get(r["edit_key"])
            if c is not None:
                c["critic"] = self._decision(r)
        for r in self._query("SELECT * FROM overrides WHERE undone_at IS NULL ORDER BY id"):
            c = cells.get((r["obs_id"], r["factor"], r["camera"]))
            if c is None:
                continue
            row = dict(r)
            row["accepted"] = bool(row["accepted"])
            ok = row["edit_key"] is None or row["edit_key"] == c["edit_key"]
            c["override"] = row if ok else None  # the latest wins, also when it was made on other candidates
        return cells

    def factor_cells(self, factor: str) -> dict[tuple[str, str], tuple[list[tuple[int, str, dict[str, Any]]],
                                                                     Decision | None, Decision | None]]:
        """Each edited (obs_id, camera) of ``factor``: what ``candidates``, ``critic_decision`` and
        ``effective_decision`` give for it, in four queries for the whole factor instead of about
        eight a cell (the audit recording reads every cell)."""
        latest: dict[tuple[str, str], str] = {}
        for r in self._query("SELECT obs_id, camera, cache_key FROM edits WHERE factor = ? ORDER BY last_used",
                             (factor,)):
            latest[(r["obs_id"], r["camera"])] = r["cache_key"]  # the latest used wins, as latest_edit_key's
        keys = list(dict.fromkeys(latest.values()))
        cands: dict[str, list[tuple[int, str, dict[str, Any]]]] = {k: [] for k in keys}
        for r in sorted(self._rows_for_keys("SELECT cache_key, idx, blob, params FROM candidates", keys),
                        key=lambda r: (r["cache_key"], r["idx"])):
            cands[r["cache_key"]].append((r["idx"], r["blob"], json.loads(r["params"])))
        critic: dict[str, Decision] = {}
        for r in sorted(self._rows_for_keys("SELECT edit_key, accepted, best, reasoning, source, checks, last_used "
                                            "FROM decisions", keys, column="edit_key"), key=lambda r: r["last_used"]):
            critic[r["edit_key"]] = self._decision(r)
        human = self.overrides_in_effect(factor)
        out = {}
        for cell, key in latest.items():
            dec, (made_on, override) = critic.get(key), human.get(cell, (None, None))
            applies = override is not None and (made_on is None or made_on == key)  # as override_for
            out[cell] = (cands[key], dec, override if applies else dec)
        return out

    def effective_decision(self, obs_id: str, factor: str, camera: str) -> Decision | None:
        """The human override if any (source "human"), else the critic's decision."""
        key = self.latest_edit_key(obs_id, factor, camera)
        return self.override_for(obs_id, factor, camera, key) or self.critic_decision(obs_id, factor, camera)

    # --- edit failures ----------------------------------------------------------------------
    def record_edit_failure(self, key: str, obs_id: str, factor: str, camera: str, reason: str) -> None:
        """An edit that failed (the cell stays unedited and is retried next run), with its one-line reason."""
        with self.transaction() as con:
            con.execute("INSERT INTO edit_failures (obs_id, factor, camera, cache_key, reason, created_at) "
                        "VALUES (?, ?, ?, ?, ?, ?)", (obs_id, factor, camera, key, str(reason), now()))

    def edit_failures(self, factor: str | None = None) -> dict[tuple[str, str, str], str]:
        """(obs_id, factor, camera) -> the latest failure's reason, for cells that have no edit now
        (a later successful edit of the cell supersedes its failures)."""
        sql = ("SELECT f.obs_id, f.factor, f.camera, f.reason FROM edit_failures f WHERE NOT EXISTS "
               "(SELECT 1 FROM edits e WHERE e.obs_id = f.obs_id AND e.factor = f.factor AND e.camera = f.camera)")
        args: list[Any] = []
        if factor is not None:
            sql += " AND f.factor = ?"
            args.append(factor)
        out: dict[tuple[str, str, str], str] = {}
        for r in self._query(sql + " ORDER BY f.id", args):
            out[(r["obs_id"], r["factor"], r["camera"])] = r["reason"]
        return out

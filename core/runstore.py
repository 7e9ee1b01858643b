"""The run store: one directory per run holding every record of the pipeline.

Layout::

    RUN_DIR/
      run.sqlite            every record (core/rundb.py: tables, schema version, connections)
      blobs/ab/cdef....png  content-addressed images (core/blobstore.py): the originals of the
                            edited set and every edit candidate
      embeddings/<key>.npy  (N, D) float32 embeddings, one file per (policy, observation set)
      config.json           the exact configuration of the latest run (also in the ``runs`` table)
      predictions.json      {"policies": {NAME: <pred.json of `roboart predict`>}}
      report.md             short Markdown report (core/report.py)
      audit.rrd             Rerun recording (core/audit.py)
      run.lock              held while a pipeline runs; names the holder's pid (core/runlock.py)

:class:`RunStore` is that directory. It is put together from one part per kind of record:
``RunDatabase`` (core/rundb.py), ``BlobStore`` (core/blobstore.py), ``EditRecords`` (edits,
decisions, overrides: core/editrecords.py) and ``ScoreRecords`` (embeddings, scores, thresholds,
predictions: core/scorerecords.py); this module adds the run's configuration, observations and
factors, its top-level files, the lock and the bookkeeping.

Crash safety: a stage writes its blob or array file first (temporary name, then an atomic
rename) and only then its rows, in one transaction. A crash (even SIGKILL) therefore leaves a
finished record or none; a file without a row is harmless (content-addressed, rewritten next time).
``RunStore.open(dir, durable=True)`` also fsyncs files before their rows (power-loss safety).

Caching: every stage record carries ``cache_key(**parts)`` (core/cachekeys.py) of its inputs. The
pipeline looks a key up before computing, so re-running an unchanged run recomputes nothing and an
interrupted run resumes. ``find_*`` marks a record as the latest used, so the read API shows what
the last run used.

Concurrency: the CLI and the dashboard may use one run at the same time, from several processes
and threads. A pipeline run (edit, critique, embed) holds ``store.lock()``; reading, overrides and
threshold changes need no lock. Opening a store removes the temporary files killed writers left:
``embeddings/.tmp-*.npy`` when no run holds the lock, the others (named by their writer's pid)
when that process is gone (``RunStore._remove_orphans``).

Public read API (used by the dashboard; everything returns plain Python / numpy objects)::

    store = RunStore.open(run_dir)                 # creates the directory and schema if missing
    store.config                                   # dict: the exact configuration (or {})
    store.factors() -> list[Factor]                # every factor of this run, in insertion order
    store.factor(name) -> Factor | None
    store.observation_ids(set_name) -> list[str]   # set_name: "nominal" | "val" | "edit"
    store.observation(set_name, obs_id) -> dict    # {"obs_id","set_name","source_dir","idx","images","fingerprint"}
    store.original_image(obs_id, camera, set_name="edit") -> (H, W, 3) uint8
    store.candidates(obs_id, factor, camera) -> list[(index, blob_hash, params)]   # latest edit
    store.load_image(blob_hash) -> (H, W, 3) uint8
    store.critic_decision(obs_id, factor, camera) -> Decision | None               # latest critic verdict
    store.effective_decision(obs_id, factor, camera) -> Decision | None            # override wins ("human")
    store.set_override(obs_id, factor, camera, accepted, best, reason) -> int      # appends history
    store.overrides(obs_id=None, factor=None, camera=None, latest_only=False) -> list[dict]
    store.undo_override(obs_id, factor, camera, reviewer=None) -> dict | None     # the one before holds again
    store.history(obs_id=None, factor=None, camera=None) -> list[dict]  # who, when, action, value, previous
    store.edit_failures(factor=None) -> {(obs_id, factor, camera): reason}         # cells whose edit failed
    store.embeddings(policy, key) -> (ids, (N, D) array)  # key: "nominal" | "val" | factor name | cache key
    store.embedding_sets(policy) -> list[str]
    store.embedding_records(policy) -> list[dict]    # cache_key, set_name, ids, fingerprints, dim, file, ...
    store.edited_factors() -> list[str]             # factors with at least one finished edit
    store.scores(policy, set_name) -> (ids, scores) | None                         # latest
    store.add_threshold(policy, r_nom, k, n_nom, score, tau, threshold="conformal", n_val=None, source="cli") -> int
    store.thresholds(policy) -> list[dict]          # history, oldest first
    store.save_predictions(policy, pred_json) -> int
    store.latest_predictions(policy) -> dict | None
    store.policies() -> list[str]                   # policies with predictions or embeddings
    store.counts() -> dict                          # rows per table (for reports and tests)

Write API (the pipeline; each call is one transaction, files before rows)::

    store.save_config(config_json)                 store.save_factor(factor)
    store.record_observations(set_name, source_dir, [(obs_id, index, {camera: hash}, fingerprint)])
    store.put_png_bytes(data) / store.put_image(img) -> blob hash
    store.find_edit(key) / store.save_edit(key, obs_id, factor, camera, original, prompt, editor_config,
                                           n, seed, [(image, params)]) -> [(index, blob, params)]
    store.find_decision(key) / store.save_decision(key, edit_key, obs_id, factor, camera, decision, critic_config)
    store.find_embeddings(key) / store.save_embeddings(key, policy, policy_config, set_name, ids,
                                                       fingerprints, batches) -> (N, D) array
    store.find_scores(key) / store.save_scores(key, policy, set_name, embedding_key, nominal_key, score,
                                               k, n_nom, seed, ids, scores)
    store.write_file(name, text)                   store.check_integrity() -> [problems]

Secrets: every text the store writes passes ``core.secrets.redact`` (the SQL arguments of each
statement, config.json and the top-level files), so a known API key an API echoed into a critic's
reasoning or an error message never lands in the run.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import sqlite3
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from . import runlock
from .blobstore import atomic_write
from .cachekeys import canonical_json
from .editrecords import EditRecords
from .factors import Factor, FactorError, written_factor
from .filedigests import FileDigests
from .rundb import SCHEMA_VERSION, RunStoreError, RunStoreVersionError, now
from .scorerecords import ScoreRecords
from .secrets import redact, redact_obj

log = logging.getLogger("roboart.runstore")

__all__ = ["RunStore", "RunStoreError", "RunStoreVersionError", "SCHEMA_VERSION", "pid_alive"]


STALE_S = 24 * 3600  # a temporary file untouched this long has no live writer (each is written in one go)
# .tmp-PID-XXXXXXXX (atomic_write), .NAME.tmp-PID-TID (the audit recording), or an older roboart's
# .tmp-XXXXXXXX (atomic_write without the pid)
_TMP_NAME = re.compile(r"^(?:\.tmp-(?P<pid>\d+)-[a-z0-9_]{8}|\.[^/]+\.tmp-(?P<pid2>\d+)-\d+|\.tmp-[a-z0-9_]{8}"
                       r"|\.[^/]+\.jpg\.(?P<pid3>\d+))$")  # the last: audit-cache/.KEY.jpg.PID (core/audit.py)


def _stale(path: Path) -> bool:
    """Whether the temporary file ``path`` (named as _TMP_NAME says) has no live writer: its pid's
    process is gone, or it has not been written to for STALE_S."""
    m = _TMP_NAME.match(path.name)
    pid = m and (m.group("pid") or m.group("pid2") or m.group("pid3"))
    if pid and not pid_alive(int(pid)):
        return True
    return time.time() - path.lstat().st_mtime > STALE_S


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` may be running on this machine: False only when it certainly is not
    (so a temporary file named by a pid is removed only when its writer is gone)."""
    if pid <= 0 or pid == os.getpid():
        return pid > 0
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, OverflowError):  # PermissionError: another user's process
        return True
    return True


class RunStore(EditRecords, ScoreRecords, FileDigests):
    """A run directory (see the module docstring). Safe to share between threads and processes."""

    def __init__(self, root: str | os.PathLike, durable: bool = False) -> None:
        self.root = Path(root).resolve()
        if self.root.exists() and not self.root.is_dir():
            raise RunStoreError(f"{self.root}: a run must be a directory")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # under a file, under /proc, no permission, ...
            raise RunStoreError(f"{self.root}: cannot create the run directory "
                                f"({exc.strerror or type(exc).__name__})") from None
        self.blob_dir = self.root / "blobs"
        self.embedding_dir = self.root / "embeddings"
        self._source_sets: dict[str, Any] = {}
        self._unreadable: set[str] = set()  # stored factors that do not read as a program (warned once)
        super().__init__(self.root / "run.sqlite", durable)  # refuses a store of another schema version
        self._remove_orphans()

    @classmethod
    def open(cls, root: str | os.PathLike, durable: bool = False) -> "RunStore":
        """Open the run directory ``root``, creating it (and its schema) if missing.

        Every record survives a killed process (SIGKILL included). ``durable=True`` also survives
        a power loss: blobs are fsync'ed before their rows and SQLite runs ``synchronous=FULL``
        (about 5 ms more per image on an ordinary disk).
        """
        return cls(root, durable=durable)

    # --- hygiene and the run lock ------------------------------------------------------------
    def _remove_orphans(self) -> None:
        """Delete the temporary files killed writers left behind, never a live writer's:

        - ``.tmp-PID-*`` (``atomic_write``: the top-level files, blobs) and ``.NAME.tmp-PID-TID``
          (the audit recording) in the run folder and ``blobs/*/``, and ``audit-cache/.KEY.jpg.PID``
          (the recording's thumbnails), when process PID is gone;
          and any of them (one without a pid: an older roboart's) untouched for ``STALE_S``;
        - ``embeddings/.tmp-*.npy``: embeddings are written only under the run lock, so when it is
          free no such file is being written (when another process holds it, its files are left
          alone: it cleaned up when it took the lock)."""
        for tmp in self._temporary_files():
            with contextlib.suppress(OSError):
                if _stale(tmp):
                    tmp.unlink()
        if not any(self.embedding_dir.glob(".tmp-*.npy")):
            return
        with contextlib.suppress(RunStoreError):
            with self.lock("cleaning up after a killed run"):
                pass  # taking the lock the first time in this process removes them

    def _temporary_files(self) -> list[Path]:
        found = [p for p in self.root.glob(".*") if _TMP_NAME.match(p.name)]
        if self.blob_dir.is_dir():
            found += [p for p in self.blob_dir.glob("*/.tmp-*") if _TMP_NAME.match(p.name)]
        return found + [p for p in (self.root / "audit-cache").glob(".*.jpg.*") if _TMP_NAME.match(p.name)]

    def _unlink_tmp_embeddings(self) -> None:
        for tmp in self.embedding_dir.glob(".tmp-*.npy"):
            with contextlib.suppress(OSError):
                tmp.unlink()

    def lock(self, what: str = "a run") -> contextlib.AbstractContextManager[None]:
        """Hold ``RUN_DIR/run.lock`` for ``what`` (core/runlock.py): a second process that asks for
        it while it is held gets a RunStoreError at once. Re-entrant within a process."""
        return runlock.hold(self.root, what, on_first_hold=self._unlink_tmp_embeddings)

    # --- configuration ----------------------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        rows = self._query("SELECT config FROM runs ORDER BY id DESC LIMIT 1")
        return json.loads(rows[0]["config"]) if rows else {}

    def save_config(self, config: Mapping[str, Any]) -> None:
        """Record the exact configuration (a new row only when it changed) and write config.json."""
        config = redact_obj(dict(config))
        text = canonical_json(config)
        with self.transaction() as con:
            last = con.execute("SELECT config FROM runs ORDER BY id DESC LIMIT 1").fetchone()
            if last is None or canonical_json(json.loads(last["config"])) != text:
                con.execute("INSERT INTO runs (config, created_at) VALUES (?, ?)", (text, now()))
        atomic_write(self.root / "config.json", json.dumps(config, indent=2, sort_keys=True).encode())

    # --- observations -----------------------------------------------------------------------
    def record_observations(self, set_name: str, source_dir: str | os.PathLike,
                            rows: Iterable[tuple[str, int, Mapping[str, str], str]]) -> None:
        """Record the observations of one set: (obs_id, index, {camera: image hash}, fingerprint)."""
        src = str(Path(source_dir).resolve())
        data = [(set_name, oid, src, int(idx), canonical_json(dict(images)), fp) for oid, idx, images, fp in rows]
        with self.transaction() as con:
            con.execute("DELETE FROM observations WHERE set_name = ?", (set_name,))
            con.executemany("INSERT INTO observations VALUES (?, ?, ?, ?, ?, ?)", data)

    def observation_rows(self, set_name: str) -> list[tuple[str, int, dict[str, str]]]:
        """(obs_id, index, {camera: image hash}) of one recorded set, in file order."""
        return [(r["obs_id"], int(r["idx"]), json.loads(r["images"])) for r in self._query(
            "SELECT obs_id, idx, images FROM observations WHERE set_name = ? ORDER BY idx", (set_name,))]

    def observation_ids(self, set_name: str) -> list[str]:
        return [r["obs_id"] for r in self._query(
            "SELECT obs_id FROM observations WHERE set_name = ? ORDER BY idx", (set_name,))]

    def observation(self, set_name: str, obs_id: str) -> dict[str, Any] | None:
        rows = self._query("SELECT * FROM observations WHERE set_name = ? AND obs_id = ?", (set_name, obs_id))
        if not rows:
            return None
        d = dict(rows[0])
        d["images"] = json.loads(d["images"])
        return d

    def original_image(self, obs_id: str, camera: str, set_name: str = "edit") -> np.ndarray:
        """The unedited image: from the blob store if present, else from the source ObservationSet."""
        rec = self.observation(set_name, obs_id)
        if rec is None:
            raise RunStoreError(f"{self.root}: no observation {obs_id!r} in set {set_name!r}")
        h = rec["images"].get(camera)
        if h and self.has_blob(h):
            return self.load_image(h)
        from .observations import ObservationSet, load_png

        with self._conns_lock:  # the index of a large set is read once, not per image
            data = self._source_sets.get(rec["source_dir"])
            if data is None:
                data = self._source_sets[rec["source_dir"]] = ObservationSet(rec["source_dir"])
        return load_png(data.image_path(rec["idx"], camera), where=f"observation {obs_id} camera {camera!r}")

    # --- factors ----------------------------------------------------------------------------
    def save_factor(self, factor: Factor) -> None:
        """Insert or update a factor (exact prompts); keeps its original position."""
        with self.transaction() as con:
            row = con.execute("SELECT seq FROM factors WHERE name = ?", (factor.name,)).fetchone()
            seq = row["seq"] if row else int(con.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM factors").fetchone()[0])
            ident = factor.identity  # the written form: the stored row reads back as the same factor
            con.execute("INSERT OR REPLACE INTO factors VALUES (?, ?, ?, ?, ?, ?, ?)",
                        (factor.name, ident["category"], canonical_json(ident["params"]),
                         canonical_json(factor.prompts), factor.instruction, now(), seq))

    def factors(self) -> list[Factor]:
        """Every stored factor that reads as an edit program (a row that does not, from a changed or
        newer file, is left out with a one-line warning)."""
        out = [self._factor(r) for r in self._query("SELECT * FROM factors ORDER BY seq")]
        return [f for f in out if f is not None]

    def factor(self, name: str) -> Factor | None:
        rows = self._query("SELECT * FROM factors WHERE name = ?", (name,))
        return self._factor(rows[0]) if rows else None

    def _factor(self, r: sqlite3.Row) -> Factor | None:
        try:
            return written_factor(r["name"], r["category"], json.loads(r["params"]), json.loads(r["prompts"]),
                                  r["instruction"])
        except (FactorError, ValueError, TypeError) as exc:
            why = f"{self.root / 'run.sqlite'}: {str(exc).splitlines()[0][:300]}; that factor is left out"
            if why not in self._unreadable:
                self._unreadable.add(why)
                log.warning("%s", why)
            return None

    def policies(self) -> list[str]:
        names = [r["policy"] for r in self._query("SELECT policy FROM predictions UNION SELECT policy FROM embeddings")]
        cfg = [p.get("name") for p in self.config.get("policies", [])]
        return [p for p in cfg if p in names] + sorted(set(names) - set(cfg))

    def write_file(self, name: str, text: str) -> Path:
        """Atomically write a top-level file of the run (predictions.json, report.md)."""
        path = self.root / name
        atomic_write(path, redact(text).encode())
        return path

    # --- bookkeeping ------------------------------------------------------------------------
    def counts(self) -> dict[str, int]:
        tables = ["runs", "observations", "factors", "edits", "candidates", "decisions", "overrides",
                  "embeddings", "scores", "thresholds", "predictions"]
        return {t: int(self._query(f"SELECT COUNT(*) FROM {t}")[0][0]) for t in tables}

    def check_integrity(self) -> list[str]:
        """Problems found: candidate rows whose blob is missing or damaged, edits without all candidates."""
        problems = []
        for r in self._query("SELECT cache_key, idx, blob FROM candidates"):
            try:
                self.load_image(r["blob"])
            except RunStoreError as exc:
                problems.append(str(exc))
        for r in self._query("SELECT e.cache_key, e.n, COUNT(c.idx) AS m FROM edits e LEFT JOIN candidates c "
                             "ON c.cache_key = e.cache_key GROUP BY e.cache_key"):
            if r["m"] == 0:
                problems.append(f"edit {r['cache_key']} has no candidates")
        for r in self._query("SELECT cache_key, file FROM embeddings"):
            if not (self.root / r["file"]).is_file():
                problems.append(f"embedding {r['cache_key']}: file {r['file']} is missing")
        return problems

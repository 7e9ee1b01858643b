"""The run store: one directory per run holding every record of the pipeline (issue 2, "Run store").

Layout::

    RUN_DIR/
      run.sqlite            every record (stdlib sqlite3 in WAL mode, see the tables below)
      blobs/ab/cdef....png  content-addressed images: sha256 of the PNG bytes, first two hex digits
                            as a folder (originals of the edited set and every edit candidate)
      embeddings/<key>.npy  (N, D) float32 embeddings, one file per (policy, observation set)
      config.json           the exact configuration of the latest run (also in the ``runs`` table)
      predictions.json      {"policies": {NAME: <pred.json of `roboart predict`>}}
      report.md             short Markdown report (core/report.py)
      audit.rrd             Rerun recording (core/audit.py)
      run.lock              held (flock) while a pipeline runs; names the holder's pid

Crash safety: a stage writes its blob or array file first (temporary name, then an atomic
rename) and only then its rows, in one transaction. A crash (even SIGKILL) therefore leaves a
finished record or none; a file without a row is harmless (content-addressed, rewritten next time).
``RunStore.open(dir, durable=True)`` also fsyncs files before their rows (power-loss safety).

Caching: every stage record carries ``cache_key(**parts)``, the sha256 of the canonical JSON of
its inputs (image hashes, prompt, backend ``config()``, n, seed, ...). The pipeline looks a key up
before computing, so re-running an unchanged run recomputes nothing and an interrupted run resumes.

Concurrency: the CLI and the dashboard may use one run at the same time, from several processes
and threads. Each thread gets its own connection (WAL, ``busy_timeout``); writes are short
``BEGIN IMMEDIATE`` transactions. A pipeline run (edit, critique, embed) holds ``run.lock``
(``store.lock()``, an ``fcntl.flock``): a second process starting one on the same run directory
stops at once with one line instead of paying for the same edits twice (it does not wait: a run
may take hours, and silently waiting looks like a hang). Reading, overrides and threshold changes
need no lock. Opening a store removes the ``embeddings/.tmp-*.npy`` files a killed run left,
when no run holds the lock.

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
    store.embeddings(policy, key) -> (ids, (N, D) array)  # key: "nominal" | "val" | factor name | cache key
    store.embedding_sets(policy) -> list[str]
    store.embedding_records(policy) -> list[dict]    # cache_key, set_name, ids, fingerprints, dim, file, ...
    store.edited_factors() -> list[str]             # factors with at least one finished edit
    store.scores(policy, set_name) -> (ids, scores) | None                         # latest
    store.add_threshold(policy, r_nom, k, n_nom, score, tau, method="conformal", n_val=None, source="cli") -> int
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

``find_*`` marks a record as the latest used, so the read API shows what the last run used.

Secrets: every text the store writes passes ``core.secrets.redact`` (the SQL arguments of each
statement, config.json and the top-level files), so a known API key an API echoed into a critic's
reasoning or an error message never lands in the run.

A human override refers to the candidates it was made on: ``set_override`` records the key of the
latest edit of that observation x factor x camera, and ``effective_decision`` (and the pipeline)
apply it only while those candidates are current, so an index never points at a different image.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import io
import json
import os
import sqlite3
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from .critics.base import Decision
from .errors import RoboartError
from .factors import Factor
from .secrets import redact, redact_obj

try:
    import fcntl
except ImportError:  # Windows: no flock; the run lock is then advisory only
    fcntl = None  # type: ignore[assignment]

SCHEMA_VERSION = 1
BUSY_TIMEOUT_MS = 30_000  # the dashboard and the CLI wait for each other's short transactions


class RunStoreError(RoboartError):
    """A run directory that cannot be used (not a run store, a missing record or blob)."""


class _RedactingConnection(sqlite3.Connection):
    """A connection whose statements get their text arguments redacted: no row holds a known secret."""

    def execute(self, sql: str, parameters: Any = (), /) -> sqlite3.Cursor:
        return super().execute(sql, _redacted(parameters))

    def executemany(self, sql: str, seq_of_parameters: Any, /) -> sqlite3.Cursor:
        return super().executemany(sql, (_redacted(p) for p in seq_of_parameters))


def _redacted(parameters: Any) -> Any:
    """SQL arguments (a sequence or a name -> value mapping) with each string redacted."""
    if isinstance(parameters, Mapping):
        return {k: redact(v) if isinstance(v, str) else v for k, v in parameters.items()}
    return [redact(v) if isinstance(v, str) else v for v in parameters]


# --- hashing ----------------------------------------------------------------------------------
def _canon(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if hasattr(obj, "to_json"):
        return obj.to_json()
    raise TypeError(f"cache_key: cannot hash a {type(obj).__name__}")


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal inputs give equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_canon, ensure_ascii=True)


def cache_key(**parts: Any) -> str:
    """sha256 (hex) of the canonical JSON of ``parts``: the identity of a stage's inputs."""
    return hashlib.sha256(canonical_json(parts).encode()).hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def encode_png(img: np.ndarray) -> bytes:
    """Lossless, deterministic PNG bytes of an (H, W, 3) uint8 image."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img), mode="RGB").save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def decode_png(data: bytes, where: str) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except Exception as exc:  # PIL raises many types for corrupt data
        raise RunStoreError(f"{where}: corrupt image blob ({exc})") from None


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")


# run directory -> [descriptor holding its flock, holders in this process] (RunStore.lock)
_LOCKS: dict[str, list[int]] = {}
_LOCKS_GUARD = threading.Lock()


def _atomic_write(path: Path, data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` so that readers see the whole file or none (tmp + rename; fsync optional)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600; run files are meant to be shared like any output
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, config TEXT NOT NULL, created_at TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS observations (
    set_name TEXT NOT NULL, obs_id TEXT NOT NULL, source_dir TEXT NOT NULL, idx INTEGER NOT NULL,
    images TEXT NOT NULL, fingerprint TEXT NOT NULL, PRIMARY KEY (set_name, obs_id));
CREATE TABLE IF NOT EXISTS factors (
    name TEXT PRIMARY KEY, category TEXT NOT NULL, params TEXT NOT NULL, prompts TEXT NOT NULL,
    instruction TEXT NOT NULL, created_at TEXT NOT NULL, seq INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS edits (
    cache_key TEXT PRIMARY KEY, obs_id TEXT NOT NULL, factor TEXT NOT NULL, camera TEXT NOT NULL,
    original TEXT NOT NULL, prompt TEXT NOT NULL, editor_config TEXT NOT NULL, n INTEGER NOT NULL,
    seed INTEGER NOT NULL, created_at TEXT NOT NULL, last_used INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS edits_by_cell ON edits (obs_id, factor, camera, last_used);
CREATE TABLE IF NOT EXISTS candidates (
    cache_key TEXT NOT NULL REFERENCES edits(cache_key), obs_id TEXT NOT NULL, factor TEXT NOT NULL,
    camera TEXT NOT NULL, idx INTEGER NOT NULL, blob TEXT NOT NULL, editor_config TEXT NOT NULL,
    params TEXT NOT NULL, seed INTEGER NOT NULL, PRIMARY KEY (cache_key, idx));
CREATE TABLE IF NOT EXISTS decisions (
    cache_key TEXT PRIMARY KEY, edit_key TEXT NOT NULL, obs_id TEXT NOT NULL, factor TEXT NOT NULL,
    camera TEXT NOT NULL, accepted INTEGER NOT NULL, best INTEGER, reasoning TEXT NOT NULL,
    source TEXT NOT NULL, critic_config TEXT NOT NULL, created_at TEXT NOT NULL, last_used INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS decisions_by_cell ON decisions (obs_id, factor, camera, last_used);
CREATE TABLE IF NOT EXISTS overrides (
    id INTEGER PRIMARY KEY AUTOINCREMENT, obs_id TEXT NOT NULL, factor TEXT NOT NULL,
    camera TEXT NOT NULL, accepted INTEGER NOT NULL, best INTEGER, reason TEXT NOT NULL,
    edit_key TEXT, created_at TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS overrides_by_cell ON overrides (obs_id, factor, camera, id);
CREATE TABLE IF NOT EXISTS embeddings (
    cache_key TEXT PRIMARY KEY, policy TEXT NOT NULL, policy_config TEXT NOT NULL,
    set_name TEXT NOT NULL, file TEXT NOT NULL, ids TEXT NOT NULL, fingerprints TEXT NOT NULL,
    dim INTEGER NOT NULL, n INTEGER NOT NULL, created_at TEXT NOT NULL, last_used INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS embeddings_by_set ON embeddings (policy, set_name, last_used);
CREATE TABLE IF NOT EXISTS scores (
    cache_key TEXT PRIMARY KEY, policy TEXT NOT NULL, set_name TEXT NOT NULL,
    embedding_key TEXT NOT NULL, nominal_key TEXT NOT NULL, score TEXT NOT NULL, k INTEGER NOT NULL,
    n_nom INTEGER, seed INTEGER NOT NULL, ids TEXT NOT NULL, scores TEXT NOT NULL,
    created_at TEXT NOT NULL, last_used INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS scores_by_set ON scores (policy, set_name, last_used);
CREATE TABLE IF NOT EXISTS thresholds (
    id INTEGER PRIMARY KEY AUTOINCREMENT, policy TEXT NOT NULL, r_nom REAL NOT NULL, k INTEGER NOT NULL,
    n_nom INTEGER, score TEXT NOT NULL, method TEXT NOT NULL, n_val INTEGER, tau REAL,
    source TEXT NOT NULL, created_at TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS predictions (
    id INTEGER PRIMARY KEY AUTOINCREMENT, policy TEXT NOT NULL, json TEXT NOT NULL, created_at TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
"""


class RunStore:
    """A run directory (see the module docstring). Safe to share between threads and processes."""

    def __init__(self, root: str | os.PathLike, durable: bool = False) -> None:
        self.root = Path(root).resolve()
        self.durable = bool(durable)
        if self.root.exists() and not self.root.is_dir():
            raise RunStoreError(f"{self.root}: a run must be a directory")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # under a file, under /proc, no permission, ...
            raise RunStoreError(f"{self.root}: cannot create the run directory "
                                f"({exc.strerror or type(exc).__name__})") from None
        self.db_path = self.root / "run.sqlite"
        self.blob_dir = self.root / "blobs"
        self.embedding_dir = self.root / "embeddings"
        self._remove_orphans()
        self._local = threading.local()
        self._conns: list[sqlite3.Connection] = []
        self._conns_lock = threading.Lock()
        self._source_sets: dict[str, Any] = {}
        self._con().executescript(_SCHEMA)
        with self.transaction() as con:
            con.execute("INSERT OR IGNORE INTO counters VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            con.execute("INSERT OR IGNORE INTO counters VALUES ('clock', 0)")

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
        """Delete the ``embeddings/.tmp-*.npy`` files a killed run left behind. Embeddings are
        written only under the run lock, so when it is free no such file is being written; when
        another process holds it, its files are left alone (it cleaned up when it took the lock)."""
        if not any(self.embedding_dir.glob(".tmp-*.npy")):
            return
        with contextlib.suppress(RunStoreError):
            with self.lock("cleaning up after a killed run"):
                pass  # taking the lock the first time in this process removes them

    def _unlink_tmp_embeddings(self) -> None:
        for tmp in self.embedding_dir.glob(".tmp-*.npy"):
            with contextlib.suppress(OSError):
                tmp.unlink()

    @contextlib.contextmanager
    def lock(self, what: str = "a run") -> Iterator[None]:
        """Hold ``RUN_DIR/run.lock`` (``fcntl.flock``, exclusive) for ``what``: a second process that
        asks for it while it is held gets a RunStoreError at once, rather than redoing the same
        edits, calls and embeddings. Re-entrant within a process; reading never needs it."""
        key = str(self.root)
        with _LOCKS_GUARD:
            held = _LOCKS.get(key)
            if held is None:
                held = _LOCKS[key] = [self._acquire(what), 0]
                if fcntl is not None:  # no writer is left: every one held this lock
                    self._unlink_tmp_embeddings()
            held[1] += 1
        try:
            yield
        finally:
            with _LOCKS_GUARD:
                held[1] -= 1
                if held[1] == 0:
                    del _LOCKS[key]
                    os.close(held[0])  # closing the descriptor releases the flock

    def _acquire(self, what: str) -> int:
        path = self.root / "run.lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise RunStoreError(f"{path}: cannot open the run lock ({exc.strerror or exc})") from None
        if fcntl is None:  # no flock on this platform: runs are not protected from each other
            return fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise RunStoreError(f"{self.root}: the run is in use ({holder}); wait until it is done, "
                                f"or run into another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}: {what}".encode(), 0)
        return fd

    # --- connections and transactions -------------------------------------------------------
    def _con(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            try:
                con = sqlite3.connect(self.db_path, timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None,
                                      check_same_thread=False, factory=_RedactingConnection)
                con.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
                con.execute("PRAGMA journal_mode=WAL")
                # WAL + NORMAL: a commit survives a killed process; FULL also a power loss
                con.execute(f"PRAGMA synchronous={'FULL' if self.durable else 'NORMAL'}")
            except sqlite3.DatabaseError as exc:
                raise RunStoreError(f"{self.db_path}: not a usable run database ({exc})") from None
            con.row_factory = sqlite3.Row
            self._local.con = con
            with self._conns_lock:
                self._conns.append(con)
        return con

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` ... ``COMMIT`` (rollback on error) on this thread's connection."""
        con = self._con()
        if con.in_transaction:  # nested: join the outer transaction
            yield con
            return
        con.execute("BEGIN IMMEDIATE")
        try:
            yield con
        except BaseException:
            con.execute("ROLLBACK")
            raise
        else:
            con.execute("COMMIT")

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[sqlite3.Row]:
        return self._con().execute(sql, args).fetchall()

    def _tick(self, con: sqlite3.Connection) -> int:
        """A monotonically increasing counter shared by all processes (orders 'latest use')."""
        con.execute("UPDATE counters SET value = value + 1 WHERE name = 'clock'")
        return int(con.execute("SELECT value FROM counters WHERE name = 'clock'").fetchone()[0])

    def close(self) -> None:
        """Close every connection this object opened (other threads must be done with it)."""
        with self._conns_lock:
            for con in self._conns:
                with contextlib.suppress(Exception):
                    con.close()
            self._conns.clear()
        self._local = threading.local()

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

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
                con.execute("INSERT INTO runs (config, created_at) VALUES (?, ?)", (text, _now()))
        _atomic_write(self.root / "config.json", json.dumps(config, indent=2, sort_keys=True).encode())

    # --- blobs ------------------------------------------------------------------------------
    def blob_path(self, blob_hash: str) -> Path:
        return self.blob_dir / blob_hash[:2] / f"{blob_hash[2:]}.png"

    def put_png_bytes(self, data: bytes) -> str:
        """Store PNG bytes content-addressed; returns their sha256. Idempotent."""
        h = sha256_bytes(data)
        path = self.blob_path(h)
        if not path.is_file() or path.stat().st_size != len(data):
            _atomic_write(path, data, fsync=self.durable)
        return h

    def put_image(self, img: np.ndarray) -> str:
        """Store an (H, W, 3) uint8 image as a PNG blob; returns its hash."""
        return self.put_png_bytes(encode_png(img))

    def has_blob(self, blob_hash: str) -> bool:
        return self.blob_path(blob_hash).is_file()

    def load_image(self, blob_hash: str) -> np.ndarray:
        path = self.blob_path(blob_hash)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise RunStoreError(f"{path}: image blob {blob_hash} is missing") from None
        if sha256_bytes(data) != blob_hash:
            raise RunStoreError(f"{path}: image blob {blob_hash} is damaged (hash mismatch)")
        return decode_png(data, where=str(path))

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
            con.execute("INSERT OR REPLACE INTO factors VALUES (?, ?, ?, ?, ?, ?, ?)",
                        (factor.name, factor.category, canonical_json(factor.params), canonical_json(factor.prompts),
                         factor.instruction, _now(), seq))

    def factors(self) -> list[Factor]:
        return [self._factor(r) for r in self._query("SELECT * FROM factors ORDER BY seq")]

    def factor(self, name: str) -> Factor | None:
        rows = self._query("SELECT * FROM factors WHERE name = ?", (name,))
        return self._factor(rows[0]) if rows else None

    @staticmethod
    def _factor(r: sqlite3.Row) -> Factor:
        return Factor(r["name"], r["category"], json.loads(r["params"]), json.loads(r["prompts"]), r["instruction"])

    # --- edits and candidates ---------------------------------------------------------------
    def find_edit(self, key: str, touch: bool = True) -> list[tuple[int, str, dict[str, Any]]] | None:
        """The candidates of a finished edit with this cache key, or None (marks it latest-used)."""
        con = self._con()
        if con.execute("SELECT 1 FROM edits WHERE cache_key = ?", (key,)).fetchone() is None:
            return None
        if touch:
            with self.transaction() as tcon:
                tcon.execute("UPDATE edits SET last_used = ? WHERE cache_key = ?", (self._tick(tcon), key))
        rows = con.execute("SELECT idx, blob, params FROM candidates WHERE cache_key = ? ORDER BY idx", (key,)).fetchall()
        return [(r["idx"], r["blob"], json.loads(r["params"])) for r in rows]

    def save_edit(self, key: str, obs_id: str, factor: str, camera: str, original: str, prompt: str,
                  editor_config: Mapping[str, Any], n: int, seed: int,
                  candidates: Sequence[tuple[np.ndarray, Mapping[str, Any]]]) -> list[tuple[int, str, dict[str, Any]]]:
        """Store the candidate images (blobs first), then the edit and its candidates in one transaction."""
        blobs = [self.put_image(img) for img, _ in candidates]
        cfg = canonical_json(editor_config)
        out = [(i, h, dict(p)) for i, (h, (_, p)) in enumerate(zip(blobs, candidates))]
        with self.transaction() as con:
            con.execute("DELETE FROM candidates WHERE cache_key = ?", (key,))
            con.execute("INSERT OR REPLACE INTO edits VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, obs_id, factor, camera, original, prompt, cfg, int(n), int(seed), _now(), self._tick(con)))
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
        rows = self._query("SELECT accepted, best, reasoning, source FROM decisions WHERE cache_key = ?", (key,))
        if not rows:
            return None
        if touch:
            with self.transaction() as con:
                con.execute("UPDATE decisions SET last_used = ? WHERE cache_key = ?", (self._tick(con), key))
        return self._decision(rows[0])

    def save_decision(self, key: str, edit_key: str, obs_id: str, factor: str, camera: str, decision: Decision,
                      critic_config: Mapping[str, Any]) -> None:
        with self.transaction() as con:
            con.execute("INSERT OR REPLACE INTO decisions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, edit_key, obs_id, factor, camera, int(bool(decision.accepted)),
                         None if decision.best is None else int(decision.best), str(decision.reasoning),
                         decision.source, canonical_json(critic_config), _now(), self._tick(con)))

    @staticmethod
    def _decision(r: sqlite3.Row) -> Decision:
        return Decision(bool(r["accepted"]), r["best"], r["reasoning"], r["source"])

    def critic_decision(self, obs_id: str, factor: str, camera: str) -> Decision | None:
        """The critic's latest verdict on the current candidates (source critic | critic-failure)."""
        key = self.latest_edit_key(obs_id, factor, camera)
        if key is None:
            return None
        rows = self._query("SELECT accepted, best, reasoning, source FROM decisions WHERE edit_key = ? "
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
        return d

    # --- overrides --------------------------------------------------------------------------
    def set_override(self, obs_id: str, factor: str, camera: str, accepted: bool, best: int | None,
                     reason: str = "") -> int:
        """Record a human decision (appended: history is kept, the latest wins). Returns its id."""
        edit_key = self.latest_edit_key(obs_id, factor, camera)
        if accepted:
            cands = [] if edit_key is None else (self.find_edit(edit_key, touch=False) or [])
            if best is None or not 0 <= int(best) < len(cands):
                raise RunStoreError(f"override of {obs_id}/{factor}/{camera}: 'best' must index one of the "
                                    f"{len(cands)} candidates, got {best!r}")
        else:
            best = None
        with self.transaction() as con:
            cur = con.execute("INSERT INTO overrides (obs_id, factor, camera, accepted, best, reason, edit_key, "
                              "created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                              (obs_id, factor, camera, int(bool(accepted)), None if best is None else int(best),
                               str(reason), edit_key, _now()))
            return int(cur.lastrowid)

    def overrides(self, obs_id: str | None = None, factor: str | None = None, camera: str | None = None,
                  latest_only: bool = False) -> list[dict[str, Any]]:
        """Override history (oldest first), filtered; ``latest_only`` keeps the winner per cell."""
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
                latest[(r["obs_id"], r["factor"], r["camera"])] = r
            rows = list(latest.values())
        return rows

    def override_for(self, obs_id: str, factor: str, camera: str, edit_key: str | None) -> Decision | None:
        """The latest human override of this cell made on the candidates ``edit_key`` (or on none recorded)."""
        rows = self._query("SELECT accepted, best, reason, edit_key FROM overrides WHERE obs_id = ? AND factor = ? "
                           "AND camera = ? ORDER BY id DESC LIMIT 1", (obs_id, factor, camera))
        if not rows:
            return None
        r = rows[0]
        if r["edit_key"] is not None and edit_key is not None and r["edit_key"] != edit_key:
            return None  # made on other candidates: the index would point at a different image
        return Decision(bool(r["accepted"]), r["best"], r["reason"] or "human override", "human")

    def effective_decision(self, obs_id: str, factor: str, camera: str) -> Decision | None:
        """The human override if any (source "human"), else the critic's decision."""
        key = self.latest_edit_key(obs_id, factor, camera)
        return self.override_for(obs_id, factor, camera, key) or self.critic_decision(obs_id, factor, camera)

    # --- embeddings -------------------------------------------------------------------------
    def find_embeddings(self, key: str, touch: bool = True) -> tuple[list[str], np.ndarray] | None:
        rows = self._query("SELECT file, ids FROM embeddings WHERE cache_key = ?", (key,))
        if not rows:
            return None
        path = self.root / rows[0]["file"]
        if not path.is_file():
            return None
        if touch:
            with self.transaction() as con:
                con.execute("UPDATE embeddings SET last_used = ? WHERE cache_key = ?", (self._tick(con), key))
        return json.loads(rows[0]["ids"]), np.load(path, mmap_mode="r", allow_pickle=False)

    def save_embeddings(self, key: str, policy: str, policy_config: Mapping[str, Any], set_name: str,
                        ids: Sequence[str], fingerprints: Sequence[str], batches: Iterable[np.ndarray]) -> np.ndarray:
        """Write (N, D) float32 embeddings batch by batch (memory bounded by a batch), then the row.

        Returns the stored array (memory-mapped, read-only). ``batches`` yields (b, D) arrays in order.
        """
        n = len(ids)
        path = self.embedding_dir / f"{key}.npy"
        self.embedding_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.embedding_dir / f".tmp-{key}-{os.getpid()}-{threading.get_ident()}.npy"
        arr = None
        done = 0
        try:
            for batch in batches:
                batch = np.asarray(batch, dtype=np.float32)
                if arr is None:
                    arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(n, batch.shape[1]))
                arr[done:done + len(batch)] = batch
                done += len(batch)
            if arr is None:
                raise RunStoreError(f"embeddings for {policy}/{set_name}: no observations")
            if done != n:
                raise RunStoreError(f"embeddings for {policy}/{set_name}: got {done} rows for {n} observations")
            dim = int(arr.shape[1])
            arr.flush()
            del arr
            if self.durable:
                with open(tmp, "rb+") as fh:
                    os.fsync(fh.fileno())
            os.replace(tmp, path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        with self.transaction() as con:
            con.execute("INSERT OR REPLACE INTO embeddings VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, policy, canonical_json(policy_config), set_name, str(path.relative_to(self.root)),
                         canonical_json(list(ids)), canonical_json(list(fingerprints)), dim, n, _now(), self._tick(con)))
        return np.load(path, mmap_mode="r", allow_pickle=False)

    def embedding_record(self, policy: str, key: str) -> dict[str, Any] | None:
        rows = self._query("SELECT * FROM embeddings WHERE cache_key = ?", (key,)) or self._query(
            "SELECT * FROM embeddings WHERE policy = ? AND set_name = ? ORDER BY last_used DESC LIMIT 1", (policy, key))
        if not rows:
            return None
        d = dict(rows[0])
        for f in ("policy_config", "ids", "fingerprints"):
            d[f] = json.loads(d[f])
        return d

    def embeddings(self, policy: str, key: str) -> tuple[list[str], np.ndarray]:
        """(ids, (N, D) float32 array, memory-mapped) for a set name ("nominal", "val", a factor) or cache key."""
        rec = self.embedding_record(policy, key)
        if rec is None:
            raise RunStoreError(f"{self.root}: no embeddings of {key!r} for policy {policy!r}")
        path = self.root / rec["file"]
        try:
            return rec["ids"], np.load(path, mmap_mode="r", allow_pickle=False)
        except FileNotFoundError:
            raise RunStoreError(f"{path}: embedding file is missing") from None

    def embedding_records(self, policy: str) -> list[dict[str, Any]]:
        """Every embedding set of a policy, latest used first (policy_config and fingerprints parsed)."""
        out = []
        for r in self._query("SELECT * FROM embeddings WHERE policy = ? ORDER BY last_used DESC", (policy,)):
            d = dict(r)
            for f in ("policy_config", "ids", "fingerprints"):
                d[f] = json.loads(d[f])
            out.append(d)
        return out

    def embedding_sets(self, policy: str) -> list[str]:
        return [r["set_name"] for r in self._query(
            "SELECT set_name, MAX(last_used) AS t FROM embeddings WHERE policy = ? GROUP BY set_name ORDER BY t", (policy,))]

    # --- scores -----------------------------------------------------------------------------
    def find_scores(self, key: str, touch: bool = True) -> tuple[list[str], np.ndarray] | None:
        rows = self._query("SELECT ids, scores FROM scores WHERE cache_key = ?", (key,))
        if not rows:
            return None
        if touch:
            with self.transaction() as con:
                con.execute("UPDATE scores SET last_used = ? WHERE cache_key = ?", (self._tick(con), key))
        return json.loads(rows[0]["ids"]), np.asarray(json.loads(rows[0]["scores"]), dtype=np.float64)

    def save_scores(self, key: str, policy: str, set_name: str, embedding_key: str, nominal_key: str, score: str,
                    k: int, n_nom: int | None, seed: int, ids: Sequence[str], scores: np.ndarray) -> None:
        vals = [float(v) for v in np.asarray(scores, dtype=np.float64).ravel()]
        with self.transaction() as con:
            con.execute("INSERT OR REPLACE INTO scores VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, policy, set_name, embedding_key, nominal_key, score, int(k),
                         None if n_nom is None else int(n_nom), int(seed), canonical_json(list(ids)),
                         json.dumps(vals), _now(), self._tick(con)))

    def scores(self, policy: str, set_name: str) -> tuple[list[str], np.ndarray] | None:
        """The latest stored anomaly scores of one set for a policy: (ids, scores)."""
        rows = self._query("SELECT ids, scores FROM scores WHERE policy = ? AND set_name = ? "
                           "ORDER BY last_used DESC LIMIT 1", (policy, set_name))
        if not rows:
            return None
        return json.loads(rows[0]["ids"]), np.asarray(json.loads(rows[0]["scores"]), dtype=np.float64)

    # --- thresholds and predictions ---------------------------------------------------------
    def add_threshold(self, policy: str, r_nom: float, k: int, n_nom: int | None, score: str, tau: float,
                      method: str = "conformal", n_val: int | None = None, source: str = "pipeline") -> int:
        """Append a threshold change (the history is kept; the dashboard appends on slider moves)."""
        tau_v = None if tau is None or not np.isfinite(tau) else float(tau)  # +inf stored as NULL
        with self.transaction() as con:
            cur = con.execute("INSERT INTO thresholds (policy, r_nom, k, n_nom, score, method, n_val, tau, source, "
                              "created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                              (policy, float(r_nom), int(k), None if n_nom is None else int(n_nom), score, method,
                               None if n_val is None else int(n_val), tau_v, source, _now()))
            return int(cur.lastrowid)

    def thresholds(self, policy: str | None = None) -> list[dict[str, Any]]:
        """Threshold history, oldest first (tau is +inf where the store holds NULL)."""
        rows = self._query("SELECT * FROM thresholds" + (" WHERE policy = ?" if policy else "") + " ORDER BY id",
                           (policy,) if policy else ())
        out = []
        for r in rows:
            d = dict(r)
            d["tau"] = float("inf") if d["tau"] is None else d["tau"]
            out.append(d)
        return out

    def save_predictions(self, policy: str, pred_json: Mapping[str, Any]) -> int:
        with self.transaction() as con:
            cur = con.execute("INSERT INTO predictions (policy, json, created_at) VALUES (?, ?, ?)",
                              (policy, json.dumps(pred_json, default=_canon), _now()))
            return int(cur.lastrowid)

    def latest_predictions(self, policy: str) -> dict[str, Any] | None:
        rows = self._query("SELECT json FROM predictions WHERE policy = ? ORDER BY id DESC LIMIT 1", (policy,))
        return json.loads(rows[0]["json"]) if rows else None

    def policies(self) -> list[str]:
        names = [r["policy"] for r in self._query("SELECT policy FROM predictions UNION SELECT policy FROM embeddings")]
        cfg = [p.get("name") for p in self.config.get("policies", [])]
        return [p for p in cfg if p in names] + sorted(set(names) - set(cfg))

    def write_file(self, name: str, text: str) -> Path:
        """Atomically write a top-level file of the run (predictions.json, report.md)."""
        path = self.root / name
        _atomic_write(path, redact(text).encode())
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

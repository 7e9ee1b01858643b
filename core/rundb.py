"""The run database ``RUN/run.sqlite``: its tables, its schema version, its connections and transactions.

Schema version: ``counters.schema_version`` is written when the database is created and read on
every open. An older store is migrated (``MIGRATIONS[v]`` takes version v to v + 1; all steps run
in one transaction, so a failed migration leaves the store as it was); an older store without a
migration path, or one written by a newer roboart, is refused with one line
(:class:`RunStoreVersionError`) before anything is written to it.

Concurrency: the CLI and the dashboard may use one run at the same time, from several processes
and threads. Each thread gets its own connection (stdlib sqlite3 in WAL mode, ``busy_timeout``);
writes are short ``BEGIN IMMEDIATE`` transactions. A commit survives a killed process; with
``durable=True`` (``synchronous=FULL``) also a power loss.

Secrets: the text arguments of every statement pass ``core.secrets.redact``, so a known API key an
API echoed into a critic's reasoning or an error message never lands in a row.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import sqlite3
import threading
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

from .errors import RoboartError
from .secrets import redact

SCHEMA_VERSION = 3
_HISTORY_TABLE = """CREATE TABLE IF NOT EXISTS decision_history (
    id INTEGER PRIMARY KEY AUTOINCREMENT, obs_id TEXT NOT NULL, factor TEXT NOT NULL, camera TEXT NOT NULL,
    action TEXT NOT NULL, accepted INTEGER, best INTEGER, source TEXT NOT NULL, previous TEXT,
    reviewer TEXT, created_at TEXT NOT NULL, override_id INTEGER, edit_key TEXT)"""
# version v -> the statements that take a store from v to v + 1
MIGRATIONS: dict[int, tuple[str, ...]] = {
    # 1 -> 2: a critic's structured checks (Decision.checks, JSON; NULL for text-only critics and for
    # decisions recorded before), and who made a human override (NULL for overrides recorded before)
    1: ("ALTER TABLE decisions ADD COLUMN checks TEXT",
        "ALTER TABLE overrides ADD COLUMN reviewer TEXT"),
    # 2 -> 3: the review history (every decision and undo, with the value it replaced; the overrides
    # recorded before become its first entries, "previous" not recorded), an undone override's time
    # (undone_at), and the edits that failed (edit_failures, created by the schema)
    2: ("ALTER TABLE overrides ADD COLUMN undone_at TEXT",
        _HISTORY_TABLE,
        "INSERT INTO decision_history (obs_id, factor, camera, action, accepted, best, source, previous, reviewer, "
        "created_at, override_id, edit_key) SELECT obs_id, factor, camera, "
        "CASE WHEN accepted THEN 'accept' ELSE 'reject' END, accepted, best, 'human', NULL, reviewer, created_at, id, "
        "edit_key FROM overrides ORDER BY id"),
}
BUSY_TIMEOUT_MS = 30_000  # the dashboard and the CLI wait for each other's short transactions
KEYS_PER_QUERY = 900  # keys in one IN (...): under SQLite's oldest argument limit (999)


class RunStoreError(RoboartError):
    """A run directory that cannot be used (not a run store, a missing record or blob)."""


class RunStoreVersionError(RunStoreError):
    """A run store of a schema version this roboart cannot read (newer, or older without a migration)."""


def now() -> str:
    """The time a record is written: UTC, ISO 8601, microseconds."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")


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


_SCHEMA = """
CREATE TABLE IF NOT EXISTS file_digests (
    path TEXT PRIMARY KEY, size INTEGER NOT NULL, mtime_ns INTEGER NOT NULL, ctime_ns INTEGER NOT NULL,
    ino INTEGER NOT NULL, hashed_ns INTEGER NOT NULL, digest TEXT NOT NULL);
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
    source TEXT NOT NULL, critic_config TEXT NOT NULL, created_at TEXT NOT NULL, last_used INTEGER NOT NULL,
    checks TEXT);
CREATE INDEX IF NOT EXISTS decisions_by_cell ON decisions (obs_id, factor, camera, last_used);
-- critic_decision looks a decision up by its edit (every cell of the audit and the review); without
-- this index each lookup scanned the table: 58 s of a 3000-observation run (benchmarks/README_scale.md)
CREATE INDEX IF NOT EXISTS decisions_by_edit ON decisions (edit_key, last_used);
CREATE TABLE IF NOT EXISTS overrides (
    id INTEGER PRIMARY KEY AUTOINCREMENT, obs_id TEXT NOT NULL, factor TEXT NOT NULL,
    camera TEXT NOT NULL, accepted INTEGER NOT NULL, best INTEGER, reason TEXT NOT NULL,
    edit_key TEXT, created_at TEXT NOT NULL, reviewer TEXT, undone_at TEXT);
CREATE INDEX IF NOT EXISTS overrides_by_cell ON overrides (obs_id, factor, camera, id);
-- every review action (accept / reject / choose / undo / import), oldest first, with the decision it
-- replaced ("previous", JSON): the store's own history of who decided what, never rewritten
""" + _HISTORY_TABLE + """;
CREATE INDEX IF NOT EXISTS decision_history_by_cell ON decision_history (obs_id, factor, camera, id);
-- edits that failed (an object with no room, a refused prompt): the cell stays unedited and is
-- retried next run; its reason is what the dashboard, report.md and the CLI summary count
CREATE TABLE IF NOT EXISTS edit_failures (
    id INTEGER PRIMARY KEY AUTOINCREMENT, obs_id TEXT NOT NULL, factor TEXT NOT NULL, camera TEXT NOT NULL,
    cache_key TEXT NOT NULL, reason TEXT NOT NULL, created_at TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS edit_failures_by_cell ON edit_failures (factor, obs_id, camera, id);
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


class RunDatabase:
    """The SQLite file of a run (see the module docstring). Safe to share between threads and processes."""

    def __init__(self, db_path: Path, durable: bool = False) -> None:
        self.db_path = db_path
        self.durable = bool(durable)
        self._local = threading.local()
        self._conns: list[sqlite3.Connection] = []
        self._conns_lock = threading.Lock()
        try:
            self._open_schema()
        except BaseException:
            self.close()
            raise

    # --- schema and its version -------------------------------------------------------------
    def _open_schema(self) -> None:
        """Check (and migrate) the schema version of an existing store, then create what is missing."""
        with self.transaction() as con:
            found = _stored_version(con)
            if found is not None and found != SCHEMA_VERSION:
                self._migrate(con, found)
        self._con().executescript(_SCHEMA)
        with self.transaction() as con:
            con.execute("INSERT OR IGNORE INTO counters VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            con.execute("INSERT OR IGNORE INTO counters VALUES ('clock', 0)")

    def _migrate(self, con: sqlite3.Connection, found: int) -> None:
        """Take a store of schema version ``found`` to SCHEMA_VERSION, or refuse it in one line."""
        if found > SCHEMA_VERSION:
            raise RunStoreVersionError(
                f"{self.db_path}: the run store has schema version {found}, newer than this roboart's "
                f"{SCHEMA_VERSION}; open it with the roboart that wrote it, or run into another --out")
        missing = [v for v in range(found, SCHEMA_VERSION) if v not in MIGRATIONS]
        if missing:
            raise RunStoreVersionError(
                f"{self.db_path}: the run store has schema version {found}, older than this roboart's "
                f"{SCHEMA_VERSION}, and cannot be migrated (no step from version {missing[0]}); run into "
                f"another --out")
        for v in range(found, SCHEMA_VERSION):
            for statement in MIGRATIONS[v]:
                con.execute(statement)
        con.execute("UPDATE counters SET value = ? WHERE name = 'schema_version'", (SCHEMA_VERSION,))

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

    def _data_version(self) -> tuple[int, int, int]:
        """Changes whenever the database may have: this thread's connection, the rows it changed
        and SQLite's ``data_version`` (which moves when any other connection commits)."""
        con = self._con()
        return id(con), con.total_changes, int(con.execute("PRAGMA data_version").fetchone()[0])

    def _memo(self, name: str, compute: Callable[[], Any]) -> Any:
        """``compute()``, kept until the database changes (``_data_version``): a read that several
        parts of one run make (the report, the fates, the audit key) is made once. The value is
        shared between those callers: they read it, never change it."""
        memo = self.__dict__.setdefault("_memos", {})
        version = self._data_version()
        hit = memo.get(name)
        if hit is not None and hit[0] == version:
            return hit[1]
        value = compute()
        memo[name] = (version, value)  # as of before the read: a commit made meanwhile reads it anew
        return value

    def _touch_many(self, table: str, keys: Sequence[str]) -> None:
        """``_touch`` each of ``keys`` in their order, in one transaction and one counter update."""
        if not keys:
            return
        with self.transaction() as con:
            con.execute("UPDATE counters SET value = value + ? WHERE name = 'clock'", (len(keys),))
            last = int(con.execute("SELECT value FROM counters WHERE name = 'clock'").fetchone()[0])
            first = last - len(keys) + 1
            con.executemany(f"UPDATE {table} SET last_used = ? WHERE cache_key = ?",
                            [(first + j, k) for j, k in enumerate(keys)])

    def _touch_latest(self, table: str, keys: Sequence[str], group: Sequence[str]) -> None:
        """``_touch_many``, skipping the records already the latest used of their ``group`` (the
        columns whose latest record the read API shows): a rerun of what the last run used writes
        nothing. Only while each group appears once among ``keys`` (else every key is touched, in order)."""
        same = " AND ".join(f"x.{c} = t.{c}" for c in group)
        rows = self._rows_for_keys(f"SELECT t.cache_key, {', '.join('t.' + c for c in group)}, t.last_used < "
                                   f"(SELECT MAX(x.last_used) FROM {table} x WHERE {same}) AS stale FROM {table} t",
                                   keys, column="t.cache_key")
        if len({tuple(r[c] for c in group) for r in rows}) < len(rows):
            self._touch_many(table, keys)
            return
        stale = {r["cache_key"] for r in rows if r["stale"]}
        self._touch_many(table, [k for k in keys if k in stale])

    def _rows_for_keys(self, sql: str, keys: Sequence[str], column: str = "cache_key") -> list[sqlite3.Row]:
        """``sql`` (``SELECT ... FROM t``) restricted to ``column IN keys``, a chunk of keys at a time
        (SQLite limits the arguments of one statement)."""
        rows: list[sqlite3.Row] = []
        unique = list(dict.fromkeys(keys))
        for j in range(0, len(unique), KEYS_PER_QUERY):
            chunk = unique[j:j + KEYS_PER_QUERY]
            rows += self._query(f"{sql} WHERE {column} IN ({','.join('?' * len(chunk))})", chunk)
        return rows

    def _touch(self, table: str, key: str) -> None:
        """Mark the record ``key`` of ``table`` as the latest used: the read API shows what the last run used."""
        with self.transaction() as con:
            con.execute(f"UPDATE {table} SET last_used = ? WHERE cache_key = ?", (self._tick(con), key))

    def close(self) -> None:
        """Close every connection this object opened (other threads must be done with it)."""
        with self._conns_lock:
            for con in self._conns:
                with contextlib.suppress(Exception):
                    con.close()
            self._conns.clear()
        self._local = threading.local()

    def __enter__(self) -> "RunDatabase":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _stored_version(con: sqlite3.Connection) -> int | None:
    """The schema version a store records; None for a new (empty) database."""
    if con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'counters'").fetchone() is None:
        return None
    row = con.execute("SELECT value FROM counters WHERE name = 'schema_version'").fetchone()
    return None if row is None else int(row[0])

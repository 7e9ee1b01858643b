"""Scoring records: embeddings, anomaly scores, thresholds and predictions, per policy.

Embeddings are ``RUN/embeddings/<cache key>.npy`` files of (N, D) float32, written batch by batch
(memory bounded by a batch) under a temporary name and renamed into place before their row; they
are read back memory-mapped. Scores are stored per (policy, set) under the cache key of their
inputs; thresholds and predictions are appended (the history is kept, the latest wins).
"""
from __future__ import annotations

import contextlib
import json
import os
import threading
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .cachekeys import canonical_json, json_default
from .rundb import RunDatabase, RunStoreError, now


class ScoreRecords(RunDatabase):
    """The embeddings, scores, thresholds and predictions of a run; part of
    :class:`roboart.core.runstore.RunStore`, which sets ``root`` and ``embedding_dir``."""

    root: Path
    embedding_dir: Path

    # --- embeddings -------------------------------------------------------------------------
    def find_embeddings(self, key: str, touch: bool = True) -> tuple[list[str], np.ndarray] | None:
        rows = self._query("SELECT file, ids FROM embeddings WHERE cache_key = ?", (key,))
        if not rows:
            return None
        path = self.root / rows[0]["file"]
        if not path.is_file():
            return None
        if touch:
            self._touch("embeddings", key)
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
                         canonical_json(list(ids)), canonical_json(list(fingerprints)), dim, n, now(), self._tick(con)))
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
            self._touch("scores", key)
        return json.loads(rows[0]["ids"]), np.asarray(json.loads(rows[0]["scores"]), dtype=np.float64)

    def save_scores(self, key: str, policy: str, set_name: str, embedding_key: str, nominal_key: str, score: str,
                    k: int, n_nom: int | None, seed: int, ids: Sequence[str], scores: np.ndarray) -> None:
        vals = [float(v) for v in np.asarray(scores, dtype=np.float64).ravel()]
        with self.transaction() as con:
            con.execute("INSERT OR REPLACE INTO scores VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, policy, set_name, embedding_key, nominal_key, score, int(k),
                         None if n_nom is None else int(n_nom), int(seed), canonical_json(list(ids)),
                         json.dumps(vals), now(), self._tick(con)))

    def scores(self, policy: str, set_name: str) -> tuple[list[str], np.ndarray] | None:
        """The latest stored anomaly scores of one set for a policy: (ids, scores)."""
        rows = self._query("SELECT ids, scores FROM scores WHERE policy = ? AND set_name = ? "
                           "ORDER BY last_used DESC LIMIT 1", (policy, set_name))
        if not rows:
            return None
        return json.loads(rows[0]["ids"]), np.asarray(json.loads(rows[0]["scores"]), dtype=np.float64)

    # --- thresholds and predictions ---------------------------------------------------------
    def add_threshold(self, policy: str, r_nom: float, k: int, n_nom: int | None, score: str, tau: float,
                      threshold: str = "conformal", n_val: int | None = None, source: str = "pipeline") -> int:
        """Append a threshold change (the history is kept; the dashboard appends on slider moves).

        ``threshold`` is the rule (config field scoring.threshold); its SQL column is ``method``."""
        tau_v = None if tau is None or not np.isfinite(tau) else float(tau)  # +inf stored as NULL
        with self.transaction() as con:
            cur = con.execute("INSERT INTO thresholds (policy, r_nom, k, n_nom, score, method, n_val, tau, source, "
                              "created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                              (policy, float(r_nom), int(k), None if n_nom is None else int(n_nom), score, threshold,
                               None if n_val is None else int(n_val), tau_v, source, now()))
            return int(cur.lastrowid)

    def thresholds(self, policy: str | None = None) -> list[dict[str, Any]]:
        """Threshold history, oldest first (tau is +inf where the store holds NULL; the rule, SQL
        column ``method``, under the key ``"threshold"``)."""
        rows = self._query("SELECT * FROM thresholds" + (" WHERE policy = ?" if policy else "") + " ORDER BY id",
                           (policy,) if policy else ())
        out = []
        for r in rows:
            d = dict(r)
            d["tau"] = float("inf") if d["tau"] is None else d["tau"]
            d["threshold"] = d.pop("method")
            out.append(d)
        return out

    def save_predictions(self, policy: str, pred_json: Mapping[str, Any]) -> int:
        with self.transaction() as con:
            cur = con.execute("INSERT INTO predictions (policy, json, created_at) VALUES (?, ?, ?)",
                              (policy, json.dumps(pred_json, default=json_default), now()))
            return int(cur.lastrowid)

    def latest_predictions(self, policy: str) -> dict[str, Any] | None:
        rows = self._query("SELECT json FROM predictions WHERE policy = ? ORDER BY id DESC LIMIT 1", (policy,))
        return json.loads(rows[0]["json"]) if rows else None

"""Embed: S_nom, S_val and each factor's kept edited observations, per policy, batched.

A set's embeddings are cached by (policy config, the set's fingerprints); a set not cached yet
reuses every row an earlier embedding with the same policy config already holds (same fingerprint),
so only new observations reach the embedder. Its output is checked: shape (n, D), finite. Batches
run through the stage's executor (``core/stages/calls.py``: one at a time here, or as Ray tasks)
and are written in set order as they come back.
"""
from __future__ import annotations

from typing import Any, Callable, Iterator, Mapping

import numpy as np

from ..cachekeys import cache_key, canonical_json
from ..factors import Factor
from ..observations import Observation
from ..progress import progress
from . import PipelineError, ProgressCallback
from .assemble import FactorAssembly
from .sets import entry_features, fingerprint


class EmbedStage:
    """Pipeline methods: embed a set, or a factor's kept edits, into the store."""

    def _embed(self, policy: str, set_name: str, ids: list[str], fingerprints: list[str],
               load: Callable[[int], Observation], on_progress: ProgressCallback | None) -> str:
        """Embed one set (cached by policy config + fingerprints); reuses rows embedded before."""
        pkey = self.policy_key(policy)
        key = cache_key(stage="embed", policy=pkey, set=set_name, fingerprints=fingerprints)
        if self.store.find_embeddings(key) is not None:
            self.stats["embed_cache_hits"] += 1
            return key
        emb = self.embedder(policy)
        reuse = self._reusable_rows(policy, pkey, set(fingerprints))
        bs = max(1, int(getattr(emb, "batch_size", 64) or 64))
        n = len(ids)
        plan = self.call_plan("embedder", emb, "embed", self.backend_spec(f"policy {policy}", emb))
        ready: dict[int, np.ndarray] = {}  # batch number -> its (b, D) rows, until written in order
        waiting: dict[int, tuple[list, list[int]]] = {}  # batch number -> (rows so far, rows to embed)

        def todo() -> Iterator[tuple[int, tuple]]:
            """The batches with rows to embed, as (batch number, embed's arguments); reused rows only
            go straight to ``ready``."""
            for b, start in enumerate(range(0, n, bs)):
                idx = list(range(start, min(n, start + bs)))
                out: list[np.ndarray | None] = [None] * len(idx)
                rows = []
                for j, r in enumerate(idx):
                    hit = reuse.get(fingerprints[r])
                    if hit is not None:
                        out[j] = np.asarray(hit[0][hit[1]], dtype=np.float32)
                    else:
                        rows.append(j)
                self.stats["embedding_rows_reused"] += len(idx) - len(rows)
                if not rows:
                    ready[b] = np.stack(out)
                    continue
                obs = [load(idx[j]) for j in rows]
                self.stats["embed_calls"] += 1
                self.stats["embedded_observations"] += len(obs)
                waiting[b] = (out, rows)
                yield b, (obs,)

        def in_order() -> Iterator[np.ndarray]:
            """Each batch's rows as (b, D), in set order, as the calls come back in any order."""
            written = 0
            with plan.map(todo()) as calls:
                for (b, _), outcome in calls:
                    if not outcome.ok:
                        raise outcome.error
                    out, rows = waiting.pop(b)
                    X = _check_embeddings(outcome.value, len(rows), f"embedder of policy {policy!r}")
                    for j, row in zip(rows, X):
                        out[j] = row
                    ready[b] = np.stack(out)
                    while written in ready:
                        yield ready.pop(written)
                        written += 1
            while written in ready:  # trailing batches of reused rows only
                yield ready.pop(written)
                written += 1

        state = {"done": 0}

        def batches() -> Iterator[np.ndarray]:
            for batch in progress(in_order(), desc=f"embed {policy}/{set_name}", total=-(-n // bs), quiet=self.quiet):
                yield batch  # (b, D)
                state["done"] += len(batch)
                if on_progress:
                    on_progress("embed", state["done"], n)

        self.store.save_embeddings(key, policy, pkey, set_name, ids, fingerprints, batches())
        return key

    def _reusable_rows(self, policy: str, pkey: Mapping[str, Any], wanted: set[str]) -> dict[str, tuple[np.ndarray, int]]:
        """fingerprint -> (memory-mapped array, row) from earlier embeddings with the same policy config."""
        found: dict[str, tuple[np.ndarray, int]] = {}
        text = canonical_json(pkey)
        for rec in self.store.embedding_records(policy):
            if canonical_json(rec["policy_config"]) != text:
                continue
            fps = rec["fingerprints"]
            if not wanted.intersection(fps):
                continue
            got = self.store.find_embeddings(rec["cache_key"], touch=False)
            if got is None:
                continue
            for row, fp in enumerate(fps):
                if fp in wanted and fp not in found:
                    found[fp] = (got[1], row)
        return found

    def _embed_base(self, policy: str, name: str, on_progress: ProgressCallback | None) -> tuple[str, list[str]]:
        s = self.observation_set(name)
        return self._embed(policy, name, s.data.ids, s.fingerprints, lambda i: s.data[i], on_progress), s.data.ids

    def _embed_factor(self, policy: str, factor: Factor, asm: FactorAssembly,
                      on_progress: ProgressCallback | None) -> tuple[str, list[str]] | None:
        if not asm.kept:
            return None
        s = self.observation_set("edit")
        ids = [s.data.ids[i] for i, _ in asm.kept]
        fps = []
        for i, blobs in asm.kept:
            entry = s.data.entry(i)
            fps.append(fingerprint(blobs, s.data.proprio_row(i), entry.get("instruction"), entry_features(entry)))

        def load(j: int) -> Observation:
            i, blobs = asm.kept[j]
            obs = s.data[i]
            return obs.with_images({cam: self.store.load_image(h) for cam, h in blobs.items()},
                                   factor=factor.name)

        return self._embed(policy, factor.name, ids, fps, load, on_progress), ids


def _check_embeddings(X: Any, n: int, where: str) -> np.ndarray:
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] != n:
        raise PipelineError(f"{where}: embed() must return shape ({n}, D), got {X.shape}")
    X = X.astype(np.float32, copy=False)
    bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
    if len(bad):
        raise PipelineError(f"{where}: non-finite embeddings in rows {bad[:10].tolist()} of a batch")
    return X

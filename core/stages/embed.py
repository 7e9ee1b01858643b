"""Embed: S_nom, S_val and each factor's kept edited observations, per policy, batched.

A set's embeddings are cached by (policy config, the set's fingerprints); a set not cached yet
reuses every row an earlier embedding with the same policy config already holds (same fingerprint),
so only new observations reach the embedder. Its output is checked: shape (n, D), finite. Batches
run through the stage's executor (``core/stages/calls.py``: one at a time here, or as Ray tasks)
and are written in set order as they come back.

While worker processes edit and judge a cold run's cells, S_nom and S_val are embedded meanwhile
on a thread of this process (:meth:`EmbedStage.base_sets_meanwhile`).

Inputs: the run context (store, embedders, their call plans) and the sets stage (S_nom, S_val and
the edit set, fingerprinted); a factor's :class:`FactorAssembly`. Outputs: the embeddings, saved
in the store; each call returns the set's embedding cache key and its observation ids.
"""
from __future__ import annotations

import contextlib
import sys
import threading
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from ..cachekeys import cache_key, canonical_json
from ..factors import Factor
from ..observations import Observation
from ..progress import progress
from . import PipelineError, ProgressCallback
from .assemble import FactorAssembly
from .context import RunContext
from .sets import SetsStage, entry_features, fingerprint


class EmbedStage:
    """Embed a set, or a factor's kept edits, into the store (module docstring)."""

    def __init__(self, ctx: RunContext, sets: SetsStage) -> None:
        self.ctx, self.sets = ctx, sets
        self.config, self.store, self.stats, self.quiet = ctx.config, ctx.store, ctx.stats, ctx.quiet

    def _embed(self, policy: str, set_name: str, ids: list[str], fingerprints: list[str],
               load: Callable[[int], Observation], on_progress: ProgressCallback | None) -> str:
        """Embed one set (cached by policy config + fingerprints); reuses rows embedded before."""
        pkey = self.ctx.policy_key(policy)
        key = cache_key(stage="embed", policy=pkey, set=set_name, fingerprints=fingerprints)
        if self.store.find_embeddings(key) is not None:
            self.stats["embed_cache_hits"] += 1
            return key
        emb = self.ctx.embedder(policy)
        reuse = self._reusable_rows(policy, pkey, set(fingerprints))
        bs = max(1, int(getattr(emb, "batch_size", 64) or 64))
        n = len(ids)
        plan = self.ctx.calls.call_plan("embedder", emb, "embed", self.ctx.backend_spec(f"policy {policy}", emb))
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

    def embed_base(self, policy: str, name: str, on_progress: ProgressCallback | None) -> tuple[str, list[str]]:
        """Embed S_nom ("nominal") or S_val ("val") for ``policy``: (its cache key, its ids)."""
        s = self.sets.observation_set(name)
        return self._embed(policy, name, s.data.ids, s.fingerprints, lambda i: s.data[i], on_progress), s.data.ids

    def embed_factor(self, policy: str, factor: Factor, asm: FactorAssembly,
                     on_progress: ProgressCallback | None) -> tuple[str, list[str]] | None:
        """Embed a factor's kept edited observations for ``policy``: (the cache key, the ids); None
        when none is kept."""
        if not asm.kept:
            return None
        s = self.sets.observation_set("edit")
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

    def base_key(self, policy: str, set_name: str) -> str:
        """The cache key of ``policy``'s embeddings of S_nom ("nominal") or S_val ("val")."""
        s = self.sets.observation_set(set_name)
        return cache_key(stage="embed", policy=self.ctx.policy_key(policy), set=set_name, fingerprints=s.fingerprints)

    @contextlib.contextmanager
    def base_sets_meanwhile(self, overlap: bool, on_progress: ProgressCallback | None) -> Iterator[None]:
        """While worker processes edit and judge (``overlap``: there are factors to edit, on worker
        processes), embed S_nom and S_val on a thread of this process (torch releases the GIL; one
        torch thread, the cores are the workers'), so that a cold run overlaps its two largest
        stages. Nothing happens when they are embedded already, or without ``overlap``."""
        job = None
        if overlap:
            missing = [pc.name for pc in self.config.policies
                       if any(self.store.find_embeddings(self.base_key(pc.name, n), touch=False) is None
                              for n in ("nominal", "val"))]
            if missing:
                errors: list[BaseException] = []

                def embed() -> None:
                    try:
                        for name in missing:
                            self.ctx.embedder(name)  # built (torch imported) before the thread count is set
                        with _torch_threads(1):
                            for name in missing:
                                for set_name in ("nominal", "val"):
                                    self.embed_base(name, set_name, None)
                    except BaseException as exc:  # raised in the run's thread, after the edits
                        errors.append(exc)

                job = threading.Thread(target=embed, name="roboart-embed-base", daemon=True)
                job.start()
        try:
            yield
        finally:
            if job is not None:
                job.join()
                if errors:
                    raise errors[0]


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` meanwhile (when torch is imported: an embedder uses it).
    Measured on the 2-core machine under load: one thread per batch is 2-5x faster than two when
    other processes compete for the cores, with bit-identical embeddings (README "Performance")."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _check_embeddings(X: Any, n: int, where: str) -> np.ndarray:
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] != n:
        raise PipelineError(f"{where}: embed() must return shape ({n}, D), got {X.shape}")
    X = X.astype(np.float32, copy=False)
    bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
    if len(bad):
        raise PipelineError(f"{where}: non-finite embeddings in rows {bad[:10].tolist()} of a batch")
    return X

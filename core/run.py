"""One run of the method, stage by stage, into a run store (paper Algorithm 1): :class:`Run`.

::

    edit       per observation x camera: Editor.edit -> n candidates (blobs + rows)
    critique   Critic.judge(original, candidates, factor.instruction, {factor, camera, keypoint})
    assemble   an observation is kept for a factor only if every camera has an accepted candidate
               (the effective decision: a human override wins over the critic)
    embed      S_nom, S_val and each factor's kept edited observations, per policy, batched
    score      kNN cosine (or another scorer) against S_nom
    calibrate  tau from the S_val scores (conformal, eq. 4)
    predict    alpha_f, 1 - alpha_f, interval, ranking; evaluated against truth.json if given
    report     predictions.json, report.md and audit.rrd

Each stage is an object of ``roboart.core.stages`` (that package's docstring is the map; each
module's docstring states its inputs and outputs), made here with the one :class:`RunContext`
they share (config, store, backends, settings, executor, stats) and the stages whose outputs it
consumes. Every stage looks its cache key up in the store first (``cachekeys.cache_key`` of the
inputs), so re-running an unchanged run recomputes nothing and a killed run resumes where it
stopped. ``Run.stats`` counts calls, cache hits and failures.

A factor streams: its first ``first_batch`` observations are edited and judged, a preliminary
prediction is made from those kept (``estimate``), then the rest is edited; the final predictions
come once every factor is edited.

Front ends (CLI, dashboard, experiments, benchmarks) open a ``Run``; the store keeps the durable
writes. Use::

    run = Run.open(RunConfig.load("run.toml"), "runs/x")   # a run directory, or an open RunStore
    results = run.run()                     # {policy: predictions JSON}
    run.run_factor(factor)                  # one (e.g. typed) factor, then predictions again
    run.rescore("hybrid", r_nom=0.7)        # cheap: stored embeddings, new tau / k / n_nom
    run.close()                             # closes the store if the run opened it
"""
from __future__ import annotations

import os
import threading
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .config import RunConfig
from .critics.base import Critic
from .editors.base import Editor
from .embedders.base import PolicyEmbedder
from .factors import Factor, FactorLibrary
from .runstore import RunStore
from .settings import Settings
from .stages import PipelineError, ProgressCallback
from .stages.assemble import AssembleStage, FactorAssembly
from .stages.context import RunContext
from .stages.edit import MAX_FAILURES_WITHOUT_SUCCESS, EditStage, derive_seed
from .stages.embed import EmbedStage
from .stages.estimate import EstimateStage
from .stages.preflight import check_run
from .stages.report import OutputStage
from .stages.score import ScoreStage
from .stages.sets import SetsStage

__all__ = ["Run", "PipelineError", "ProgressCallback", "FactorAssembly", "MAX_FAILURES_WITHOUT_SUCCESS",
           "check_run", "derive_seed"]

FIRST_BATCH = 16  # observations per factor behind a preliminary estimate (the issue asks for 10-20)


class Run:
    """The method for one configuration into one run store (see the module docstring).

    ``quiet``: no progress bars; ``audit``: write audit.rrd after each run; ``audit_layout``: store
    -> the Rerun blueprint stored with it (core imports no layouts: the front end passes
    roboart.layouts.audit.blueprint_for); ``allow_config_change``: run a config whose edit work
    differs from the stored run's; ``workers``: worker processes that edit and judge (None: one per
    core); ``first_batch``: observations of a factor edited before its preliminary estimate (0:
    none); ``on_estimate``: (policy, factor, its prediction) for each preliminary estimate;
    ``editor`` / ``critic`` / ``embedders``: backend objects to use instead of the config's (tests).
    """

    def __init__(self, config: RunConfig, store: RunStore, quiet: bool = False, *,
                 editor: Editor | None = None, critic: Critic | None = None,
                 embedders: Mapping[str, PolicyEmbedder] | None = None, audit: bool = True,
                 allow_config_change: bool = False, audit_layout: Callable[[RunStore], Any] | None = None,
                 workers: int | None = None, first_batch: int | None = None,
                 on_estimate: Callable[[str, str, dict], None] | None = None) -> None:
        self.ctx = ctx = RunContext(config, store, quiet=quiet, editor=editor, critic=critic, embedders=embedders,
                                    workers=workers, allow_config_change=allow_config_change)
        self.first_batch = FIRST_BATCH if first_batch is None else int(first_batch)
        # the stages, each with the context and the stages whose outputs it takes
        self.sets = SetsStage(ctx)
        self.edits = EditStage(ctx, self.sets)
        self.assembly = AssembleStage(ctx, self.sets, self.edits)
        self.embeds = EmbedStage(ctx, self.sets)
        self.scores = ScoreStage(ctx)
        self.outputs = OutputStage(ctx, audit=audit, audit_layout=audit_layout)
        self.estimates = EstimateStage(ctx, self.sets, self.assembly, self.embeds, self.scores, self.outputs,
                                       on_estimate=on_estimate)
        self._lock = threading.RLock()
        self._owns_store = False

    @classmethod
    def open(cls, config: RunConfig, store: RunStore | str | Path, quiet: bool = False, **options: Any) -> Run:
        """A run of ``config`` into ``store``: an open RunStore, or a run directory (opened, and
        closed by :meth:`close`). ``options``: those of the class (audit, workers, ...)."""
        if isinstance(store, RunStore):
            return cls(config, store, quiet, **options)
        run = cls(config, RunStore.open(Path(store)), quiet, **options)
        run._owns_store = True
        return run

    def close(self) -> None:
        """Close the store if :meth:`open` opened it (a store passed in is its opener's to close)."""
        if self._owns_store:
            self.store.close()

    # --- what front ends read ---------------------------------------------------------------
    @property
    def config(self) -> RunConfig:
        return self.ctx.config

    @property
    def store(self) -> RunStore:
        return self.ctx.store

    @property
    def stats(self) -> Counter[str]:
        return self.ctx.stats

    @property
    def settings(self) -> Settings:
        """k, |S_nom|, R_nom, index and threshold per policy (core/settings.py), resolved once."""
        return self.ctx.settings

    @settings.setter
    def settings(self, settings: Settings) -> None:
        """A front end's own values (e.g. the sample's R_nom before its truth files exist), with their sources."""
        self.ctx.settings = settings

    @property
    def library(self) -> FactorLibrary:
        return self.sets.library

    @property
    def audit(self) -> bool:
        """Whether each run writes audit.rrd at its end (``audit=`` of the constructor)."""
        return self.outputs.audit

    @property
    def audit_path(self) -> Path | None:
        """RUN/audit.rrd once written (or found current)."""
        return self.outputs.audit_path

    @property
    def audit_error(self) -> str | None:
        """Why audit.rrd could not be written (None: written, current or not tried)."""
        return self.outputs.audit_error

    def resolve_r_nom(self, policy: str) -> tuple[float, str]:
        """R_nom for a policy and where it came from (policy entry > scoring.r_nom > truth file)."""
        return self.scores.resolve_r_nom(policy)

    # --- running ----------------------------------------------------------------------------
    def run(self, factors: Sequence[str | Factor] | None = None,
            on_progress: ProgressCallback | None = None) -> dict[str, dict[str, Any]]:
        """Edit and critique the factors (default: the config's), then embed, score and predict.

        Returns {policy: predictions JSON} and writes predictions.json, report.md and audit.rrd.
        """
        check_run(self.config, factors, library=self.sets.library, injected=self.ctx.present_backends(),
                  settings=self.settings)
        with self._lock, self.store.lock(f"roboart run ({self.config.source or 'a pipeline'})"):
            self.sets.check_same_work()
            self.sets.observation_set("edit")  # refuses an edit set that would orphan the stored edits
            self.store.save_config(self.config.to_json())
            if factors:
                todo = [f if isinstance(f, Factor) else self.sets.library[f] for f in factors]
            else:
                todo = self.sets.selected_factors()
            self.sets.check_cameras()
            self.sets.check_disjoint_sets()
            # S_nom and S_val embedded on a thread while worker processes edit (cold runs)
            with self.embeds.base_sets_meanwhile(bool(todo) and self.edits.fused.plan() is not None, on_progress):
                indices = self.sets.edit_indices()  # the same seeded subset for every factor
                head, rest = indices[:self.first_batch or 0], indices[self.first_batch or 0:]
                for f in todo:
                    if head and self.edits.edit_and_critique(f, on_progress, head) and rest:
                        self.estimate(f, head, on_progress)  # a first answer while the rest is edited
                    if rest:  # (each cell once per run: a critic failure is retried by the next run)
                        self.edits.edit_and_critique(f, on_progress, rest)
            return self._predict_and_save(on_progress)

    def run_factor(self, factor: Factor, on_progress: ProgressCallback | None = None) -> dict[str, dict[str, Any]]:
        """Run one factor (e.g. typed in the dashboard) through every stage; predictions for all."""
        return self.run([factor], on_progress)

    def estimate(self, factor: Factor, indices: Sequence[int], on_progress: ProgressCallback | None = None
                 ) -> dict[str, dict[str, Any]]:
        """A preliminary prediction of ``factor`` from its kept edits among ``indices`` (core/stages/estimate.py)."""
        return self.estimates.estimate(factor, indices, on_progress)

    def rescore(self, policy: str, r_nom: float | None = None, k: int | None = None, n_nom: int | None = None,
                source: str = "rescore", flags: Mapping[str, str] | None = None) -> dict[str, Any]:
        """New threshold / k / |S_nom| from the stored embeddings only (no editing, no embedding).

        The values given override the run's settings (``self.settings``) for this scoring; ``flags``
        names where each came from (``{"k": "rescore --k"}``; default ``source``): its errors and
        the stored settings say so."""
        sets = {}
        for name in self.store.embedding_sets(policy):
            rec = self.store.embedding_record(policy, name)
            sets[name] = (rec["cache_key"], rec["ids"])
        where = {name: (flags or {}).get(name, source) for name in ("r_nom", "k", "n_nom")}
        base = self.settings[policy] if policy in self.settings else None
        if base is not None:
            base = base.override(where, r_nom=r_nom, k=k, n_nom=n_nom)
        if "nominal" not in sets or "val" not in sets or base is None:
            raise PipelineError(f"{self.store.root}: no stored nominal/val embeddings for policy {policy!r}; "
                                f"run `roboart run` first")
        assemblies = self._stored_assemblies(policy)
        factor_sets = {}
        for f in self.store.factors():
            if f.name in sets:
                factor_sets[f.name] = sets[f.name]
            elif f.name in assemblies:  # every edit discarded: still reported, as empty
                factor_sets[f.name] = ("", [])
        pred = self.scores.score_and_predict(policy, sets["nominal"], sets["val"], factor_sets, assemblies,
                                             settings=base, source=source)
        self.outputs.write_predictions({policy: pred})
        return pred

    def warm(self) -> None:
        """Build what a typed prompt's first estimate needs (each policy's embedder, and its
        estimator where S_nom and S_val are embedded), so that the prompt pays only for its own
        edits: the dashboard calls it in the background once the fill is done."""
        self.ctx.editor_config(), self.ctx.critic_config()
        ex = self.ctx.calls.worker_pool() if self.edits.fused.plan() is not None else None
        if ex is not None:  # the worker processes started (their imports done once)
            for fut in [ex.pool().submit(os.getpid) for _ in range(ex.workers)]:
                fut.result()
        for pc in self.config.policies:
            self.ctx.embedder(pc.name)
            self.estimates.estimator(pc.name, self.store.latest_predictions(pc.name))

    def write_audit(self, force: bool = False) -> str | None:
        """Write RUN/audit.rrd unless it is current (core/stages/report.py); None, or why it was not."""
        return self.outputs.write_audit(force)

    # --- after edit + critique: assemble, embed, score and predict for every policy ----------
    def _predict_and_save(self, on_progress: ProgressCallback | None) -> dict[str, dict[str, Any]]:
        factors = self.store.factors()
        active = self._active_factor_names(factors)
        assemblies = {f.name: self.assembly.assemble(f) for f in factors if f.name in active}
        results = {}
        for pc in self.config.policies:
            nom = self.embeds.embed_base(pc.name, "nominal", on_progress)
            val = self.embeds.embed_base(pc.name, "val", on_progress)
            fsets = {}
            for f in factors:
                if f.name not in assemblies:
                    continue
                got = self.embeds.embed_factor(pc.name, f, assemblies[f.name], on_progress)
                fsets[f.name] = got if got is not None else ("", [])
            results[pc.name] = self.scores.score_and_predict(pc.name, nom, val, fsets, assemblies,
                                                             source="pipeline", on_progress=on_progress)
        self.outputs.write_predictions(results)
        self.outputs.write_report_and_audit()
        return results

    def _active_factor_names(self, factors: Sequence[Factor]) -> set[str]:
        """Factors with at least one edit in this run (typed dashboard factors included)."""
        edited = set(self.store.edited_factors())
        return {f.name for f in factors if f.name in edited}

    def _stored_assemblies(self, policy: str) -> dict[str, dict[str, int]]:
        """Kept / discarded counts of the last predictions (rescore does not re-assemble)."""
        last = self.store.latest_predictions(policy) or {}
        return {name: {"n_discarded": int(v.get("n_discarded", 0)), "n_critic_failures": int(v.get("n_critic_failures", 0))}
                for name, v in (last.get("factors") or {}).items()}

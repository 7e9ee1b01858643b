"""The whole method, stage by stage, into a run store (paper Algorithm 1).

::

    edit       per observation x camera: Editor.edit -> n candidates (blobs + rows)
    critique   Critic.judge(original, candidates, factor.instruction, {factor, camera, keypoint})
    assemble   an observation is kept for a factor only if every camera has an accepted candidate
               (the effective decision: a human override wins over the critic)
    embed      S_nom, S_val and each factor's kept edited observations, per policy, batched
    score      kNN cosine (or another scorer) against S_nom
    calibrate  tau from the S_val scores (conformal, eq. 4)
    predict    alpha_f, 1 - alpha_f, interval, ranking; evaluated against truth.json if given

Every stage looks its cache key up in the store first (``cachekeys.cache_key`` of the inputs), so
re-running an unchanged run recomputes nothing and a killed run resumes where it stopped.
``Pipeline.stats`` counts calls, cache hits and failures. Per-edit seeds, the edit subset and the
failure policy are described where they live: each stage is a module of ``roboart.core.stages``
(preflight, sets, edit, assemble, embed, score; that package's docstring is the map). This module
holds ``Pipeline`` itself: its backends, the order of the stages, and the run's output files
(predictions.json, report.md, audit.rrd).

Use::

    pipe = Pipeline(RunConfig.load("run.toml"), RunStore.open("runs/x"))
    results = pipe.run()                    # {policy: predictions JSON}
    pipe.run_factor(factor)                 # one (e.g. typed) factor, then predictions again
    pipe.rescore("hybrid", r_nom=0.7)       # cheap: stored embeddings, new tau / k / n_nom
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from .cachekeys import canonical_json
from .config import RunConfig
from .critics.base import CRITICS, Critic
from .editors.base import EDITORS, Editor
from .embedders.base import EMBEDDERS, PolicyEmbedder
from .factors import Factor, FactorLibrary
from .runstore import RunStore
from .stages import PipelineError, ProgressCallback
from .stages.assemble import AssembleStage, FactorAssembly
from .stages.calls import BackendSpec, CallsMixin, backend_params
from .stages.edit import MAX_FAILURES_WITHOUT_SUCCESS, EditStage, derive_seed
from .stages.embed import EmbedStage
from .stages.fused import FusedEditStage
from .stages.preflight import check_run
from .stages.score import ScoreStage
from .stages.sets import SetInfo, SetsStage

__all__ = ["Pipeline", "PipelineError", "ProgressCallback", "FactorAssembly", "MAX_FAILURES_WITHOUT_SUCCESS",
           "check_run", "derive_seed"]

log = logging.getLogger("roboart.pipeline")

FIRST_BATCH = 16  # observations per factor behind a preliminary estimate (the issue asks for 10-20)


class Pipeline(SetsStage, EditStage, FusedEditStage, AssembleStage, EmbedStage, ScoreStage, CallsMixin):
    """Runs the method for one configuration into one run store (see the module docstring)."""

    def __init__(self, config: RunConfig, store: RunStore, quiet: bool = False, *,
                 editor: Editor | None = None, critic: Critic | None = None,
                 embedders: Mapping[str, PolicyEmbedder] | None = None, audit: bool = True,
                 allow_config_change: bool = False, audit_layout: Callable[[RunStore], Any] | None = None,
                 workers: int | None = None, first_batch: int | None = None,
                 on_estimate: Callable[[str, str, dict], None] | None = None) -> None:
        self.config, self.store, self.quiet, self.audit = config, store, quiet, audit
        # worker processes that edit and judge (core/stages/calls.py: worker_count); None: one per core
        self.workers = workers
        # observations of a factor edited first, then a preliminary prediction from those kept
        # (estimate()); 0: none. Default: the dashboard's typed prompt gets its first number early
        self.first_batch = FIRST_BATCH if first_batch is None else int(first_batch)
        self.on_estimate = on_estimate  # (policy, factor, its prediction) for each preliminary estimate
        # store -> the Rerun blueprint stored with audit.rrd; the front end passes it (core imports
        # no layouts): roboart.layouts.audit.blueprint_for. None: the viewer's own layout.
        self.audit_layout = audit_layout
        # run a config whose edit set, editor, critic or edit seed differ from the stored run's
        # (its earlier factors then no longer apply); refused by default
        self.allow_config_change = bool(allow_config_change)
        self.audit_error: str | None = None  # why audit.rrd could not be written (None: written or not tried)
        self.audit_path: Path | None = None  # audit.rrd once written
        self._editor, self._critic = editor, critic
        self._embedders: dict[str, PolicyEmbedder] = dict(embedders or {})
        self._sets: dict[str, SetInfo] = {}
        self._known_digests: dict[str, Any] | None = None  # the run's remembered file digests, read once
        self._policy_keys: dict[str, dict[str, Any]] = {}
        self._editor_cfg: dict[str, Any] | None = None
        self._critic_cfg: dict[str, Any] | None = None
        self._library: FactorLibrary | None = None
        self._executor = None  # [execution]'s, made on first use (core/stages/calls.py)
        # role ("editor", "critic", a policy) -> (the backend built from the config, how a worker builds it)
        self._specs: dict[str, tuple[Any, BackendSpec]] = {}
        self._lock = threading.RLock()
        self._estimators: dict[str, Any] = {}  # policy -> Detector fitted for preliminary estimates
        self.stats: Counter[str] = Counter()

    # --- backends (created on first use: heavy imports stay lazy) ---------------------------
    @property
    def editor(self) -> Editor:
        if self._editor is None:
            self._editor = self._build("editor", EDITORS, self.config.editor.name,
                                       backend_params(EDITORS.get(self.config.editor.name), self.config.editor))
        return self._editor

    @property
    def critic(self) -> Critic:
        if self._critic is None:
            self._critic = self._build("critic", CRITICS, self.config.critic.name,
                                       backend_params(CRITICS.get(self.config.critic.name), self.config.critic))
        return self._critic

    def embedder(self, policy: str) -> PolicyEmbedder:
        if policy not in self._embedders:
            pc = self.config.policy(policy)
            emb = self._build(f"policy {policy}", EMBEDDERS, pc.embedder, dict(pc.params))
            self._embedders[policy] = emb
            keyed = self._policy_keys.get(policy)
            if keyed is not None and canonical_json(keyed["config"]) != canonical_json(emb.config()):
                raise PipelineError(f"embedder {pc.embedder!r} of policy {policy!r}: static_config() differs from "
                                    f"config() of the built embedder (a bug in that backend)")
        return self._embedders[policy]

    def _build(self, role: str, registry: Any, name: str, params: dict[str, Any]) -> Any:
        backend = registry.create(name, **params)
        self._specs[role] = (backend, BackendSpec(registry.get(name), params))
        return backend

    def backend_spec(self, role: str, backend: Any) -> BackendSpec | None:
        """How a Ray worker builds ``backend`` if the pipeline built it from the config; None for a
        backend object passed in (it is sent as it is)."""
        built = self._specs.get(role)
        return built[1] if built is not None and built[0] is backend else None

    def editor_config(self) -> dict[str, Any]:
        """The editor's ``config()``, taken once per pipeline (it enters every edit's cache key)."""
        if self._editor_cfg is None:
            self._editor_cfg = self.editor.config()
        return self._editor_cfg

    def critic_config(self) -> dict[str, Any]:
        if self._critic_cfg is None:
            self._critic_cfg = self.critic.config()
        return self._critic_cfg

    def policy_key(self, policy: str) -> dict[str, Any]:
        """The policy's identity in cache keys; taken once, before anything is embedded (an
        embedder that learns ``dim`` from its first batch must not change its key mid-run)."""
        if policy not in self._policy_keys:
            pc = self.config.policy(policy)
            cfg = None
            if policy not in self._embedders:  # known without building it: a cached run loads no model
                try:
                    cfg = EMBEDDERS.get(pc.embedder).static_config(**dict(pc.params))
                except (TypeError, AttributeError):  # parameters it does not take: building says why
                    cfg = None
            if cfg is None:
                cfg = self.embedder(policy).config()
            self._policy_keys[policy] = {"name": pc.name, "embedder": pc.embedder, "params": pc.params,
                                         "config": cfg}
        return self._policy_keys[policy]

    # --- running ----------------------------------------------------------------------------
    def run(self, factors: Sequence[str | Factor] | None = None,
            on_progress: ProgressCallback | None = None) -> dict[str, dict[str, Any]]:
        """Edit and critique the factors (default: the config's), then embed, score and predict.

        Returns {policy: predictions JSON} and writes predictions.json, report.md and audit.rrd.
        """
        injected = [n for n, b in (("editor", self._editor), ("critic", self._critic)) if b is not None]
        check_run(self.config, factors, library=self.library, injected=injected + list(self._embedders),
                  settings=self.settings)
        with self._lock, self.store.lock(f"roboart run ({self.config.source or 'a pipeline'})"):
            self._check_same_work()
            self.observation_set("edit")  # refuses an edit set that would orphan the stored edits
            self.store.save_config(self.config.to_json())
            if factors:
                todo = [f if isinstance(f, Factor) else self.library[f] for f in factors]
            else:
                todo = self.selected_factors()
            self.check_cameras()
            self.check_disjoint_sets()
            with self._base_sets_meanwhile(todo, on_progress):
                for f in todo:
                    indices = self.edit_indices()
                    head, rest = indices[:self.first_batch or 0], indices[self.first_batch or 0:]
                    if head and self._edit_and_critique(f, on_progress, head) and rest:
                        self.estimate(f, head, on_progress)  # a first answer while the rest is edited
                    if rest:  # (each cell once per run: a critic failure is retried by the next run)
                        self._edit_and_critique(f, on_progress, rest)
            return self._predict_and_save(on_progress)

    def run_factor(self, factor: Factor, on_progress: ProgressCallback | None = None) -> dict[str, dict[str, Any]]:
        """Run one factor (e.g. typed in the dashboard) through every stage; predictions for all."""
        return self.run([factor], on_progress)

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
        pred = self._score_and_predict(policy, sets["nominal"], sets["val"], factor_sets, assemblies,
                                       settings=base, source=source)
        self._write_predictions({policy: pred})
        return pred

    @contextlib.contextmanager
    def _base_sets_meanwhile(self, factors: Sequence[Factor], on_progress: ProgressCallback | None) -> Iterator[None]:
        """While worker processes edit and judge, embed S_nom and S_val on a thread of this process
        (torch releases the GIL; one torch thread, the cores are the workers'), so that a cold run
        overlaps its two largest stages. Nothing happens when they are embedded already, when
        nothing is to be edited, or without worker processes."""
        job = None
        if factors and self._fused_plan() is not None:
            missing = [pc.name for pc in self.config.policies
                       if any(self.store.find_embeddings(self._base_key(pc.name, n), touch=False) is None
                              for n in ("nominal", "val"))]
            if missing:
                errors: list[BaseException] = []

                def embed() -> None:
                    try:
                        for name in missing:
                            self.embedder(name)  # built (torch imported) before the thread count is set
                        with _torch_threads(1):
                            for name in missing:
                                for set_name in ("nominal", "val"):
                                    self._embed_base(name, set_name, None)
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

    def warm(self) -> None:
        """Build what a typed prompt's first estimate needs (each policy's embedder, and its
        estimator where S_nom and S_val are embedded), so that the prompt pays only for its own
        edits: the dashboard calls it in the background once the fill is done."""
        self.editor_config(), self.critic_config()
        ex = self.worker_pool() if self._fused_plan() is not None else None
        if ex is not None:  # the worker processes started (their imports done once)
            for fut in [ex.pool().submit(os.getpid) for _ in range(ex.workers)]:
                fut.result()
        for pc in self.config.policies:
            self.embedder(pc.name)
            self._estimator(pc.name, self.store.latest_predictions(pc.name))

    def _estimator(self, policy: str, latest: Mapping[str, Any] | None) -> Any:
        """The Detector fitted on S_nom with tau from S_val for preliminary estimates (None: a
        base set is not embedded yet, or nothing was predicted to take R_nom from): the one the final
        prediction builds (``detector_for``), with the R_nom of the latest predictions."""
        det = self._estimators.get(policy)
        if det is not None:
            return det
        nom = self.store.find_embeddings(self._base_key(policy, "nominal"), touch=False)
        val = self.store.find_embeddings(self._base_key(policy, "val"), touch=False)
        if nom is None or val is None:
            return None
        r_nom = float(latest["r_nom"]) if latest else self.resolve_r_nom(policy)[0]
        det, _, _ = self.detector_for(self.settings[policy], len(nom[0]))
        det.fit(np.asarray(nom[1]))
        det.conformalize_scores(det.score_samples(np.asarray(val[1])), r_nom)
        det.r_nom_ = r_nom
        self._estimators[policy] = det
        return det

    def estimate(self, factor: Factor, indices: Sequence[int], on_progress: ProgressCallback | None = None
                 ) -> dict[str, dict[str, Any]]:
        """A preliminary prediction of ``factor`` from its kept edits among ``indices``, per policy
        whose S_nom and S_val are embedded already: embedded in memory (never stored, so the final
        embeddings, hence predictions, are those of a run without it), scored against S_nom, its
        Wilson interval on what is kept so far, marked ``"preliminary": true`` and stored as the
        policy's latest predictions (the ranking with it); the final prediction replaces it."""
        asm = self.assemble(factor, indices)
        out: dict[str, dict[str, Any]] = {}
        if not asm.kept:
            return out
        s = self.observation_set("edit")
        for pc in self.config.policies:
            latest = self.store.latest_predictions(pc.name)
            det = self._estimator(pc.name, latest)
            if det is None:
                continue  # nothing to rank against yet (a cold run's first factors)
            obs = [s.data[i].with_images({cam: self.store.load_image(h) for cam, h in blobs.items()},
                                         factor=factor.name) for i, blobs in asm.kept]
            X = self.embedder(pc.name).embed(obs)
            self.stats["estimate_rows"] += len(obs)
            pred = det.predict_scores({factor.name: det.score_samples(np.asarray(X, dtype=np.float32))},
                                      {factor.name: asm.n_discarded})
            entry = pred.to_json({})["factors"][factor.name]
            entry.update(preliminary=True, n_edited=len(indices), n_critic_failures=asm.n_critic_failures)
            if latest is None:  # a cold run's first factors: nothing predicted yet
                latest = {"policy": pc.name, "tau": float(det.tau_), "r_nom": det.r_nom_, "factors": {}}
            merged = dict(latest)
            merged["factors"] = {**latest.get("factors", {}), factor.name: entry}
            merged["ranking"] = sorted((n for n, v in merged["factors"].items() if v.get("predicted_success") is not None),
                                       key=lambda n: (merged["factors"][n]["predicted_success"], n))
            merged.pop("evaluation", None)  # against the truth: for final predictions only
            self.store.save_predictions(pc.name, merged)
            out[pc.name] = entry
            if self.on_estimate is not None:
                self.on_estimate(pc.name, factor.name, entry)
        if out:
            self._write_predictions({})
            if on_progress:
                on_progress("estimate", 1, 1)
        return out

    def _base_key(self, policy: str, set_name: str) -> str:
        from .cachekeys import cache_key

        s = self.observation_set(set_name)
        return cache_key(stage="embed", policy=self.policy_key(policy), set=set_name, fingerprints=s.fingerprints)

    # --- after edit + critique: assemble, embed, score and predict for every policy ----------
    def _predict_and_save(self, on_progress: ProgressCallback | None) -> dict[str, dict[str, Any]]:
        factors = self.store.factors()
        assemblies = {f.name: self.assemble(f) for f in factors if f.name in self._active_factor_names(factors)}
        results = {}
        for pc in self.config.policies:
            nom = self._embed_base(pc.name, "nominal", on_progress)
            val = self._embed_base(pc.name, "val", on_progress)
            fsets = {}
            for f in factors:
                if f.name not in assemblies:
                    continue
                got = self._embed_factor(pc.name, f, assemblies[f.name], on_progress)
                fsets[f.name] = got if got is not None else ("", [])
            results[pc.name] = self._score_and_predict(pc.name, nom, val, fsets, assemblies, source="pipeline",
                                                       on_progress=on_progress)
        self._write_predictions(results)
        self._write_report_and_audit()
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

    # --- outputs ----------------------------------------------------------------------------
    def _write_predictions(self, results: Mapping[str, Mapping[str, Any]]) -> Path:
        merged = {}
        for name in self.store.policies():
            latest = self.store.latest_predictions(name)
            if latest is not None:
                merged[name] = latest
        merged.update(results)
        return self.store.write_file("predictions.json", json.dumps({"policies": merged}, indent=2, allow_nan=False))

    def _write_report_and_audit(self) -> None:
        from .report import render_report

        self.store.write_file("report.md", render_report(self.store, stats=dict(self.stats)))
        if self.audit:
            self.write_audit()

    def write_audit(self, force: bool = False) -> str | None:
        """Write RUN/audit.rrd unless the recording there has this run's content key already
        (``force``: write anyway; core/stages/report.py). Returns None when it is current, else the
        one-line reason it was not written (also kept in ``audit_error``): the audit is a secondary
        output, the predictions and report are saved before it, so a failure here is reported,
        never raised."""
        from .stages.report import AUDIT_FILE, audit_content_key, audit_is_current, remember_audit_key

        path = self.store.root / AUDIT_FILE
        key = audit_content_key(self.store, self.audit_layout)
        if not force and audit_is_current(self.store.root, key):
            self.stats["audit_unchanged"] += 1
            self.audit_path, self.audit_error = path, None
            return None
        from .audit import audit_failure, write_run_recording
        from .audit_images import prepare

        try:
            if self.config.execution.backend == "local":  # its images on the edit stage's workers first
                self.stats["audit_images_made"] += prepare(self.store, self.worker_pool())
            blueprint = self.audit_layout(self.store) if self.audit_layout is not None else None
            self.audit_path = write_run_recording(self.store, path, blueprint=blueprint)
            self.audit_error = None
            self.stats["audit_writes"] += 1
            remember_audit_key(self.store.root, key)
        except Exception as exc:
            self.audit_error = audit_failure(exc)
            remember_audit_key(self.store.root, None)
            log.warning("audit recording not written (predictions and report are saved): %s", self.audit_error)
        return self.audit_error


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

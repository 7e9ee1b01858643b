"""The dashboard model: one run store seen through the state classes, with no GUI in it.

``DashboardModel`` reads the run's configuration through ``RunConfig`` and each policy's arrays
from the run store (``runload.py``), keeps one :class:`~roboart.dashboard.threshold.ThresholdState`
per policy, the shared selection, the review sessions (``reviewing.py``: one queue, reviewer name
and undo list per browser tab; the decisions' export), which view fills the page (review or map),
the embedding maps, the background job runner and the audit recording's upkeep (``auditing.py``),
and marks panels dirty when something changed. The viser app (``app.py``) only reads it
and calls its public methods, so everything a user can do in the browser is a method call here,
which the tests call directly.

Threshold changes are recorded in the run store (``add_threshold``, source "dashboard") once the
slider rests, and the audit recording (``audit.rrd``) is re-written in the background after
overrides and threshold changes, so that the audit stays complete.
"""
from __future__ import annotations

import sys
import threading
import time
import traceback
from typing import Any, Callable

import numpy as np

from ..layouts.audit import blueprint_for
from .embedding_map import EmbeddingMap, neighbours, score_of
from .jobs import DirtyFlags, JobRunner
from .auditing import AuditMixin
from .policydata import NOMINAL, PolicyData
from .review import Selection
from .reviewing import ReviewMixin, default_reviewer  # noqa: F401  (default_reviewer: imported from here before)
from .runload import load_policy, read_config, read_settings
from .threshold import ThresholdState

__all__ = ["DashboardModel", "PANELS", "VIEWS", "load_policy"]

# Every panel name the model can mark dirty (the app renders them).
PANELS = ("factors", "review", "neighbours", "embedding_map", "threshold", "policies", "status", "workbench")
# What fills the page: the selected observation under review, or the 3-D embedding map.
VIEWS = ("review", "map")


class DashboardModel(ReviewMixin, AuditMixin):
    """Everything the dashboard shows, for one run store; thread-safe through one lock."""

    def __init__(self, store: Any, message: str = "", job_fn: Callable[..., Any] | None = None,
                 audit: bool = True) -> None:
        self.store = store
        self.message = message  # plain text shown on top of the page (e.g. "sample_data/ is missing")
        self.lock = threading.RLock()
        self.dirty = DirtyFlags()
        self.selection = Selection()
        self.policies: dict[str, PolicyData] = {}
        self.thresholds: dict[str, ThresholdState] = {}
        self.maps: dict[str, EmbeddingMap] = {}
        self.current_policy: str | None = None
        self.compare = False
        self.map_color_mode = "factor"
        self.jobs = JobRunner(on_change=lambda s: self.dirty.mark("factors", "status"))
        self.job_fn = job_fn  # (model, factor, on_progress) -> None; default: the core pipeline
        self.sample_config: Any = None  # the bundled sample's RunConfig, when this is the sample run
        self.published: dict[str, Any] = {}  # policy -> the published experiment's summary (sample run only)
        self.config: Any = None  # the run's RunConfig (re-read on reload); None: see config_error
        self.config_error: str | None = None  # why the run has no usable configuration
        self.view = "review"
        self._init_review()  # the default review session (model.review, model.reviewer); one per browser tab
        self._init_audit(audit)
        self._pending_threshold: dict[str, float] = {}  # policy -> time of the last slider move
        # set once a browser has the page and its figures are drawn (the app sets it): background
        # fills that import torch and embed wait for it, so that they do not slow the first paint
        self.page_served = threading.Event()
        self.reload()

    # -- loading ------------------------------------------------------------------------------
    @property
    def cameras(self) -> list[str]:
        for f in self.store.factors():
            return list(f.prompts)
        return list(self.library().cameras)

    def factor_names(self) -> list[str]:
        return [f.name for f in self.store.factors()]

    def library(self) -> Any:
        """The run's factor library (config ``factors.library``, else the paper's twelve)."""
        if getattr(self, "_library", None) is None:
            from roboart.core.factors import FactorLibrary

            path = None if self.config is None else self.config.factors.library
            try:
                self._library = FactorLibrary.load(path)
            except Exception:
                self._library = FactorLibrary.load(None)
        return self._library

    def library_names(self) -> list[str]:
        """Factors of the run first (typed ones included), then the library's others."""
        names = self.factor_names()
        return names + [n for n in self.library().names if n not in names]

    def library_factor(self, name: str) -> Any:
        f = self.store.factor(name)
        if f is None and name in self.library().factors:
            f = self.library()[name]
        return f

    def interpret(self, text: str, name: str | None = None) -> tuple[Any, str]:
        """A typed prompt -> (Factor, one-line explanation) via the procedural editor's parser."""
        from roboart.core.editors.procedural import interpret_prompt

        return interpret_prompt(text, cameras=tuple(self.cameras), name=name)

    def reload(self) -> None:
        """Re-read the run store (after a background run or an override), keeping R_nom and selection."""
        with self.lock:
            old = {p: (t.r_nom, t.threshold, t.r_nom_source) for p, t in self.thresholds.items()}
            self.config, self.config_error = read_config(self.store)
            self.settings = read_settings(self.store, self.config)  # the run's, as it was scored (core/settings.py)
            policies, thresholds = {}, {}
            for p in self.store.policies():
                data = load_policy(self.store, p, self.config, self.config_error, self.settings)
                if data is None:
                    continue
                policies[p] = data
                thresholds[p] = ThresholdState(data, *old.get(p, (None, None, None)))
            # swapped in whole: a reader without the lock (render thread, tests) never sees them empty
            self.policies, self.thresholds, self.maps = policies, thresholds, {}
            if self.current_policy not in self.policies:
                self.current_policy = next(iter(self.policies), None)
            self.selection.policy = self.current_policy
            self._fates = None  # every edit's fate: counted again on the next read
            self._rebuild_review()
            it = self.review.current
            if self.selection.obs_id is None and it is not None:  # something to show from the start
                self.selection.select(factor=it.factor, obs_id=it.obs_id, camera=it.camera)
        self.dirty.mark(*PANELS)

    # -- threshold ----------------------------------------------------------------------------
    @property
    def threshold(self) -> ThresholdState | None:
        return self.thresholds.get(self.current_policy) if self.current_policy else None

    @property
    def data(self) -> PolicyData | None:
        return self.policies.get(self.current_policy) if self.current_policy else None

    def set_r_nom(self, r_nom: float, policy: str | None = None) -> bool:
        """The R_nom slider: recompute tau and predictions now; persist once the slider rests."""
        policy = policy or self.current_policy
        with self.lock:
            th = self.thresholds.get(policy)
            if th is None or not th.set_r_nom(r_nom):
                return False
            self._pending_threshold[policy] = time.time()
            if self.review.filters.flagged_only or self.review.filters.status == "flagged":
                self.review.refresh()
        self.dirty.mark("threshold", "review", "neighbours", "embedding_map", "policies", "workbench", "factors")
        return True

    def set_threshold(self, threshold: str, policy: str | None = None) -> bool:
        """The threshold rule: "conformal" (eq. 4) or "empirical" (the plain quantile)."""
        policy = policy or self.current_policy
        with self.lock:
            th = self.thresholds.get(policy)
            if th is None or not th.set_threshold(threshold):
                return False
            self._pending_threshold[policy] = time.time()
        self.dirty.mark("threshold", "review", "neighbours", "embedding_map", "policies", "workbench", "factors")
        return True

    def flush_thresholds(self, settle_s: float = 0.0) -> int:
        """Record threshold changes that have rested ``settle_s`` seconds (the render loop calls it)."""
        done = 0
        now = time.time()
        with self.lock:
            for policy, t in list(self._pending_threshold.items()):
                if now - t < settle_s:
                    continue
                th, data = self.thresholds[policy], self.policies[policy]
                self.store.add_threshold(policy, th.r_nom, data.k, data.n_nom, data.score_name, th.tau,
                                         threshold=th.threshold, n_val=len(data.val_scores), source="dashboard")
                pred = dict(self.store.latest_predictions(policy) or {})
                new = th.predictions_json()
                for name, fp in new["factors"].items():  # keep the pipeline's extra per-factor counts
                    fp.update({k: v for k, v in ((pred.get("factors") or {}).get(name) or {}).items() if k not in fp})
                pred.pop("evaluation", None)
                pred.pop("method", None)  # the threshold rule's key before it was "threshold"
                pred.update(new)
                if th.metrics is not None:
                    pred["evaluation"] = th.metrics
                self.store.save_predictions(policy, pred)
                del self._pending_threshold[policy]
                done += 1
        if done:
            self.schedule_audit()
        return done

    def _is_flagged(self, factor: str, obs_id: str) -> bool:
        th = self.threshold
        return bool(th is not None and factor in th.data.factors and th.is_flagged(factor, obs_id))

    # -- policies -----------------------------------------------------------------------------
    def set_policy(self, policy: str) -> None:
        with self.lock:
            if policy not in self.policies:
                raise KeyError(f"unknown policy {policy!r}; the run has: {', '.join(self.policies)}")
            self.current_policy = policy
            self.selection.policy = policy
            self.review.refresh()
        self.dirty.mark(*PANELS)

    def set_compare(self, on: bool) -> None:
        self.compare = bool(on)
        self.dirty.mark("policies", "threshold")

    # -- selection ----------------------------------------------------------------------------
    def select(self, factor: str, obs_id: str, camera: str | None = None, session: Any = None) -> None:
        """Select an observation; an edited one goes under review in ``session``'s queue (a browser
        tab's, e.g. where the map was clicked) and the default one."""
        with self.lock:
            self.selection.select(factor=factor, obs_id=obs_id, camera=camera or self.selection.camera or self.cameras[0])
            if factor != NOMINAL:
                for s in {id(x): x for x in (self.session, session) if x is not None}.values():
                    s.review.go_to(obs_id, factor, self.selection.camera)
                    s.at_end, s.pending = False, None
        self.dirty.mark("review", "neighbours", "embedding_map", "workbench")

    def set_view(self, view: str) -> None:
        """What fills the page: "review" (the selected observation) or "map" (the embedding map)."""
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}; expected one of {', '.join(VIEWS)}")
        self.view = view
        self.dirty.mark("status", "embedding_map", "workbench")

    def embedding_map(self, policy: str | None = None) -> EmbeddingMap | None:
        policy = policy or self.current_policy
        if policy not in self.policies or not len(self.policies[policy].nominal_ids):
            return None  # no embeddings yet (e.g. the sample's snapshot while the fill computes them)
        with self.lock:
            if policy not in self.maps:
                self.maps[policy] = EmbeddingMap(self.policies[policy]).fit()
            return self.maps[policy]

    def pick(self, origin, direction, max_distance: float = 0.08, session: Any = None) -> tuple[str, str] | None:
        """A click in the 3-D map: select the observation whose point the ray hits (under review in
        ``session``, the clicking tab's, and the default one)."""
        emap = self.embedding_map()
        hit = None if emap is None else emap.pick(origin, direction, max_distance)
        if hit is not None:
            self.select(*hit, session=session)
        return hit

    def neighbours(self, k: int | None = None, factor: str | None = None,
                   obs_id: str | None = None) -> dict[str, Any] | None:
        """An observation's (default: the selected one's) k nearest S_nom observations and its score
        against tau, for the current policy."""
        data, th, sel = self.data, self.threshold, self.selection
        factor, obs_id = (factor, obs_id) if obs_id is not None else (sel.factor, sel.obs_id)
        if data is None or obs_id is None or factor is None:
            return None
        emb = data.embedding(factor, obs_id) if len(data.nominal_ids) else None
        if emb is None:
            return {"factor": factor, "obs_id": obs_id, "missing": True}
        k = k or data.k
        if k is None:  # the run has no settings (no usable configuration): k is not known
            return {"factor": factor, "obs_id": obs_id, "missing": True}
        dist, ids = neighbours(data, emb, k + (1 if factor == NOMINAL else 0))
        if factor == NOMINAL:  # a nominal point is its own nearest neighbour: leave it out
            keep = [i for i, o in enumerate(ids) if o != obs_id][:k]
            dist, ids = dist[keep], [ids[i] for i in keep]
        score = data.score(factor, obs_id)
        if score is None:  # not stored: the run's fitted scorer gives it
            score = score_of(data, emb)
        return {"factor": factor, "obs_id": obs_id, "ids": ids, "distances": dist.tolist(),
                "score": score, "tau": th.tau if th else float("inf"),
                "flagged": bool(th is not None and score > th.tau), "missing": False}

    def why_no_embedding(self, factor: str, obs_id: str) -> str:
        """Why an observation has no embedding here: who discarded it, or that it is still to come."""
        data = self.data
        if data is not None and not len(data.nominal_ids):
            return "the policy's embeddings are still being computed (S_nom is not embedded yet)"
        if factor == NOMINAL:
            return "it is not embedded yet"
        decisions = [self.store.effective_decision(obs_id, factor, c) for c in self.cameras]
        rejected = [d for d in decisions if d is not None and not d.accepted]
        if any(d.source == "human" for d in rejected):
            return "you rejected it (a human override), so it is no longer in the factor's set"
        if rejected:
            return "the critic discarded it"
        return "it is not embedded yet"

    # -- images -------------------------------------------------------------------------------
    def original(self, obs_id: str, camera: str, set_name: str = "edit") -> np.ndarray | None:
        try:
            return self.store.original_image(obs_id, camera, set_name)
        except Exception:
            return None

    def candidate_images(self, item: ReviewItem) -> list[np.ndarray]:
        out = []
        for _idx, blob, _params in self.store.candidates(item.obs_id, item.factor, item.camera):
            try:
                out.append(self.store.load_image(blob))
            except Exception:
                out.append(np.zeros((8, 8, 3), np.uint8))
        return out

    # -- background runs ----------------------------------------------------------------------
    def run_factor(self, factor: Any) -> Any:
        """Edit, critique, embed and score one factor in the background; the UI stays responsive."""
        self.store.save_factor(factor)
        fn = self.job_fn or _pipeline_job

        def work(on_progress: Callable[..., None]) -> None:
            fn(self, factor, on_progress)

        def done(_status: Any) -> None:
            self.reload()
            self.schedule_audit()

        self.dirty.mark("factors")
        return self.jobs.submit(factor.name, work, on_done=done)

    # -- the render loop's debounced work, and stopping ----------------------------------------
    def tick(self, threshold_settle_s: float, audit_settle_s: float) -> None:
        """Record threshold changes that rested, re-write the audit once changes rested (in the
        background); the render loop calls it on every tick."""
        try:
            self.flush_thresholds(threshold_settle_s)
            self.flush_audit(audit_settle_s, wait=False)
        except Exception:
            traceback.print_exc()
            self._audit_due = None  # not retried on every tick

    def finish(self, timeout_s: float = 60.0) -> None:
        """On stop: background jobs stop (the run store keeps their finished work), pending threshold
        changes are recorded, and a complete audit is left behind."""
        self.jobs.shutdown()
        running = [j.name for j in self.jobs.jobs.values() if j.state == "running"]
        if running:
            print(f"roboart dashboard: stopping job {running[0]!r} at its next step (its finished work is kept)",
                  file=sys.stderr, flush=True)
        self.flush_thresholds(0.0)
        if self._audit_thread is not None:
            self._audit_thread.join(timeout=timeout_s)
        self.flush_audit(0.0, force=True, wait=True)


def _pipeline_job(model: DashboardModel, factor: Any, on_progress: Callable[..., None]) -> None:
    """The default background job: the core pipeline on one factor of this run."""
    from roboart.core.config import RunConfig
    from roboart.core.run import Run

    config = RunConfig.from_json(model.store.config)
    Run.open(config, model.store, quiet=True, audit_layout=blueprint_for).run_factor(factor, on_progress=on_progress)

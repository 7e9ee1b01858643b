"""The dashboard's state: plain classes that hold what the panels show, tested without a browser.

viser callbacks only call these classes' setters (or mark a panel dirty); the app's render loop
reads them and updates the GUI. Everything here is numpy and the core math (``roboart.core``):

- :class:`PolicyData` — one policy's arrays for a run: nominal embeddings, validation scores
  and, per factor, the kept edited observations with their embeddings and scores.
- :class:`ThresholdState` — R_nom -> tau (eq. 4) -> anomaly flags, predicted success with
  intervals, ranking and, when a truth file exists, Spearman rho and mean absolute error.
- :class:`Selection` — which observation (policy, factor, observation, camera) is selected.
- :class:`EmbeddingMap` — a 3-D PCA of nominal and edited embeddings and ray picking.
- :class:`ReviewState` — review items, filters, navigation and human overrides in the run store.
- :class:`JobRunner` — background runs with progress, one at a time, so the UI stays responsive.
- :class:`DirtyFlags` — which panels must be re-rendered.

The GUI state is server-side and shared: every browser tab sees (and edits) the same state, and
a tab that reconnects gets the current state.
"""
from __future__ import annotations

import math
import sys
import threading
import time
import traceback
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from roboart.core.errors import RoboartError
from roboart.core.evaluate import average_ranks  # noqa: F401  (re-exported for the panels and tests)
from roboart.core.secrets import redact

NOMINAL = "nominal"


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------
@dataclass
class FactorData:
    """The kept (critic- or human-accepted) edited observations of one factor for one policy."""

    name: str
    obs_ids: list[str]
    scores: np.ndarray  # (n,) anomaly scores, higher = more anomalous
    embeddings: np.ndarray | None = None  # (n, D) float32, row i belongs to obs_ids[i]
    n_discarded: int = 0  # observations the critic (or a human) rejected

    def __post_init__(self) -> None:
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if len(self.obs_ids) != len(self.scores):
            raise ValueError(f"factor {self.name!r}: {len(self.obs_ids)} ids but {len(self.scores)} scores")
        if self.embeddings is not None and len(self.embeddings) != len(self.scores):
            raise ValueError(f"factor {self.name!r}: {len(self.embeddings)} embeddings but {len(self.scores)} scores")


@dataclass
class PolicyData:
    """Everything the dashboard needs about one policy in one run."""

    name: str
    nominal_ids: list[str]
    nominal_embeddings: np.ndarray  # (N, D) S_nom
    val_scores: np.ndarray  # (n_val,) scores of S_val against S_nom
    factors: dict[str, FactorData] = field(default_factory=dict)
    k: int = 5
    r_nom: float = 0.65  # measured nominal success rate (truth file or run config); paper: ~65%
    truth: dict[str, Any] | None = None  # truth.json: {"nominal": {...}, "factors": {NAME: {"success_rate", "trials"}}}
    val_ids: list[str] = field(default_factory=list)
    n_nom: int | None = None  # seeded subsample of S_nom the scores used (None = all of it)
    seed: int = 0
    score_name: str = "knn-cosine"
    threshold: str = "conformal"  # threshold rule: eq. 4, or "empirical" (config field scoring.threshold)

    def __post_init__(self) -> None:
        self.val_scores = np.asarray(self.val_scores, dtype=np.float64).reshape(-1)

    def locate(self, factor: str, obs_id: str) -> int | None:
        """Row of ``obs_id`` in ``factor`` (or in S_nom for ``factor == "nominal"``)."""
        ids = self.nominal_ids if factor == NOMINAL else (self.factors[factor].obs_ids if factor in self.factors else [])
        try:
            return ids.index(obs_id)
        except ValueError:
            return None

    def embedding(self, factor: str, obs_id: str) -> np.ndarray | None:
        row = self.locate(factor, obs_id)
        if row is None:
            return None
        if factor == NOMINAL:
            return self.nominal_embeddings[row]
        emb = self.factors[factor].embeddings
        return None if emb is None else emb[row]

    def score(self, factor: str, obs_id: str) -> float | None:
        row = self.locate(factor, obs_id)
        if row is None or factor == NOMINAL:
            return None
        return float(self.factors[factor].scores[row])


# --------------------------------------------------------------------------------------------
# Threshold and predictions
# --------------------------------------------------------------------------------------------
class ThresholdState:
    """R_nom -> tau -> flags, predictions, ranking and metrics for one policy (recomputed on set).

    The math is the core's :class:`~roboart.core.detector.Detector`, re-conformalized on the cached
    S_val scores at every move of the slider (no embedding is scored again).
    """

    def __init__(self, data: PolicyData, r_nom: float | None = None, threshold: str | None = None) -> None:
        from roboart.core.detector import Detector

        self.data = data
        self.r_nom: float = float(data.r_nom if r_nom is None else r_nom)
        self.detector = Detector(score=data.score_name, k=data.k, n_nom=data.n_nom, seed=data.seed,
                                 threshold=data.threshold if threshold is None else threshold)
        self.tau: float = math.inf
        self.warning: str | None = None
        self.predictions: Any = None  # roboart.core.predict.Predictions
        self.metrics: dict[str, Any] | None = None  # evaluate(): {"spearman", "mean_abs_error", "per_factor"}
        self.history: list[tuple[float, float, float]] = []  # (unix time, r_nom, tau)
        self.recompute()

    @property
    def threshold(self) -> str:
        """The threshold rule: "conformal" (eq. 4) or "empirical" (the plain quantile)."""
        return self.detector.threshold

    @property
    def quantile_level(self) -> float:
        """The quantile level of eq. 4, ceil((n_val + 1) R_nom) / n_val (> 1 means tau = +inf)."""
        from roboart.core.conformal import conformal_rank, empirical_rank

        n = len(self.data.val_scores)
        rank = (empirical_rank if self.threshold == "empirical" else conformal_rank)(n, self.r_nom)
        return rank / max(n, 1)

    def set_threshold(self, threshold: str) -> bool:
        from roboart.core.conformal import THRESHOLDS

        if threshold not in THRESHOLDS:
            raise ValueError(f"unknown threshold {threshold!r}; expected one of {', '.join(THRESHOLDS)}")
        if threshold == self.threshold:
            return False
        self.detector.set_params(threshold=threshold)
        self.recompute()
        return True

    def set_r_nom(self, r_nom: float) -> bool:
        """Move the slider; returns True when something changed (and was recomputed)."""
        r_nom = float(r_nom)
        if not 0.0 < r_nom < 1.0:
            raise ValueError(f"R_nom must lie in (0, 1), got {r_nom}")
        if r_nom == self.r_nom and self.predictions is not None:
            return False
        self.r_nom = r_nom
        self.recompute()
        return True

    def recompute(self) -> None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.detector.conformalize_scores(self.data.val_scores, self.r_nom)  # cached S_val scores
        self.tau = self.detector.tau_
        self.warning = str(caught[-1].message) if caught else None
        scores = {name: f.scores for name, f in self.data.factors.items()}
        discarded = {name: f.n_discarded for name, f in self.data.factors.items()}
        self.predictions = self.detector.predict_scores(scores, discarded)
        self.metrics = None
        truth = self.data.truth
        if truth and truth.get("factors"):
            from roboart.core.evaluate import evaluate

            pred = self.predictions_json()
            common = [f for f in pred["ranking"] if f in truth["factors"]]
            if len(common) >= 2:
                pred = dict(pred, factors={f: pred["factors"][f] for f in common},
                            ranking=[f for f in pred["ranking"] if f in common])
                from roboart.core.errors import RoboartError

                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # constant inputs make rho nan: shown as "n/a"
                        self.metrics = evaluate(pred, {"factors": {f: truth["factors"][f] for f in common}})
                except RoboartError as exc:  # a malformed truth file: predictions still shown
                    self.warning = f"truth file not usable: {exc}"
        self.history.append((time.time(), self.r_nom, self.tau))

    def predictions_json(self) -> dict[str, Any]:
        """The CLI's pred.json schema (``roboart predict``) for the current threshold."""
        return self.predictions.to_json(extra={"r_nom": self.r_nom, "k": self.data.k,
                                               "n_val": int(len(self.data.val_scores)),
                                               "score": self.data.score_name, "threshold": self.threshold})

    @property
    def ranking(self) -> list[str]:
        return list(self.predictions.ranking)

    def flags(self, factor: str) -> np.ndarray:
        """(n,) bool: which kept edits of ``factor`` score above tau (anomalous)."""
        if factor == NOMINAL:
            return np.zeros(len(self.data.nominal_ids), dtype=bool)
        return self.data.factors[factor].scores > self.tau

    def is_flagged(self, factor: str, obs_id: str) -> bool:
        s = self.data.score(factor, obs_id)
        return s is not None and s > self.tau

    def rows(self) -> list[dict[str, Any]]:
        """One row per factor, most adverse first: what the Threshold panel's table shows."""
        truth = (self.data.truth or {}).get("factors", {})
        out = []
        for rank, name in enumerate(list(self.ranking) + list(self.predictions.unranked), 1):
            fp = self.predictions.factors[name]
            t = truth.get(name, {})
            out.append({"rank": rank if not fp.empty else None, "factor": name, "anomaly_rate": fp.anomaly_rate,
                        "predicted_success": fp.predicted_success, "ci_low": fp.ci_low, "ci_high": fp.ci_high,
                        "n_kept": fp.n_kept, "n_discarded": fp.n_discarded,
                        "true_success": t.get("success_rate"), "trials": t.get("trials")})
        return out


def true_ranks(truth: dict[str, Any], factors: Sequence[str]) -> dict[str, float]:
    """Rank 1 = lowest true success (most adverse), ties averaged (as Spearman does)."""
    names = [f for f in factors if f in truth.get("factors", {})]
    vals = [truth["factors"][f]["success_rate"] for f in names]
    return dict(zip(names, average_ranks(vals).tolist()))


def predicted_ranks(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    names = [r["factor"] for r in rows]
    return dict(zip(names, average_ranks([r["predicted_success"] for r in rows]).tolist()))


# --------------------------------------------------------------------------------------------
# Selection and the embedding map
# --------------------------------------------------------------------------------------------
@dataclass
class Selection:
    """The selected observation, shared by the Review, Neighbours and Embedding map panels."""

    policy: str | None = None
    factor: str | None = None
    obs_id: str | None = None
    camera: str | None = None

    def select(self, *, policy: str | None = None, factor: str | None = None, obs_id: str | None = None,
               camera: str | None = None) -> bool:
        new = (policy or self.policy, factor or self.factor, obs_id or self.obs_id, camera or self.camera)
        changed = new != (self.policy, self.factor, self.obs_id, self.camera)
        self.policy, self.factor, self.obs_id, self.camera = new
        return changed


def nearest_on_ray(points: np.ndarray, origin: Sequence[float], direction: Sequence[float],
                   max_distance: float) -> int | None:
    """Index of the point closest to a click ray (within ``max_distance``, in front of the camera)."""
    if len(points) == 0:
        return None
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / (np.linalg.norm(d) or 1.0)
    rel = np.asarray(points, dtype=np.float64) - o  # (M, 3)
    t = rel @ d  # (M,) distance along the ray
    perp = np.linalg.norm(rel - t[:, None] * d, axis=1)  # (M,) distance from the ray
    perp[t <= 0] = np.inf
    i = int(np.argmin(perp))
    return i if perp[i] <= max_distance else None


# One colour per factor (tab20-like), nominal grey, anomaly flags red/green.
PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                    [140, 86, 75], [227, 119, 194], [188, 189, 34], [23, 190, 207], [174, 199, 232],
                    [255, 187, 120], [152, 223, 138], [255, 152, 150], [197, 176, 213]], dtype=np.uint8)
NOMINAL_COLOR = np.array([150, 150, 150], dtype=np.uint8)
FLAG_COLOR = np.array([230, 30, 30], dtype=np.uint8)
OK_COLOR = np.array([40, 170, 60], dtype=np.uint8)


def factor_color(factors: Sequence[str], name: str) -> np.ndarray:
    if name == NOMINAL:
        return NOMINAL_COLOR
    return PALETTE[list(factors).index(name) % len(PALETTE)]


class EmbeddingMap:
    """3-D PCA of nominal and edited embeddings of one policy (fit on S_nom, applied to all)."""

    MAX_DIM = 8192  # above this, PCA runs on a seeded subset of coordinates (memory stays small)

    def __init__(self, data: PolicyData, max_nominal: int = 500, seed: int = 0) -> None:
        self.data, self.max_nominal, self.seed = data, max_nominal, seed
        self.points: np.ndarray = np.zeros((0, 3), np.float32)  # (M, 3) in a unit-ish box
        self.labels: list[tuple[str, str]] = []  # (factor or "nominal", obs_id) per point

    def fit(self) -> "EmbeddingMap":
        d = self.data
        rng = np.random.default_rng(self.seed)
        nom_rows = np.arange(len(d.nominal_ids))
        if len(nom_rows) > self.max_nominal:
            nom_rows = np.sort(rng.choice(nom_rows, self.max_nominal, replace=False))
        dim = int(np.shape(d.nominal_embeddings)[1])
        cols = None  # e.g. the diffusion policy's flattened tokens: D in the 100k
        if dim > self.MAX_DIM:
            cols = np.sort(rng.choice(dim, self.MAX_DIM, replace=False))

        def take(E: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
            E = E if rows is None else E[rows]
            return np.asarray(E if cols is None else E[:, cols], np.float32)

        blocks = [take(d.nominal_embeddings, nom_rows)]
        labels = [(NOMINAL, d.nominal_ids[i]) for i in nom_rows]
        for name, f in d.factors.items():
            if f.embeddings is not None and len(f.obs_ids):
                blocks.append(take(f.embeddings))
                labels += [(name, o) for o in f.obs_ids]
        X = np.concatenate(blocks).reshape(sum(len(b) for b in blocks), -1)  # (M, D)
        X = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)  # cosine geometry
        nom = X[: len(nom_rows)]
        mean = nom.mean(0)
        if len(nom) >= 4:
                # (N, D) -> top-3 principal axes (3, D) from the smaller of the two Gram matrices
            C = (nom - mean).astype(np.float64)
            if C.shape[1] > C.shape[0]:
                w, U = np.linalg.eigh(C @ C.T)  # (N, N)
                U = U[:, ::-1][:, :3]
                comps = (U.T @ C) / np.sqrt(np.maximum(w[::-1][:3], 1e-12))[:, None]
            else:
                w, V = np.linalg.eigh(C.T @ C)  # (D, D)
                comps = V[:, ::-1][:, :3].T
            comps = comps.astype(X.dtype)
            if len(comps) < 3:
                comps = np.vstack([comps, np.zeros((3 - len(comps), X.shape[1]), X.dtype)])
        else:
            comps = np.eye(3, X.shape[1], dtype=X.dtype)
        P = (X - mean) @ comps.T  # (M, 3)
        scale = np.percentile(np.abs(P), 99) if len(P) else 1.0
        self.points = (P / (scale or 1.0)).astype(np.float32)
        self.labels = labels
        return self

    def colors(self, flags: dict[str, np.ndarray] | None = None, mode: str = "factor") -> np.ndarray:
        """(M, 3) uint8: by factor (nominal grey), or by anomaly flag (red flagged, green kept)."""
        factors = list(self.data.factors)
        out = np.empty((len(self.labels), 3), np.uint8)
        row_of = {name: {o: i for i, o in enumerate(f.obs_ids)} for name, f in self.data.factors.items()}
        for i, (name, obs) in enumerate(self.labels):
            if name == NOMINAL:
                out[i] = NOMINAL_COLOR
            elif mode == "flag":
                flagged = bool(flags[name][row_of[name][obs]]) if flags and name in flags else False
                out[i] = FLAG_COLOR if flagged else OK_COLOR
            else:
                out[i] = factor_color(factors, name)
        return out

    def pick(self, origin: Sequence[float], direction: Sequence[float], max_distance: float = 0.08,
             visible: Iterable[str] | None = None) -> tuple[str, str] | None:
        """(factor, obs_id) of the point a click ray hits, or None."""
        idx = np.arange(len(self.labels))
        if visible is not None:
            keep = set(visible)
            idx = np.array([i for i, (f, _) in enumerate(self.labels) if f in keep], dtype=int)
        if len(idx) == 0:
            return None
        j = nearest_on_ray(self.points[idx], origin, direction, max_distance)
        return None if j is None else self.labels[int(idx[j])]


def neighbours(data: PolicyData, query: np.ndarray, k: int | None = None) -> tuple[np.ndarray, list[str]]:
    """The k nearest S_nom observations of one embedding: (distances (k,), nominal ids)."""
    from roboart.core.scoring import KNNScorer

    n_used = min(data.n_nom or len(data.nominal_ids), len(data.nominal_ids))
    k = min(k or data.k, n_used)
    metric = "euclidean" if data.score_name == "knn-euclidean" else "cosine"
    cache = data.__dict__.setdefault("_scorers", {})
    key = (metric, data.n_nom, data.seed)
    if key not in cache:  # fitting reads all of S_nom once (row norms): keep it per policy
        cache[key] = KNNScorer(k=1, metric=metric, n_nom=data.n_nom, seed=data.seed).fit(data.nominal_embeddings)
    scorer = cache[key]
    dist, idx = scorer.kneighbors(np.asarray(query, np.float32).reshape(1, -1), k)
    dist, idx = np.asarray(dist).reshape(-1), np.asarray(idx).reshape(-1)
    return dist, [data.nominal_ids[int(i)] for i in idx]


# --------------------------------------------------------------------------------------------
# Review and human overrides
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReviewItem:
    obs_id: str
    factor: str
    camera: str


@dataclass
class ReviewFilters:
    rejected_only: bool = False
    overridden_only: bool = False
    flagged_only: bool = False


class ReviewState:
    """Walks (observation, factor, camera) items of a run store; accept / reject / choose = override.

    ``store`` is a :class:`roboart.core.runstore.RunStore` (``effective_decision``, ``candidates``,
    ``set_override``); ``is_flagged(factor, obs_id)`` says whether the current threshold flags it.
    """

    def __init__(self, store: Any, items: Sequence[ReviewItem],
                 is_flagged: Callable[[str, str], bool] | None = None) -> None:
        self.store = store
        self.all_items = list(items)
        self.is_flagged = is_flagged or (lambda factor, obs: False)
        self.filters = ReviewFilters()
        self.factor: str | None = None  # restrict to one factor (None = all)
        self._visible: list[ReviewItem] = list(self.all_items)
        self.position = 0

    # -- filtering --------------------------------------------------------------------------
    def decision(self, item: ReviewItem) -> Any:
        return self.store.effective_decision(item.obs_id, item.factor, item.camera)

    def set_filters(self, *, rejected_only: bool | None = None, overridden_only: bool | None = None,
                    flagged_only: bool | None = None, factor: str | None | bool = False) -> None:
        f = self.filters
        if rejected_only is not None:
            f.rejected_only = rejected_only
        if overridden_only is not None:
            f.overridden_only = overridden_only
        if flagged_only is not None:
            f.flagged_only = flagged_only
        if factor is not False:
            self.factor = factor or None
        self.refresh()

    def refresh(self) -> None:
        """Re-apply the filters (after an override or a threshold change), keeping the current item."""
        current = self.current
        f = self.filters
        vis = []
        for it in self.all_items:
            if self.factor and it.factor != self.factor:
                continue
            if f.rejected_only or f.overridden_only:
                dec = self.decision(it)
                if f.rejected_only and (dec is None or dec.accepted):
                    continue
                if f.overridden_only and (dec is None or dec.source != "human"):
                    continue
            if f.flagged_only and not self.is_flagged(it.factor, it.obs_id):
                continue
            vis.append(it)
        self._visible = vis
        self.position = vis.index(current) if current in vis else min(self.position, max(len(vis) - 1, 0))

    @property
    def visible(self) -> list[ReviewItem]:
        return self._visible

    @property
    def current(self) -> ReviewItem | None:
        return self._visible[self.position] if self._visible else None

    # -- navigation -------------------------------------------------------------------------
    def next(self) -> ReviewItem | None:
        if self._visible:
            self.position = (self.position + 1) % len(self._visible)
        return self.current

    def prev(self) -> ReviewItem | None:
        if self._visible:
            self.position = (self.position - 1) % len(self._visible)
        return self.current

    def go_to(self, obs_id: str, factor: str | None = None, camera: str | None = None) -> bool:
        """Jump to an item (e.g. a point clicked in the embedding map); clears filters that hide it."""
        def match(it: ReviewItem) -> bool:
            return it.obs_id == obs_id and (factor is None or it.factor == factor) and \
                (camera is None or it.camera == camera)

        for _ in range(2):
            for i, it in enumerate(self._visible):
                if match(it):
                    self.position = i
                    return True
            if not any(match(it) for it in self.all_items):
                return False
            self.filters = ReviewFilters()
            self.factor = None
            self.refresh()
        return False

    # -- overrides (persisted in the run store, marked human) -------------------------------
    def accept(self, best: int | None = None, reason: str = "accepted by a human reviewer") -> None:
        it = self._need_current()
        if best is None:
            dec = self.decision(it)
            best = dec.best if dec is not None and dec.best is not None else 0
        self.store.set_override(it.obs_id, it.factor, it.camera, True, int(best), reason)
        self.refresh()

    def reject(self, reason: str = "rejected by a human reviewer") -> None:
        it = self._need_current()
        self.store.set_override(it.obs_id, it.factor, it.camera, False, None, reason)
        self.refresh()

    def choose(self, index: int, reason: str | None = None) -> None:
        self.accept(index, reason or f"candidate {index} chosen by a human reviewer")

    def _need_current(self) -> ReviewItem:
        it = self.current
        if it is None:
            raise LookupError("no observation to review (the filters hide everything)")
        return it


# --------------------------------------------------------------------------------------------
# Background jobs and dirty flags
# --------------------------------------------------------------------------------------------
@dataclass
class JobStatus:
    name: str
    state: str = "queued"  # queued | running | done | failed
    progress: float = 0.0  # 0..1
    message: str = ""
    started: float | None = None
    finished: float | None = None


class JobRunner:
    """Runs jobs one at a time in a daemon thread; ``fn(on_progress)`` with ``on_progress(stage, done, total)``.

    ``on_progress`` has the pipeline's ProgressCallback shape (stage name, items done, items total).
    """

    def __init__(self, on_change: Callable[[JobStatus], None] | None = None) -> None:
        self.on_change = on_change or (lambda s: None)
        self.jobs: dict[str, JobStatus] = {}
        self._queue: list[tuple[JobStatus, Callable, Callable | None]] = []
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None

    def submit(self, name: str, fn: Callable[[Callable[..., None]], Any],
               on_done: Callable[[JobStatus], None] | None = None) -> JobStatus:
        with self._cv:
            cur = self.jobs.get(name)
            if cur is not None and cur.state in ("queued", "running"):
                return cur  # already on its way: a second click must not run it twice
            status = JobStatus(name)
            self.jobs[name] = status
            self._queue.append((status, fn, on_done))
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._work, name="roboart-jobs", daemon=True)
                self._thread.start()
            self._cv.notify()
        self.on_change(status)
        return status

    @property
    def busy(self) -> bool:
        return any(s.state in ("queued", "running") for s in self.jobs.values())

    def wait(self, timeout: float = 60.0) -> bool:
        end = time.time() + timeout
        while self.busy and time.time() < end:
            time.sleep(0.02)
        return not self.busy

    def _work(self) -> None:
        while True:
            with self._cv:
                if not self._queue:
                    return
                status, fn, on_done = self._queue.pop(0)
            status.state, status.started = "running", time.time()
            self.on_change(status)

            def on_progress(stage: str = "", done: float = 0, total: float | None = None) -> None:
                frac = float(done) / total if total else 0.0
                status.progress = min(max(frac, 0.0), 1.0)
                status.message = f"{stage}: {int(done)}/{int(total or 0)}" if stage else status.message
                self.on_change(status)

            state, message = "done", ""
            try:
                fn(on_progress)
            except Exception as exc:  # shown in the UI; the run store keeps all finished work
                state, message = "failed", f"{type(exc).__name__}: {exc}"
                if isinstance(exc, RoboartError):  # the user's to fix (e.g. the run is in use): one line
                    print(f"roboart dashboard: job {status.name!r} failed: {redact(str(exc))}", file=sys.stderr, flush=True)
                else:  # a bug: the traceback helps whoever reports it
                    traceback.print_exc()
            if on_done is not None:  # e.g. reload the model: done before the job counts as finished
                try:
                    on_done(status)
                except Exception:
                    traceback.print_exc()
            status.state = state
            status.progress = 1.0 if state == "done" else status.progress
            status.message = message or status.message or "done"
            status.finished = time.time()
            self.on_change(status)


class DirtyFlags:
    """A thread-safe set of panel names to re-render; callbacks mark, the render loop takes."""

    def __init__(self) -> None:
        self._names: set[str] = set()
        self._lock = threading.Lock()
        self.event = threading.Event()

    def mark(self, *names: str) -> None:
        with self._lock:
            self._names.update(names)
        self.event.set()

    def take(self) -> set[str]:
        with self._lock:
            names, self._names = self._names, set()
            self.event.clear()
        return names

"""Score, calibrate, predict: kNN cosine (or another scorer) against S_nom, tau from the S_val
scores (conformal, eq. 4), then alpha_f, 1 - alpha_f, interval and ranking per factor (``Detector``).

Scores are cached in the store by (S_nom embeddings, query embeddings, score, k, n_nom, seed, and
the search when it is approximate), so S_nom is read only when a score is missing. The S_val scores
that fix tau and the factor scores come from one Detector, hence one search (``scoring.index``,
resolved once per policy: "auto" is exact below ``ann.AUTO_MIN_ROWS`` rows of S_nom): an approximate
index raises the scores of both alike, and tau follows. k and n_nom come from the policy entry
(``policies[].k`` / ``n_nom``), else from [scoring]. R_nom comes from the policy entry, else scoring.r_nom,
else the policy's truth file; with a truth file the predictions are also evaluated against it.

Inputs: the run context (store, settings, truth files) and, per policy, the embedding cache keys
and ids of S_nom, S_val and each factor's kept set, with each factor's kept / discarded counts (a
:class:`FactorAssembly`, or the counts of the stored predictions). Output: the policy's
predictions JSON, saved in the store with its scores, threshold row and settings.
"""
from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..cachekeys import cache_key, json_default
from ..errors import RoboartError
from ..settings import PolicySettings, Settings
from . import PipelineError, ProgressCallback
from .assemble import FactorAssembly
from .context import RunContext

log = logging.getLogger("roboart.pipeline")


class ScoreStage:
    """R_nom, the detector, and scoring + predicting one policy (module docstring)."""

    def __init__(self, ctx: RunContext) -> None:
        self.ctx, self.config, self.store, self.stats = ctx, ctx.config, ctx.store, ctx.stats

    def resolve_r_nom(self, policy: str) -> tuple[float, str]:
        """R_nom for a policy and where it came from (policy entry > scoring.r_nom > truth file)."""
        st = self.ctx.settings[policy]
        if st.r_nom is None:
            raise PipelineError(st.r_nom_error or f"config field 'scoring.r_nom' is required for policy {policy!r}")
        return st.r_nom, st.source("r_nom")

    def detector_for(self, st: PolicySettings, n_rows: int) -> tuple[Any, str, dict[str, int]]:
        """The policy's (unfitted) Detector for an S_nom of ``n_rows`` rows, with its search resolved
        ("auto" is exact below ``ann.AUTO_MIN_ROWS`` rows of the |S_nom| used), and that search."""
        from ..ann import resolve_index
        from ..scoring import KNN_SCORES

        n_used = n_rows if st.n_nom is None else min(int(st.n_nom), n_rows)
        index, params = (resolve_index(st.index, n_used, dict(st.index_params)) if st.score in KNN_SCORES
                         else ("exact", {}))
        return st.detector(index, params), index, params

    def score_and_predict(self, policy: str, nom: tuple[str, list[str]], val: tuple[str, list[str]],
                          factor_sets: Mapping[str, tuple[str, list[str]]], assemblies: Mapping[str, Any],
                          settings: PolicySettings | None = None, source: str = "pipeline",
                          on_progress: ProgressCallback | None = None) -> dict[str, Any]:
        """``settings``: what to score with (a rescore's overrides); default: this run's (``ctx.settings``)."""
        st = self.ctx.settings[policy] if settings is None else settings
        k, n_nom = st.k, st.n_nom
        if st.r_nom is None:
            raise PipelineError(st.r_nom_error or f"config field 'scoring.r_nom' is required for policy {policy!r}")
        r_nom, r_src = st.r_nom, st.source("r_nom")
        nom_key, _ = nom
        detector, index, index_params = self.detector_for(st, len(nom[1]))
        # exact scores keep their old cache keys; an approximate search's key names it and its knobs
        searched = {} if index == "exact" else {"index": index, "index_params": index_params}
        # the whole step's inputs: when the latest predictions were made from exactly these, they are
        # the answer (a cached run imports no scipy, scores nothing, appends no row)
        inputs = dict(policy=policy, nominal=nom_key, val=val[0], r_nom=r_nom, r_src=r_src, k=k, n_nom=n_nom,
                      detector=detector.get_params(), source=source,
                      factors=[[name, emb_key, _counts(assemblies.get(name))] for name, (emb_key, _) in factor_sets.items()],
                      truth=_file_digest(self.config.truth.get(policy)), code=_code_digest())

        def step_key() -> str:  # with the threshold history's last row: a dashboard's change counts
            history = self.store.thresholds(policy)
            return cache_key(stage="predict", last_threshold=history[-1]["id"] if history else None, **inputs)

        latest = self.store.latest_predictions(policy)
        preliminary = latest is not None and any(v.get("preliminary") for v in (latest.get("factors") or {}).values())
        if latest is not None and not preliminary and _predict_keys(self.store.root).get(policy) == step_key():
            self.stats["predict_cache_hits"] += 1
            if on_progress:
                on_progress("predict", 1, 1)
            return latest
        fitted = False  # S_nom is read only when a score is not in the store yet

        def scores_of(set_name: str, emb_key: str) -> np.ndarray:
            nonlocal fitted
            key = cache_key(stage="score", nominal=nom_key, query=emb_key, score=st.score, k=k, n_nom=n_nom,
                            seed=st.seed, **searched)
            hit = self.store.find_scores(key)
            if hit is not None:
                self.stats["score_cache_hits"] += 1
                return hit[1]
            if not fitted:
                _, X_nom = self.store.embeddings(policy, nom_key)
                detector.fit(X_nom)
                fitted = True
            ids, X = self.store.embeddings(policy, emb_key)
            s = detector.score_samples(X)  # (n,)
            self.stats["score_calls"] += 1
            self.store.save_scores(key, policy, set_name, emb_key, nom_key, st.score, k, n_nom, st.seed, ids, s)
            return s

        val_scores = scores_of("val", val[0])
        factor_scores, discarded = {}, {}
        total = len(factor_sets)
        for done, (name, (emb_key, _)) in enumerate(factor_sets.items(), 1):
            factor_scores[name] = scores_of(name, emb_key) if emb_key else np.zeros(0)
            a = assemblies.get(name)
            discarded[name] = int(a.n_discarded if isinstance(a, FactorAssembly) else (a or {}).get("n_discarded", 0))
            if on_progress:
                on_progress("score", done, total)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            detector.conformalize_scores(val_scores, r_nom)
        for w in caught:
            log.warning("policy %s: %s", policy, w.message)
        tau = detector.tau_
        if not _same_threshold(self.store.thresholds(policy), r_nom, k, n_nom, st.score, tau, st.threshold,
                               len(val_scores), source):  # the history records changes, not reruns
            self.store.add_threshold(policy, r_nom, k, n_nom, st.score, tau, threshold=st.threshold,
                                     n_val=len(val_scores), source=source)
        pred = detector.predict_scores(factor_scores, discarded)
        n_set = len(nom[1])
        rec = self.store.embedding_record(policy, nom_key)
        extra = {"policy": policy, "r_nom": r_nom, "r_nom_source": r_src, "k": k, "n_val": int(len(val_scores)),
                 "score": st.score, "threshold": st.threshold, "rank": detector.rank_,
                 "n_nom": n_set if n_nom is None else min(int(n_nom), n_set),  # |S_nom| used, as `roboart predict`
                 "n_nominal_set": n_set, "seed": st.seed, "dim": None if rec is None else rec["dim"],
                 "val_anomaly_rate": detector.val_anomaly_rate_, "index": index}
        out = pred.to_json(extra)
        for name, v in out["factors"].items():
            a = assemblies.get(name)
            v["n_critic_failures"] = int(a.n_critic_failures if isinstance(a, FactorAssembly)
                                         else (a or {}).get("n_critic_failures", 0))
        truth = self.ctx.truth(policy)
        if truth is not None:
            from ..evaluate import evaluate

            try:
                out["evaluation"] = evaluate(out, truth)
            except RoboartError as exc:
                # a run still filling in (the dashboard predicts after every factor) has too few
                # factors to rank: that is progress, not a problem worth a warning
                level = logging.INFO if len(out["factors"]) < 2 else logging.WARNING
                log.log(level, "policy %s: evaluation skipped: %s", policy, exc)
                out["evaluation"] = {"error": str(exc)}
        if latest is None or json.loads(json.dumps(out, default=json_default)) != latest:
            self.store.save_predictions(policy, out)  # a rerun that changed nothing adds no row
        stored = Settings.load(self.store) or Settings({})
        stored.with_policy(st).save(self.store)  # what this policy was scored with, for its readers
        _remember_predict_key(self.store.root, policy, step_key())
        if on_progress:
            on_progress("predict", 1, 1)
        return out


def _same_threshold(history: list[dict[str, Any]], r_nom: float, k: int, n_nom: int | None, score: str, tau: float,
                    threshold: str, n_val: int, source: str) -> bool:
    """Whether the policy's latest threshold row says exactly this (then none is appended)."""
    if not history:
        return False
    last = history[-1]
    tau_v = float("inf") if tau is None or not np.isfinite(tau) else float(tau)
    return (last["r_nom"] == float(r_nom) and last["k"] == int(k) and last["n_nom"] == (None if n_nom is None else int(n_nom))
            and last["score"] == score and last["threshold"] == threshold and last["n_val"] == int(n_val)
            and last["tau"] == tau_v and last["source"] == source)


PREDICT_KEYS = "predict.keys.json"  # RUN/: policy -> the inputs' key of its latest predictions


def _counts(a: Any) -> list[int]:
    if isinstance(a, FactorAssembly):
        return [a.n_discarded, a.n_critic_failures]
    return [int((a or {}).get("n_discarded", 0)), int((a or {}).get("n_critic_failures", 0))]


def _file_digest(path: Any) -> str | None:
    if path is None:
        return None
    import hashlib

    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def _predict_keys(root: Path) -> dict[str, str]:
    try:
        data = json.loads((root / PREDICT_KEYS).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _remember_predict_key(root: Path, policy: str, key: str) -> None:
    from ..blobstore import atomic_write

    keys = _predict_keys(root)
    keys[policy] = key
    atomic_write(root / PREDICT_KEYS, json.dumps(keys, indent=1, sort_keys=True).encode(), fsync=False)


def _code_digest() -> list[str | None]:
    """The modules that make a prediction: a changed one (an upgrade) predicts again."""
    from .report import _source_hash

    return [_source_hash(m) for m in ("roboart.core.predict", "roboart.core.detector", "roboart.core.evaluate",
                                      "roboart.core.conformal", "roboart.core.stages.score")]

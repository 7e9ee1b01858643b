"""Step 2 and 3: Algorithm 1 through the core pipeline, and the table-2 analog.

One run store (``WORK/store``) holds both policies: the edits and critic decisions do not depend
on the policy, so they are made once. The pipeline runs with the first policy's detector, then
each policy is re-scored from its stored embeddings with its own k and |S_nom| (section 5.1:
k = 5, |S_nom| = 3000 for pi_hyb; k = 10, |S_nom| = 500 for pi_dfn; or the largest the sample
holds). R_nom is each policy's nominal success measured in the cell (step 1).
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from roboart.layouts.audit import blueprint_for

from .config import ExperimentConfig, PolicySpec
from .results import load_step, observations_digest, policy_digest, save_step
from .truth import evaluation_truth, r_nom_of

log = logging.getLogger("roboart.experiment")


def detector_of(spec: PolicySpec, n_available: int) -> tuple[int, int | None, list[str]]:
    """(k, n_nom or None = all, notes): the paper's detector, shrunk to what the sample holds."""
    notes = []
    n_nom = spec.n_nom
    if n_nom is not None and n_nom >= n_available:
        if n_nom > n_available:
            notes.append(f"|S_nom| = {n_nom} asked, the sample holds {n_available}: all of them used")
        n_nom = None
    size = n_available if n_nom is None else n_nom
    k = spec.k
    if k > size:
        notes.append(f"k = {k} > |S_nom| = {size}: k = {size} used")
        k = size
    return k, n_nom, notes


def store_dir(cfg: ExperimentConfig):
    return cfg.work / "store"


def run_config(cfg: ExperimentConfig, truths: dict[str, dict[str, Any]]):
    from roboart.core.config import RunConfig

    first = cfg.policies[0]
    pols = []
    for spec in cfg.policies:
        r_nom, _ = r_nom_of(truths[spec.name], spec)
        pols.append({"name": spec.name, "embedder": "policy", "params": {"path": str(spec.path.resolve())},
                     "r_nom": r_nom})
    from roboart.core.observations import ObservationSet

    n_nominal = len(ObservationSet(cfg.nominal))
    k, n_nom, _ = detector_of(first, n_nominal)
    scoring = {"score": cfg.predict.score, "k": k, "threshold": cfg.predict.threshold, "seed": cfg.predict.seed}
    if n_nom is not None:
        scoring["n_nom"] = n_nom
    data = {"observations": {"nominal": str(cfg.nominal.resolve()), "val": str(cfg.val.resolve())},
            "factors": {"names": list(cfg.factors),
                        **({"library": str(cfg.library.resolve())} if cfg.library is not None else {})},
            "editor": {"name": cfg.predict.editor}, "critic": {"name": cfg.predict.critic},
            "edit": {"n_candidates": cfg.predict.n_candidates, "n_per_factor": cfg.predict.n_edit,
                     "seed": cfg.predict.seed},
            "policies": pols, "scoring": scoring}
    return RunConfig.from_dict(data), n_nominal


def summarise(pred: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """Predictions JSON + evaluation against truth -> the experiment's per-policy record."""
    from roboart.core.evaluate import evaluate

    # only the experiment's factors (the run store may hold others, e.g. typed in the dashboard)
    pred = {**pred, "factors": {n: v for n, v in pred["factors"].items() if n in truth["factors"]},
            "ranking": [n for n in (pred.get("ranking") or []) if n in truth["factors"]]}
    ev = evaluate(pred, evaluation_truth(truth))
    factors = {}
    for name, p in pred["factors"].items():
        t = truth["factors"].get(name, {})
        factors[name] = {"predicted_success": p.get("predicted_success"), "pred_ci_low": p.get("ci_low"),
                         "pred_ci_high": p.get("ci_high"), "anomaly_rate": p.get("anomaly_rate"),
                         "n_edited": p.get("n_kept"), "n_discarded": p.get("n_discarded"),
                         "true_success": t.get("success_rate"), "true_ci_low": t.get("ci_low"),
                         "true_ci_high": t.get("ci_high"), "trials": t.get("trials"),
                         "predicted_rank": ev["per_factor"].get(name, {}).get("predicted_rank"),
                         "true_rank": ev["per_factor"].get(name, {}).get("true_rank")}
    return {"spearman": ev["spearman"], "mean_abs_error": ev["mean_abs_error"], "n_factors": ev["n_factors"],
            "missing": ev["missing"], "tau": pred.get("tau"), "ranking": pred.get("ranking"),
            "val_anomaly_rate": pred.get("val_anomaly_rate"), "factors": factors}


def predict_step(cfg: ExperimentConfig, truths: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Run the pipeline (resumable through its run store) and score each policy with its detector."""
    inputs = {"step": "predict", "nominal": observations_digest(cfg.nominal), "val": observations_digest(cfg.val),
              "factors": list(cfg.factors), "predict": cfg.to_json()["predict"],
              **({"library": _digest(cfg.library)} if cfg.library is not None else {}),
              "policies": {s.name: {"weights": policy_digest(s.path), "k": s.k, "n_nom": s.n_nom,
                                    "r_nom": r_nom_of(truths[s.name], s)[0]} for s in cfg.policies},
              "truth": {s.name: truths[s.name] for s in cfg.policies}}
    path = cfg.out / "predictions.json"
    hit = load_step(path, inputs)
    if hit is not None:
        return hit

    from roboart.core.run import Run
    from roboart.core.runstore import RunStore

    rc, n_nominal = run_config(cfg, truths)
    store = RunStore.open(store_dir(cfg))
    try:
        # the work dir's store is this experiment's cache, and every factor of it is re-run here
        pipe = Run.open(rc, store, quiet=cfg.quiet, allow_config_change=True, audit_layout=blueprint_for)
        pipe.run()
        out: dict[str, Any] = {"store": str(store_dir(cfg)), "n_nominal_set": n_nominal,
                               "n_val": None, "stats": dict(pipe.stats), "policies": {}}
        for spec in cfg.policies:
            k, n_nom, notes = detector_of(spec, n_nominal)
            r_nom, r_src = r_nom_of(truths[spec.name], spec)
            pred = pipe.rescore(spec.name, r_nom=r_nom, k=k, n_nom=n_nom, source="experiment")
            rec = summarise(pred, truths[spec.name])
            rec.update(k=k, n_nom=n_nom if n_nom is not None else n_nominal, r_nom=r_nom, r_nom_source=r_src,
                       detector_notes=notes, n_val=pred.get("n_val"), score=cfg.predict.score,
                       threshold=cfg.predict.threshold, embedding_dim=_dim(store, spec.name))
            out["n_val"] = pred.get("n_val")
            out["policies"][spec.name] = rec
    finally:
        store.close()
    return save_step(path, inputs, out)


def _dim(store, policy: str) -> int | None:
    try:
        _, X = store.embeddings(policy, "nominal")
        return int(X.shape[1])
    except Exception:  # noqa: BLE001 - informational only
        return None


def stored_embeddings(cfg: ExperimentConfig, policy: str) -> dict[str, np.ndarray]:
    """{"nominal", "val", factor...: (N, D) float32} from the run store (factors with kept edits)."""
    from roboart.core.runstore import RunStore

    store = RunStore.open(store_dir(cfg))
    try:
        out = {}
        for name in ("nominal", "val", *cfg.factors):
            try:
                _, X = store.embeddings(policy, name)
            except Exception:  # noqa: BLE001 - a factor whose edits were all discarded has none
                continue
            out[name] = np.array(X, dtype=np.float32)
        return out
    finally:
        store.close()


def _digest(path) -> str:
    """The library file's content hash: an edited library re-runs the step."""
    import hashlib
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]

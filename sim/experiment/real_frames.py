"""Step 4 (section 5.3, appendix E): the same anomaly detector on *real* first frames.

For every condition the cell renders the first observation of the truth episodes (the same seeds,
so the same scenes the truth rollouts started from; only ``Cell.reset``, no episode is run). Each
policy embeds them, the detector of step 2 (same S_nom subsample, k and tau) flags them, and
``1 - alpha_f_real`` is compared with the true success rates (the table-3 analog).

Diagnostics for when the numbers fall short:

- *edit realism*: in the policy's embedding space, the mean kNN cosine distance of the edited
  observations of a factor to its real first frames, against the same distance from nominal
  (S_val) observations, and against real-to-real (leave-one-out). ``realism_ratio`` =
  edited->real / nominal->real: below 1 the edits moved towards the real factor, near 0 they
  match it as well as real frames match each other (``floor_ratio`` = real->real / nominal->real);
- *anomaly gap*: per factor, the anomaly rate on edits minus the anomaly rate on real frames.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .config import ExperimentConfig, PolicySpec
from .results import load_step, policy_digest, read_json, save_step, write_json


def frame_seeds(truth: dict[str, Any], factor: str, cfg: ExperimentConfig) -> list[int]:
    entry = truth["nominal"] if factor == "nominal" else truth["factors"][factor]
    seeds = [int(s) for s in (entry.get("seeds") or [])]
    if not seeds:
        seeds = list(range(cfg.truth.seed, cfg.truth.seed + int(entry.get("trials") or cfg.truth.episodes)))
    n = cfg.real.episodes
    return seeds[:n] if n is not None else seeds


def render_first_frames(factor: str, seeds: list[int], out: str | Path, cell_config=None) -> Path:
    """The real first observations of ``seeds`` under ``factor`` as an ObservationSet (cached)."""
    from roboart.core.observations import ObservationSetWriter
    from roboart.sim.scene import Cell

    out = Path(out)
    key = {"factor": factor, "seeds": list(seeds), "cell": cell_config.to_json() if cell_config else None}
    stamp = out / "frames.json"
    if (out / "manifest.json").is_file() and stamp.is_file() and read_json(stamp) == key:
        return out
    if out.exists():
        import shutil

        shutil.rmtree(out)
    cell = Cell(cell_config)
    try:
        writer = ObservationSetWriter(out)
        for s in seeds:
            writer.add(cell.reset(factor, int(s)))
        writer.close()
    finally:
        cell.close()
    write_json(stamp, key)
    return out


def _knn_mean(X_ref: np.ndarray, X: np.ndarray, k: int, leave_one_out: bool = False) -> float | None:
    from roboart.core.scoring import KNNScorer

    n_ref = len(X_ref) - (1 if leave_one_out else 0)
    if n_ref < 1 or len(X) == 0:
        return None
    k = min(k, n_ref)
    sc = KNNScorer(k=k + (1 if leave_one_out else 0), metric="cosine").fit(X_ref)
    d = sc.kneighbors(X)[0]  # (n, k[+1]) ascending
    if leave_one_out:
        d = d[:, 1:]
    return float(d[:, :k].mean())


def real_step(cfg: ExperimentConfig, spec: PolicySpec, truth: dict[str, Any], pred: dict[str, Any],
              embeddings: dict[str, np.ndarray]) -> dict[str, Any]:
    """Embed the real first frames, flag them with the step-2 detector, evaluate, diagnose."""
    conditions = ("nominal", *cfg.factors)
    seeds = {c: frame_seeds(truth, c, cfg) for c in conditions}
    inputs = {"step": "real", "policy": policy_digest(spec.path), "seeds": seeds, "cell": cfg.cell_config().to_json(),
              "detector": {k: pred.get(k) for k in ("k", "n_nom", "tau", "score", "r_nom")},
              "edited": {n: [int(X.shape[0]), float(np.asarray(X, np.float64).sum())] for n, X in embeddings.items()}}
    path = cfg.out / "real" / f"{spec.name}.json"
    hit = load_step(path, inputs)
    if hit is not None:
        return hit

    from roboart.core.detector import Detector
    from roboart.core.observations import ObservationSet
    from roboart.sim.policies import PolicyCheckpointEmbedder

    emb = PolicyCheckpointEmbedder(spec.path)
    real: dict[str, np.ndarray] = {}
    for c in conditions:
        d = render_first_frames(c, seeds[c], cfg.work / "real_frames" / c, cfg.cell_config())
        X = emb.embed(list(ObservationSet(d)))  # (n, D)
        real[c] = X
        np.save(_emb_path(cfg, spec.name, c), X)
    # the detector of step 2: same score, k, S_nom subsample (seed) and tau
    k = int(pred["k"])
    n_nom = pred["n_nom"] if pred["n_nom"] < len(embeddings["nominal"]) else None
    detector = Detector(score=cfg.predict.score, k=k, n_nom=n_nom, threshold=cfg.predict.threshold,
                        seed=cfg.predict.seed).fit(embeddings["nominal"]).conformalize(embeddings["val"], pred["r_nom"])
    tau, val_scores = detector.tau_, detector.val_scores_
    scores = {c: detector.score_samples(real[c]) for c in conditions}  # (n_frames,) per condition
    p = detector.predict_scores({c: scores[c] for c in cfg.factors}).to_json()
    from .predictions import summarise

    rec = summarise(p, truth)
    nom_rate = float(np.mean(scores["nominal"] > tau))
    rec.update(tau=tau, tau_step2=pred.get("tau"), k=k, n_nom=pred["n_nom"], r_nom=pred["r_nom"],
               n_frames={c: len(seeds[c]) for c in conditions},
               nominal_real={"anomaly_rate": nom_rate, "predicted_success": 1 - nom_rate,
                             "true_success": truth["nominal"]["success_rate"]})
    rec["seed_overlap_with_s_nom"] = _seed_overlap(cfg.nominal, seeds)
    rec["diagnostics"] = diagnostics(cfg, embeddings, real, scores, detector, rec)
    return save_step(path, inputs, rec)


def _seed_overlap(nominal_dir: Path, seeds: dict[str, list[int]]) -> int:
    """How many truth seeds are also scenes of S_nom (their nominal first frames are then in S_nom)."""
    import json

    nom = set()
    with open(Path(nominal_dir) / "observations.jsonl") as fh:
        for line in fh:
            s = (json.loads(line).get("metadata") or {}).get("seed")
            if isinstance(s, int):
                nom.add(s)
    return len(nom & set(seeds["nominal"]))


def _emb_path(cfg: ExperimentConfig, policy: str, condition: str) -> Path:
    d = cfg.work / "real_embeddings" / policy
    d.mkdir(parents=True, exist_ok=True)
    return d / f"{condition}.npy"


def real_embeddings(cfg: ExperimentConfig, policy: str) -> dict[str, np.ndarray]:
    out = {}
    for c in ("nominal", *cfg.factors):
        p = _emb_path(cfg, policy, c)
        if p.is_file():
            out[c] = np.load(p)
    return out


def diagnostics(cfg: ExperimentConfig, edited: dict[str, np.ndarray], real: dict[str, np.ndarray],
                real_scores: dict[str, np.ndarray], detector: Any, rec_real: dict[str, Any]) -> dict[str, Any]:
    """Edit realism and the anomaly gap, per factor and averaged (see the module docstring).

    ``detector`` is the step-2 Detector (fitted on S_nom, conformalized on S_val) that flagged the
    real frames."""
    val_scores, tau = detector.val_scores_, detector.tau_
    kk = min(5, detector.k)
    per: dict[str, Any] = {}
    for f in cfg.factors:
        R = real.get(f)
        E = edited.get(f)
        row: dict[str, Any] = {"n_edited": 0 if E is None else int(len(E)), "n_real": int(len(R))}
        d_nr = _knn_mean(R, edited["val"], kk)
        d_rr = _knn_mean(R, R, kk, leave_one_out=True)
        d_er = _knn_mean(R, E, kk) if E is not None else None
        row.update(edited_to_real=d_er, nominal_to_real=d_nr, real_to_real=d_rr,
                   realism_ratio=None if d_er is None or not d_nr else d_er / d_nr,
                   floor_ratio=None if d_rr is None or not d_nr else d_rr / d_nr)
        e_scores = detector.score_samples(E) if E is not None else np.zeros(0)
        row.update(mean_score_edited=float(e_scores.mean()) if len(e_scores) else None,
                   mean_score_real=float(real_scores[f].mean()), mean_score_val=float(val_scores.mean()),
                   anomaly_rate_edited=float(np.mean(e_scores > tau)) if len(e_scores) else None,
                   anomaly_rate_real=float(np.mean(real_scores[f] > tau)))
        row["anomaly_gap"] = (None if row["anomaly_rate_edited"] is None
                              else row["anomaly_rate_edited"] - row["anomaly_rate_real"])
        t = rec_real["factors"][f]["true_success"]
        row["detector_error"] = abs((1 - row["anomaly_rate_real"]) - t)  # anomaly-to-failure gap (5.3)
        row["edit_error"] = None if row["anomaly_rate_edited"] is None else abs((1 - row["anomaly_rate_edited"]) - t)
        per[f] = row

    def mean(key: str) -> float | None:
        v = [r[key] for r in per.values() if r.get(key) is not None]
        return float(np.mean(v)) if v else None

    return {"k_realism": kk, "factors": per,
            "mean": {key: mean(key) for key in ("realism_ratio", "floor_ratio", "anomaly_gap", "detector_error",
                                                "edit_error", "edited_to_real", "nominal_to_real", "real_to_real")},
            "mean_abs_anomaly_gap": (float(np.mean([abs(r["anomaly_gap"]) for r in per.values()
                                                    if r["anomaly_gap"] is not None]))
                                     if any(r["anomaly_gap"] is not None for r in per.values()) else None)}

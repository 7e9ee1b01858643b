"""Step 5 (appendix D): Spearman rho and mean error over k x |S_nom|, and the other remedies.

The grid repeats the whole prediction (tau included) for every (k, |S_nom|) from the embeddings
stored in step 2; cells beyond the data (|S_nom| larger than the nominal set, k > |S_nom|) are
reported as skipped. The same grid is run on the real first frames of step 4 (when present), and,
at each policy's default detector, the other scores (Euclidean kNN, Mahalanobis) and the plain
empirical quantile instead of the conformal one: the remedies the paper names.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from roboart.core.conformal import THRESHOLDS

from .config import ExperimentConfig, PolicySpec
from .results import load_step, save_step
from .truth import evaluation_truth


def _digest(embeddings: dict[str, np.ndarray]) -> dict[str, list]:
    return {n: [int(X.shape[0]), int(X.shape[1]), float(np.asarray(X, np.float64).sum())]
            for n, X in sorted(embeddings.items())}


def ablation_step(cfg: ExperimentConfig, spec: PolicySpec, truth: dict[str, Any], pred: dict[str, Any],
                  edited: dict[str, np.ndarray], real: dict[str, np.ndarray]) -> dict[str, Any]:
    from roboart.core.evaluate import ablation_grid, format_ablation

    inputs = {"step": "ablation", "ablation": cfg.to_json()["ablation"], "threshold": cfg.predict.threshold,
              "seed": cfg.predict.seed, "r_nom": pred["r_nom"], "k": pred["k"], "n_nom": pred["n_nom"],
              "truth": evaluation_truth(truth), "edited": _digest(edited), "real": _digest(real)}
    path = cfg.out / "ablation" / f"{spec.name}.json"
    hit = load_step(path, inputs)
    if hit is not None:
        return hit
    et = evaluation_truth(truth)
    r_nom = float(pred["r_nom"])
    ks, n_noms = list(cfg.ablation.ks), list(cfg.ablation.n_noms)
    available = int(len(edited["nominal"]))
    if available < max(n_noms) and available not in n_noms:
        n_noms = sorted(n_noms + [available])  # "as far as the data allows": the whole set is a row too
    out: dict[str, Any] = {"ks": ks, "n_noms": n_noms, "n_nominal_set": int(len(edited["nominal"]))}

    def grid(factor_emb: dict[str, np.ndarray], **kw: Any) -> list[dict]:
        if len(factor_emb) < 2:
            return []
        return ablation_grid(edited["nominal"], edited["val"], factor_emb, et, kw.pop("ks", ks),
                             kw.pop("n_noms", n_noms), r_nom, seed=cfg.predict.seed,
                             threshold=kw.pop("threshold", cfg.predict.threshold), quiet=True, **kw)

    fe = {f: edited[f] for f in cfg.factors if f in edited}
    fr = {f: real[f] for f in cfg.factors if f in real}
    out["edited"] = grid(fe)
    out["edited_table"] = format_ablation(out["edited"]) if out["edited"] else ""
    out["real"] = grid(fr)
    out["real_table"] = format_ablation(out["real"]) if out["real"] else ""
    # remedies at the default detector: other scores, the empirical quantile
    variants = []
    n_nom = [int(pred["n_nom"])]
    # calibration: the measured R_nom, and appendix E's higher estimate 0.8 (used there for pi_dfn)
    r_noms = [r_nom] + ([0.8] if abs(r_nom - 0.8) > 1e-9 else [])
    for score in cfg.ablation.scores:
        for threshold in THRESHOLDS:
            for rn in r_noms:
                if rn != r_nom and (score != cfg.predict.score or threshold != cfg.predict.threshold):
                    continue  # the R_nom variant only at the default score and threshold
                for source, emb in (("edited", fe), ("real", fr)):
                    if len(emb) < 2:
                        continue
                    rows = ablation_grid(edited["nominal"], edited["val"], emb, et, [int(pred["k"])], n_nom, rn,
                                         seed=cfg.predict.seed, score=score, threshold=threshold, quiet=True)
                    r = rows[0]
                    variants.append({"score": score, "threshold": threshold, "r_nom": rn, "source": source,
                                     "k": r["k"], "n_nom": r["n_nom"], "spearman": r.get("spearman"),
                                     "mean_abs_error": r.get("mean_abs_error"), "skipped": r.get("skipped")})
    out["variants"] = variants
    out["best_edited"] = best(out["edited"])
    out["best_real"] = best(out["real"])
    return save_step(path, inputs, out)


def best(rows: list[dict]) -> dict[str, Any] | None:
    """The cell with the lowest mean error (ties: higher rho)."""
    ok = [r for r in rows if "skipped" not in r and r.get("mean_abs_error") is not None]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["mean_abs_error"], -(r.get("spearman") or -2)))

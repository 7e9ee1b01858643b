"""Why the Mahalanobis score ranks well but predicts badly (issue #17): where edits and real frames
move in the policy's embedding space, measured against the principal subspace of S_nom.

    python -m roboart.sim.experiment.mahalanobis_check --set NAME=OUT:WORK [--set ...] \\
        [--policies hybrid,diffusion] [--ranks 4,8,16,32] --out FILE

For each set (an experiment's ``--out`` and ``--work``: truth, predictions and the run store's
embeddings; real first frames from ``WORK/real_embeddings/<policy>/`` where the ``real`` step ran)
and policy:

1. **Spectrum**: the eigenvalues ``lambda_j`` of S_nom's covariance (``Xc = U L V^T``, ``lambda =
   L^2 / N``); the share of variance in the first r directions; the Ledoit-Wolf shrinkage the
   product's Mahalanobis score applies (its whitening is used below).
2. **Where each factor moves**: the squared whitened distance to the mean of S_nom split into its
   principal part (the first ``r`` directions, ``sum_{j<=r} (v_j . (z - m))^2 / lambda_j``) and its
   residual (the rest), as the median over the factor's edits (and real frames) divided by the
   median over S_val. A ratio near 1: the factor looks nominal in that part.
3. **Scores built from those parts**, each thresholded by split conformal on S_val at R_nom
   (eq. 4) and compared with the truth by Spearman rho and mean absolute error, on edits and on
   real frames: ``mahalanobis`` (the product's scorer: Ledoit-Wolf shrinkage, all directions),
   ``principal-r`` (Mahalanobis in the first r directions only: the low-rank subspace),
   ``residual-r`` (the unwhitened distance outside them: PCA reconstruction error) and
   ``knn-cosine`` (the default detector, the experiment's k and |S_nom|).

This is a diagnosis, not a selection: no setting is chosen from it (PROTOCOL.md's round 2 says
what was run where).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from roboart.core.evaluate import agreement

from .protocol import DEFAULTS, load_set, predicted
from .results import command_line, write_json

RANKS = (4, 8, 16, 32)


def _real(work: Path, policy: str, factors: list[str]) -> dict[str, np.ndarray]:
    d = work / "real_embeddings" / policy
    return {f: np.load(d / f"{f}.npy") for f in factors if (d / f"{f}.npy").is_file()}


class Spectrum:
    """The principal directions of S_nom and the whitened parts of a query's distance to its mean,
    whitened as the product's Mahalanobis score is (``core/mahalanobis.py``: Ledoit-Wolf shrunk
    covariance ``(1 - s) S + s mu I``): ``principal(Z, r) + residual_whitened(Z, r)`` is that score.
    When D > N the directions outside S_nom's span have variance ``s mu`` only; they belong to the
    residual."""

    def __init__(self, nominal: np.ndarray, shrinkage: float | None = None) -> None:
        from sklearn.covariance import ledoit_wolf_shrinkage

        X = np.asarray(nominal, np.float64)                       # (N, D)
        self.mean_ = X.mean(0)                                    # (D,)
        _, L, Vt = np.linalg.svd(X - self.mean_, full_matrices=False)
        lam = L ** 2 / len(X)                                     # (min(N, D),) sample-covariance eigenvalues
        self.shrinkage_ = float(ledoit_wolf_shrinkage(X) if shrinkage is None else shrinkage)
        self.mu_ = float(lam.sum() / X.shape[1])                  # trace(S) / D
        self.components_ = Vt                                     # (min(N, D), D)
        self.raw_lambdas_ = lam
        self.lambdas_ = (1.0 - self.shrinkage_) * lam + self.shrinkage_ * self.mu_
        self.floor_ = self.shrinkage_ * self.mu_                  # the variance off the span

    def explained(self, r: int) -> float:
        return float(self.raw_lambdas_[:r].sum() / self.raw_lambdas_.sum())

    def project(self, Z: np.ndarray) -> np.ndarray:
        return (np.asarray(Z, np.float64) - self.mean_) @ self.components_.T  # (n, min(N, D))

    def principal(self, Z: np.ndarray, r: int) -> np.ndarray:
        P = self.project(Z)
        return (P[:, :r] ** 2 / self.lambdas_[:r]).sum(1)

    def residual_whitened(self, Z: np.ndarray, r: int) -> np.ndarray:
        Zc = np.asarray(Z, np.float64) - self.mean_
        P = Zc @ self.components_.T
        off_span = np.maximum((Zc ** 2).sum(1) - (P ** 2).sum(1), 0.0)
        return (P[:, r:] ** 2 / self.lambdas_[r:]).sum(1) + (off_span / self.floor_ if self.floor_ > 0 else 0.0)

    def residual(self, Z: np.ndarray, r: int) -> np.ndarray:
        """Unwhitened squared distance outside the first r directions (PCA reconstruction error)."""
        Zc = np.asarray(Z, np.float64) - self.mean_
        P = Zc @ self.components_[:r].T
        return np.maximum((Zc ** 2).sum(1) - (P ** 2).sum(1), 0.0)


def _agreement(p: list[float], t: list[float]) -> dict[str, Any]:
    a = agreement(p, t)
    rnd = lambda x: None if x is None else round(float(x), 3)  # noqa: E731
    return {"spearman": rnd(a["spearman"]), "mean_abs_error": rnd(a["mean_abs_error"]),
            "predicted": [round(float(x), 3) for x in p]}


def analyse(s: dict[str, Any], real: dict[str, np.ndarray], policy: str, ranks: tuple[int, ...]) -> dict[str, Any]:
    from roboart.core.detector import Detector

    nominal, val = s["emb"]["nominal"], s["emb"]["val"]
    sp = Spectrum(nominal)
    names = [f for f in s["factors"] if f in s["emb"]]
    truth = [float(s["truth"]["factors"][f]["success_rate"]) for f in names]
    r_mid = ranks[len(ranks) // 2 - 1] if len(ranks) > 1 else ranks[0]
    vp, vr = np.median(sp.principal(val, r_mid)), np.median(sp.residual_whitened(val, r_mid))
    moves = {}
    for f in names:
        row = {"true": truth[names.index(f)]}
        for src, Z in (("edits", s["emb"][f]), ("real", real.get(f))):
            if Z is not None:
                row[src] = {"principal_ratio": round(float(np.median(sp.principal(Z, r_mid)) / vp), 2),
                            "residual_ratio": round(float(np.median(sp.residual_whitened(Z, r_mid)) / vr), 2)}
        moves[f] = row
    k, n_nom = DEFAULTS.get(policy, DEFAULTS["hybrid"])[1:]
    sub = n_nom if n_nom < len(nominal) else None
    knn = Detector(score="knn-cosine", k=min(k, len(nominal)), n_nom=sub).fit(nominal)
    maha = Detector(score="mahalanobis", n_nom=sub).fit(nominal)
    scores = {"knn-cosine": knn.score_samples, "mahalanobis": maha.score_samples}
    for r in ranks:
        scores[f"principal-{r}"] = lambda Z, r=r: sp.principal(Z, r)
        scores[f"residual-{r}"] = lambda Z, r=r: sp.residual(Z, r)
    variants = {}
    for name, fn in scores.items():
        val_s = fn(val)
        row = {"edits": _agreement([predicted(val_s, fn(s["emb"][f]), s["r_nom"], "binary") for f in names], truth)}
        have = [f for f in names if f in real]
        if have:
            row["real"] = _agreement([predicted(val_s, fn(real[f]), s["r_nom"], "binary") for f in have],
                                     [truth[names.index(f)] for f in have])
            row["real"]["factors"] = have
        variants[name] = row
    return {"dim": int(nominal.shape[1]), "n_nom": int(nominal.shape[0]), "n_val": int(val.shape[0]),
            "r_nom": s["r_nom"], "shrinkage": round(sp.shrinkage_, 4), "explained": {str(r): round(sp.explained(r), 3) for r in ranks},
            "ratio_rank": r_mid, "factors": names, "true": truth, "moves": moves, "variants": variants}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roboart.sim.experiment.mahalanobis_check",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--set", action="append", required=True, metavar="NAME=OUT:WORK")
    ap.add_argument("--policies", default="hybrid,diffusion")
    ap.add_argument("--ranks", default=",".join(map(str, RANKS)))
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    try:
        ranks = tuple(int(x) for x in a.ranks.split(","))
        sets = {}
        for text in a.set:
            name, _, pair = text.partition("=")
            out, _, work = pair.partition(":")
            if not (name and out and work):
                raise ValueError(f"--set expects NAME=OUT:WORK, got {text!r}")
            sets[name] = (Path(out), Path(work))
        result: dict[str, Any] = {"command": command_line("roboart.sim.experiment.mahalanobis_check", argv),
                                  "sets": {}}
        for name, (out, work) in sets.items():
            result["sets"][name] = {}
            for pol in a.policies.split(","):
                s = load_set(out, work, pol)
                result["sets"][name][pol] = analyse(s, _real(work, pol, s["factors"]), pol, ranks)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_json(a.out, result)
    for name, pols in result["sets"].items():
        for pol, r in pols.items():
            for v, row in r["variants"].items():
                e, re_ = row["edits"], row.get("real")
                real = f"; real rho {re_['spearman']} error {re_['mean_abs_error']}" if re_ else ""
                print(f"{name} {pol} {v}: edits rho {e['spearman']} error {e['mean_abs_error']}{real}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

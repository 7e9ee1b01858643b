"""The selection protocol of ``sample_data/experiment/PROTOCOL.md``: choose on the development set,
report the test set once per chosen setting, every number with a bootstrap interval.

    python -m roboart.sim.experiment.protocol --dev DEV_OUT:DEV_WORK --test TEST_OUT:TEST_WORK \
        --out sample_data/experiment/protocol.json

``DEV_OUT`` / ``TEST_OUT`` are ``roboart experiment --out`` folders (their ``truth/<policy>.json``
and ``predictions.json``), ``*_WORK`` their ``--work`` folders (the run store with the embeddings
of the nominal, validation and kept edited observations). For every policy and every setting of
the grid (aggregation x k x |S_nom|) it scores both sets from the stored embeddings, picks the
setting by the rule fixed in the protocol on the development set only, and writes all rows with
their 95% bootstrap intervals (episodes and edits resampled per factor).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .results import command_line, write_json

AGGREGATIONS = ("binary", "graded")
KS = (5, 10)
N_NOMS = (500, 1000)
TIE = 0.02  # rho within this of the best is a tie (then the lower error, then the default)
DEFAULTS = {"hybrid": ("binary", 5, 1000), "diffusion": ("binary", 10, 500)}


def _spearman(p: np.ndarray, t: np.ndarray) -> float | None:
    from roboart.core.evaluate import spearman
    return spearman(p, t)


def load_set(out: Path, work: Path, policy: str) -> dict[str, Any]:
    """Embeddings and truth of one experiment folder for ``policy``."""
    from roboart.core.runstore import RunStore

    truth = json.loads((out / "truth" / f"{policy}.json").read_text())["result"]
    pred = json.loads((out / "predictions.json").read_text())["result"]
    factors = [f for f in truth["factors"]]
    store = RunStore.open(work / "store")
    try:
        emb = {}
        for name in ("nominal", "val", *factors):
            try:
                _, X = store.embeddings(policy, name)
            except Exception:  # noqa: BLE001 - every edit of the factor discarded
                continue
            emb[name] = np.asarray(X, np.float32)
    finally:
        store.close()
    r_nom = float(pred["policies"][policy]["r_nom"])
    return {"truth": truth, "emb": emb, "r_nom": r_nom, "factors": factors}


def factor_scores(s: dict[str, Any], k: int, n_nom: int, seed: int = 0,
                  columns: slice | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(val scores, factor -> scores) of the kNN cosine detector with (k, |S_nom|), on the
    embedding's ``columns`` (default all of them)."""
    from roboart.core.detector import Detector

    cols = columns or slice(None)
    nominal = s["emb"]["nominal"][:, cols]
    n = min(int(n_nom), len(nominal))
    det = Detector(score="knn-cosine", k=min(k, n), n_nom=n if n < len(nominal) else None, seed=seed).fit(nominal)
    val = det.score_samples(s["emb"]["val"][:, cols])
    return val, {f: det.score_samples(s["emb"][f][:, cols]) for f in s["factors"] if f in s["emb"]}


def token_groups(policy_dir: Path) -> dict[str, slice]:
    """Round 2's candidate embeddings: the columns of each token group of the checkpoint's
    embedding (``PolicyNetConfig.token_groups``; empty for a pooled, hybrid embedding)."""
    from roboart.sim.policies.config import PolicyNetConfig

    cfg = json.loads((policy_dir / "config.json").read_text())["config"]
    return PolicyNetConfig.from_json(cfg, where=f"{policy_dir / 'config.json'}: field 'config'").token_groups()


def predicted(val: np.ndarray, scores: np.ndarray, r_nom: float, aggregation: str) -> float:
    from roboart.core.conformal import conformal_pvalues, conformal_threshold, graded_success

    if aggregation == "binary":
        tau = conformal_threshold(val, r_nom)
        return float(1.0 - np.mean(scores > tau))
    return float(np.mean(graded_success(conformal_pvalues(val, scores), r_nom)))


def evaluate_setting(s: dict[str, Any], aggregation: str, k: int, n_nom: int, n_boot: int = 1000,
                     seed: int = 0, columns: slice | None = None) -> dict[str, Any]:
    """rho and mean abs error with 95% bootstrap intervals (episodes and edits resampled)."""
    val, fs = factor_scores(s, k, n_nom, columns=columns)
    names = [f for f in s["factors"] if f in fs]
    truth = s["truth"]["factors"]
    t = np.array([truth[f]["success_rate"] for f in names])
    n_t = np.array([truth[f]["trials"] for f in names])
    p = np.array([predicted(val, fs[f], s["r_nom"], aggregation) for f in names])
    rho = _spearman(p, t)
    rho = None if rho is None or not math.isfinite(rho) else rho
    mae = float(np.mean(np.abs(p - t)))
    rng = np.random.default_rng(seed)
    rhos, maes = [], []
    for _ in range(n_boot):
        tb = rng.binomial(n_t, t) / n_t  # episodes resampled per factor
        pb = np.array([predicted(val, rng.choice(fs[f], size=len(fs[f]), replace=True), s["r_nom"], aggregation)
                       for f in names])  # edits resampled per factor
        r = _spearman(pb, tb)
        if r is not None and math.isfinite(r):
            rhos.append(r)
        maes.append(float(np.mean(np.abs(pb - tb))))
    ci = lambda xs: [round(float(np.percentile(xs, 2.5)), 3), round(float(np.percentile(xs, 97.5)), 3)] if xs else None
    return {"aggregation": aggregation, "k": k, "n_nom": n_nom, "spearman": None if rho is None else round(rho, 3),
            "spearman_ci": ci(rhos), "mean_abs_error": round(mae, 3), "mean_abs_error_ci": ci(maes),
            "per_factor": {f: {"predicted": round(float(pi), 3), "true": round(float(ti), 3)}
                           for f, pi, ti in zip(names, p, t)}}


def choose(rows: list[dict[str, Any]], default: Any, key=lambda r: (r["aggregation"], r["k"], r["n_nom"])) -> dict[str, Any]:
    """The protocol's rule on development rows: best rho; within TIE the lower error, then the
    default (the row whose ``key`` is ``default``)."""
    def rho(r: dict[str, Any]) -> float:  # an undefined rho (constant predictions) ranks last
        v = r["spearman"]
        return float(v) if v is not None and math.isfinite(v) else -1.0

    best_rho = max(rho(r) for r in rows)
    tied = [r for r in rows if rho(r) >= best_rho - TIE]
    low = min(r["mean_abs_error"] for r in tied)
    close = [r for r in tied if r["mean_abs_error"] <= low + 1e-9]
    for r in close:
        if key(r) == default:
            return r
    return close[0]


def evidence_of_difference(best: dict[str, Any], default: dict[str, Any]) -> bool:
    """The protocol's last clause: the development-set best replaces the default only when its rho
    beats the default's by at least the half-width of its own bootstrap interval."""
    if best is default or best["spearman"] is None or best["spearman_ci"] is None:
        return False
    half = (best["spearman_ci"][1] - best["spearman_ci"][0]) / 2.0
    return best["spearman"] - (default["spearman"] if default["spearman"] is not None else -1.0) >= half


def run(dev: tuple[Path, Path], test: tuple[Path, Path], policies: list[str], n_boot: int) -> dict[str, Any]:
    out: dict[str, Any] = {"grid": {"aggregation": list(AGGREGATIONS), "k": list(KS), "n_nom": list(N_NOMS)},
                           "n_boot": n_boot, "policies": {}}
    for pol in policies:
        d, t = load_set(*dev, pol), load_set(*test, pol)
        dev_rows = [evaluate_setting(d, a, k, n, n_boot) for a in AGGREGATIONS for k in KS for n in N_NOMS]
        default = DEFAULTS.get(pol, DEFAULTS["hybrid"])
        best = choose(dev_rows, default)
        best_setting = (best["aggregation"], best["k"], best["n_nom"])
        base = next(r for r in dev_rows if (r["aggregation"], r["k"], r["n_nom"]) == default)
        evidence = evidence_of_difference(best, base)
        setting = best_setting if evidence else default
        test_rows = [evaluate_setting(t, *s, n_boot) for s in dict.fromkeys([default, best_setting])]
        out["policies"][pol] = {"r_nom": {"dev": d["r_nom"], "test": t["r_nom"]}, "default": list(default),
                                "best_on_dev": list(best_setting), "evidence_of_difference": evidence,
                                "chosen": list(setting), "dev": dev_rows, "test": test_rows}
    return out


def run_tokens(dev: tuple[Path, Path], test: tuple[Path, Path], policies: dict[str, Path], n_boot: int) -> dict[str, Any]:
    """Round 2 (PROTOCOL.md): the token group of a flattened-token embedding, chosen on the
    development set by round 1's rule at the policy's default (aggregation, k, |S_nom|); the test
    set reported for the default ("all") and the development-best group."""
    out: dict[str, Any] = {"n_boot": n_boot, "policies": {}}
    for pol, ckpt in policies.items():
        groups = token_groups(ckpt)
        if not groups:
            out["policies"][pol] = {"skipped": "a pooled embedding has no token groups"}
            continue
        d, t = load_set(*dev, pol), load_set(*test, pol)
        agg, k, n_nom = DEFAULTS.get(pol, DEFAULTS["hybrid"])
        dev_rows = [{**evaluate_setting(d, agg, k, n_nom, n_boot, columns=sl), "tokens": g,
                     "columns": [sl.start, sl.stop]} for g, sl in groups.items()]
        default = next(r for r in dev_rows if r["tokens"] == "all")
        best = choose(dev_rows, "all", key=lambda r: r["tokens"])
        evidence = evidence_of_difference(best, default)
        chosen = best if evidence else default
        test_rows = [{**evaluate_setting(t, agg, k, n_nom, n_boot, columns=groups[g]), "tokens": g}
                     for g in dict.fromkeys(["all", best["tokens"]])]
        out["policies"][pol] = {"setting": [agg, k, n_nom], "default": "all", "best_on_dev": best["tokens"],
                                "evidence_of_difference": evidence, "chosen": chosen["tokens"],
                                "dev": dev_rows, "test": test_rows}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dev", required=True, metavar="OUT:WORK")
    ap.add_argument("--test", required=True, metavar="OUT:WORK")
    ap.add_argument("--policies", default="hybrid,diffusion")
    ap.add_argument("--n-boot", type=int, default=1000)
    ap.add_argument("--tokens", action="store_true",
                    help="round 2: choose the token group of flattened-token embeddings instead of the round-1 grid")
    ap.add_argument("--policy-dir", default="sample_data/policies",
                    help="where the checkpoints are (their config.json gives the token layout; with --tokens)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    pair = lambda s: tuple(Path(x) for x in s.split(":", 1))
    if a.tokens:
        result = run_tokens(pair(a.dev), pair(a.test), {p: Path(a.policy_dir) / p for p in a.policies.split(",")},
                            a.n_boot)
    else:
        result = run(pair(a.dev), pair(a.test), a.policies.split(","), a.n_boot)
    result["command"] = command_line("roboart.sim.experiment.protocol", argv)
    write_json(a.out, result)
    (_print_tokens if a.tokens else _print_grid)(result)
    return 0


def _line(row: dict[str, Any]) -> str:
    return f"rho {row['spearman']} {row['spearman_ci']}, error {row['mean_abs_error']} {row['mean_abs_error_ci']}"


def _print_grid(result: dict[str, Any]) -> None:
    for pol, r in result["policies"].items():
        print(f"{pol}: default {r['default']}, best on the development set {r['best_on_dev']}, evidence of a "
              f"difference: {r['evidence_of_difference']} -> chosen {r['chosen']}")
        for row in r["test"]:
            print(f"  test {row['aggregation']} k={row['k']} n_nom={row['n_nom']}: {_line(row)}")


def _print_tokens(result: dict[str, Any]) -> None:
    for pol, r in result["policies"].items():
        if "skipped" in r:
            print(f"{pol}: skipped ({r['skipped']})")
            continue
        print(f"{pol}: best token group on the development set {r['best_on_dev']!r}, evidence of a difference: "
              f"{r['evidence_of_difference']} -> chosen {r['chosen']!r}")
        for which in ("dev", "test"):
            for row in r[which]:
                print(f"  {which} {row['tokens']}: {_line(row)}")


if __name__ == "__main__":
    raise SystemExit(main())

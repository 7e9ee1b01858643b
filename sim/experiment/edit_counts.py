"""How many edits per factor the intervals need (issue #17): the bootstrap interval of rho and of the
mean absolute error when each factor keeps m edits, and how much of it is the edits' and how much
the truth episodes'.

    python -m roboart.sim.experiment.edit_counts --set OUT:WORK [--policies hybrid,diffusion] \\
        [--counts 10,25,50,100] [--n-boot 1000] --out FILE

For each policy, at the default detector of ``protocol.py`` (binary count, conformal tau at R_nom):
for each m, ``n_boot`` resamples draw m of each factor's kept edits with replacement (the
variability of a run that made m edits) and, separately and together, the factor's truth episodes
(Binomial(n, p_hat) / n, the resample of its 0/1 outcomes). Three 95% percentile intervals per m:
``edits`` (truth fixed), ``episodes`` (edits fixed at the full set) and ``both``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .protocol import DEFAULTS, factor_scores, load_set, predicted
from .results import command_line, write_json

COUNTS = (10, 25, 50, 100)


def _ci(xs: list[float]) -> list[float] | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return [round(float(np.percentile(xs, 2.5)), 3), round(float(np.percentile(xs, 97.5)), 3)] if xs else None


def intervals(s: dict[str, Any], policy: str, counts: tuple[int, ...], n_boot: int, seed: int = 0) -> dict[str, Any]:
    from roboart.core.evaluate import spearman

    aggregation, k, n_nom = DEFAULTS.get(policy, DEFAULTS["hybrid"])
    val, fs = factor_scores(s, k, n_nom)
    names = [f for f in s["factors"] if f in fs]
    t = np.array([s["truth"]["factors"][f]["success_rate"] for f in names])        # (F,)
    n_t = np.array([s["truth"]["factors"][f]["trials"] for f in names])             # (F,)
    full = np.array([predicted(val, fs[f], s["r_nom"], aggregation) for f in names])  # (F,)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"setting": [aggregation, k, n_nom], "n_kept": {f: int(len(fs[f])) for f in names},
                           "rows": []}
    for m in counts:
        res: dict[str, dict[str, list[float]]] = {w: {"rho": [], "mae": []} for w in ("edits", "episodes", "both")}
        for _ in range(n_boot):
            pb = np.array([predicted(val, rng.choice(fs[f], size=m, replace=True), s["r_nom"], aggregation)
                           for f in names])
            tb = rng.binomial(n_t, t) / n_t
            for which, (p, tt) in (("edits", (pb, t)), ("episodes", (full, tb)), ("both", (pb, tb))):
                res[which]["rho"].append(spearman(p, tt))
                res[which]["mae"].append(float(np.mean(np.abs(p - tt))))
        row: dict[str, Any] = {"edits_per_factor": m}
        for which, v in res.items():
            rho_ci, mae_ci = _ci(v["rho"]), _ci(v["mae"])
            row[which] = {"spearman_ci": rho_ci, "mean_abs_error_ci": mae_ci,
                          "spearman_width": None if rho_ci is None else round(rho_ci[1] - rho_ci[0], 3),
                          "mean_abs_error_width": None if mae_ci is None else round(mae_ci[1] - mae_ci[0], 3)}
        out["rows"].append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roboart.sim.experiment.edit_counts", description=__doc__.split("\n")[0])
    ap.add_argument("--set", required=True, metavar="OUT:WORK")
    ap.add_argument("--policies", default="hybrid,diffusion")
    ap.add_argument("--counts", default=",".join(map(str, COUNTS)))
    ap.add_argument("--n-boot", type=int, default=1000)
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    try:
        out_dir, _, work = a.set.partition(":")
        if not (out_dir and work):
            raise ValueError(f"--set expects OUT:WORK, got {a.set!r}")
        counts = tuple(int(x) for x in a.counts.split(","))
        if any(c < 1 for c in counts) or a.n_boot < 1:
            raise ValueError("--counts and --n-boot must be positive")
        result: dict[str, Any] = {"command": command_line("roboart.sim.experiment.edit_counts", argv),
                                  "n_boot": a.n_boot, "policies": {}}
        for pol in a.policies.split(","):
            result["policies"][pol] = intervals(load_set(Path(out_dir), Path(work), pol), pol, counts, a.n_boot)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_json(a.out, result)
    for pol, r in result["policies"].items():
        for row in r["rows"]:
            w = {k: (row[k]["spearman_width"], row[k]["mean_abs_error_width"]) for k in ("edits", "episodes", "both")}
            print(f"{pol} m={row['edits_per_factor']}: interval widths (rho, error) edits {w['edits']}, "
                  f"episodes {w['episodes']}, both {w['both']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Targeted data from a search (issue #17): demonstrations under the failures ``roboart search``
discovered, co-fine-tuning as step 6 does, re-measured under the targeted factors, untargeted
factors and nominal.

    python -m roboart.sim.experiment.search_targeted CHECK_DIR --policy CKPT --work W --out OUT.json \\
        [--demos 40] [--seed 800000] [--untargeted NAME=TRUTH.json ...] [--nominal TRUTH.json] \\
        [--steps 6000] [--lr 3e-5] [--warmup 150] [--mix 0.2] [--workers 2] [--threads 2]

1. **Targets**: every factor of the search arm of ``CHECK_DIR/proposals.json``
   (``search_check select``: the search's proposals predicted below R_nom / 2, best-ranked first;
   chosen from predictions alone, before any rollout) — all of them, not only the worst three.
2. **Demonstrations**: ``--demos`` scripted demonstrations under each target, realised by
   ``CHECK_DIR/factors.toml``; seeds ``--seed + 1000 i`` for the i-th target (disjoint from the
   training seeds 0.., the truth seeds 200000.. and step 6's 700000..).
3. **Co-fine-tuning**: step 6's recipe (:func:`targeted.cofinetune`: each batch 80% original
   training data, 20% new; 3e-5 after 150 warm-up steps; 6000 steps), from the checkpoint.
4. **Re-measured on the seeds of each "before"**: the targets on ``CHECK_DIR/rollouts`` (the
   search check's own rollouts of the original policy); nominal on the ``--nominal`` truth file
   (default: the policy's ``truth.json``); each ``--untargeted NAME=FILE`` group (an experiment's
   step-1 truth, e.g. the paper's twelve and the development set) on its own seeds. A factor that
   is also a target is left out of the untargeted groups.
5. **Summary** per kind: mean success before and after, their ratio, and bootstrap 95% intervals
   over episodes (each condition's episodes resampled with replacement, before and after
   independently: the unpaired interval, wider than a paired one would be).

Every stage resumes: collection skips finished episodes, training resumes from its checkpoint,
each rollout is cached under ``W/rollouts/``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from roboart.core.errors import RoboartError

from .config import ExperimentError, TargetedConfig, TruthConfig
from .results import file_digest, load_step, policy_digest, read_json, save_step
from .targeted import by_kind, collect_demos, cofinetune, condition_row, link_dataset, original_data_for, seed_range
from .truth import cached_rollout

SEED = 800_000  # demonstration seeds: disjoint from training (0..), truth (200000..) and step 6 (700000..)


def targets(check_dir: Path) -> list[dict[str, Any]]:
    """The search arm of a search check, each with its "before" rollout."""
    doc = read_json(check_dir / "proposals.json")
    rows = []
    for f in doc["factors"]:
        if f["arm"] != "search":
            continue
        path = check_dir / "rollouts" / f"{f['name']}.json"
        if not path.is_file():
            raise ExperimentError(f"{path}: no rollout of the original policy under the target {f['name']!r} "
                                  f"(run `search_check rollout` first)")
        rows.append({"name": f["name"], "describe": f.get("describe"), "predicted_success": f.get("predicted_success"),
                     "before": read_json(path)})
    if not rows:
        raise ExperimentError(f"{check_dir / 'proposals.json'}: the search arm is empty")
    return rows


def _truth_table(path: Path) -> dict[str, Any]:
    """``{"nominal": entry, "factors": {NAME: entry}}`` of a truth file: a policy's truth.json or an
    experiment's ``truth/<policy>.json`` step file."""
    doc = read_json(path)
    doc = doc.get("result", doc) if isinstance(doc, dict) else doc
    if not isinstance(doc, dict) or not isinstance(doc.get("factors"), dict):
        raise ExperimentError(f"{path}: not a truth file (no 'factors' table)")
    return doc


def bootstrap_means(rows: list[dict[str, Any]], n_boot: int, seed: int) -> dict[str, Any]:
    """95% intervals of the mean before, mean after and their difference over ``rows``, each
    condition's episodes resampled (k successes of n: Binomial(n, k / n), the exact distribution of
    a resample of its 0/1 outcomes)."""
    rng = np.random.default_rng(seed)

    def draws(rate_key: str, n_key: str) -> np.ndarray:
        cols = []
        for r in rows:
            n = max(int(r[n_key]), 1)
            cols.append(rng.binomial(n, float(r[rate_key]), size=n_boot) / n)
        return np.mean(cols, axis=0)  # (n_boot,)

    b, a = draws("before", "before_trials"), draws("after", "trials")
    q = lambda x: [float(np.quantile(x, 0.025)), float(np.quantile(x, 0.975))]  # noqa: E731
    return {"mean_before_ci": q(b), "mean_after_ci": q(a), "delta_ci": q(a - b), "n_boot": n_boot}


def run(check_dir: Path, policy: Path, work: Path, out: Path, t: TargetedConfig,
        untargeted: dict[str, Path], nominal: Path | None, workers: int, quiet: bool,
        n_boot: int = 2000, cell: Any = None) -> dict[str, Any]:
    """The steps of the module docstring; ``cell`` (a ``CellConfig``, default the cell's own) is the
    rollouts' cell, and must be the one the "before" results were measured in."""
    from roboart.sim.config import CellConfig

    cell = cell or CellConfig()
    tg = targets(check_dir)
    nominal = nominal or policy / "truth.json"
    groups = {name: _truth_table(p) for name, p in untargeted.items()}
    factors_file = check_dir / "factors.toml"
    tj = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(t).items() if not k.startswith("_")}
    inputs = {"step": "search_targeted", "policy": policy_digest(policy), "targets": [r["name"] for r in tg],
              "factors_file": file_digest(factors_file), "targeted": tj, "nominal": file_digest(nominal),
              "untargeted": {n: file_digest(p) for n, p in untargeted.items()}, "cell": cell.to_json()}
    hit = load_step(out, inputs)
    if hit is not None:
        return hit

    sources = [collect_demos(work / "demos" / r["name"], t.demos, r["name"], t.seed + 1000 * i, workers,
                             cell.resolution, quiet, factors_file=str(factors_file))
               for i, r in enumerate(tg)]
    demo_stats = {r["name"]: read_json(s / "collect.json") for r, s in zip(tg, sources)}
    new_data = link_dataset(sources, work / "demos" / "combined")
    orig, orig_src = original_data_for(policy, t.original_data, t.original_episodes, work / "original", workers,
                                       cell.resolution, quiet)
    ck = work / "finetuned"
    train_key = {k: inputs[k] for k in ("step", "policy", "targets", "factors_file", "targeted")}
    finetune = cofinetune(t, policy, orig, new_data, ck, {**train_key, "original": str(orig)}, quiet)

    def after(factor: str, entry: dict[str, Any], ff: Path | None) -> dict[str, Any]:
        seed, n = seed_range(entry, TruthConfig.seed, TruthConfig.episodes)  # the truth files' defaults
        return cached_rollout(ck, factor, seed, n, work / "rollouts" / f"{factor}.json", "fine-tuned", cell,
                              workers, quiet, factors_file=ff)

    conditions: dict[str, Any] = {}
    nom = _truth_table(nominal)["nominal"]
    conditions["nominal"] = condition_row("nominal", nom, after("nominal", nom, None))
    for r in tg:
        conditions[r["name"]] = condition_row("targeted", r["before"], after(r["name"], r["before"], factors_file))
    names = {r["name"] for r in tg}
    for g, table in groups.items():
        for f, entry in table["factors"].items():
            if f in names or f in conditions:
                continue
            conditions[f] = condition_row(f"untargeted:{g}", entry, after(f, entry, None))
    kinds = ["nominal", "targeted", *[f"untargeted:{g}" for g in groups]]
    summary = by_kind(conditions, kinds)
    for kind, s in summary.items():
        s.update(bootstrap_means([r for r in conditions.values() if r["kind"] == kind], n_boot, seed=0))
    result = {"policy": str(policy), "targets": tg, "by_kind": summary, "conditions": conditions, "demos": demo_stats,
              "demo_seeds": [t.seed, t.seed + 1000 * (len(tg) - 1) + t.demos - 1], "original_data": orig_src,
              "finetune": finetune, "nominal_truth": str(nominal),
              "untargeted": {n: str(p) for n, p in untargeted.items()}}
    return save_step(out, inputs, result)


def _group(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=TRUTH.json, got {text!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roboart.sim.experiment.search_targeted",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("check_dir", type=Path, help="a `search_check` directory (proposals.json, factors.toml, rollouts/)")
    ap.add_argument("--policy", type=Path, required=True, help="the checkpoint the search was run for")
    ap.add_argument("--work", type=Path, required=True, help="demonstrations, the fine-tuned checkpoint, rollouts")
    ap.add_argument("--out", type=Path, required=True, help="the result file (JSON)")
    ap.add_argument("--demos", type=int, default=40, help="demonstrations per target")
    ap.add_argument("--seed", type=int, default=SEED, help="first demonstration seed")
    ap.add_argument("--untargeted", type=_group, action="append", default=[], metavar="NAME=TRUTH.json",
                    help="a group of untargeted factors: a truth file whose factors are re-measured on its seeds")
    ap.add_argument("--nominal", type=Path, default=None, help="truth file for nominal (default: POLICY/truth.json)")
    ap.add_argument("--original-data", type=Path, default=None, help="the original training demonstrations")
    ap.add_argument("--steps", type=int, default=TargetedConfig.steps)
    ap.add_argument("--lr", type=float, default=TargetedConfig.lr)
    ap.add_argument("--warmup", type=int, default=TargetedConfig.warmup)
    ap.add_argument("--mix", type=float, default=TargetedConfig.mix)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=TargetedConfig.threads)
    ap.add_argument("--quiet", "-q", action="store_true")
    args = ap.parse_args(argv)
    try:
        t = TargetedConfig(demos=args.demos, seed=args.seed, steps=args.steps, lr=args.lr, warmup=args.warmup,
                           mix=args.mix, threads=args.threads, original_data=args.original_data)
        res = run(args.check_dir, args.policy, args.work, args.out, t, dict(args.untargeted), args.nominal,
                  args.workers, args.quiet)
    except (RoboartError, OSError, KeyError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for kind, s in res["by_kind"].items():
        lo, hi = s["mean_after_ci"]
        print(f"{kind}: {s['n_conditions']} conditions, {s['mean_before']:.2f} -> {s['mean_after']:.2f} "
              f"[{lo:.2f}, {hi:.2f}]", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

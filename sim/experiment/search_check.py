"""Measure a search in the cell: of the factors ``roboart search`` proposes as predicted failures,
which fraction truly fail, against the same number of random programs from the same space.

    python -m roboart.sim.experiment.search_check select RUN_DIR --out DIR [--max 8] [--seed 0]
    python -m roboart.sim.experiment.search_check rollout DIR --policy CKPT [--episodes 50] [--seed 200000] [--workers 2]
    python -m roboart.sim.experiment.search_check summarise DIR

``select`` reads ``RUN_DIR/search.json`` and takes the search's proposals (rounds >= 1) predicted
below R_nom / 2, best-ranked first, up to ``--max``; draws the same number of random programs from
the search's own :class:`~roboart.core.search.ProgramSpace` (its settings are in search.json;
``random_program``, seeded by ``--seed``, duplicates of a search program redrawn); keeps, in both
arms, only programs the cell can realise whose distractors fit on every rollout seed (the skipped
ones and why are listed); predicts the random ones through the pipeline of the search's own
configuration into ``DIR/random_run`` (a run store of their own; ``--random-run`` elsewhere), and writes ``DIR/proposals.json``
and the realisation file ``DIR/factors.toml`` (``sim/program_realise.py``).

``rollout`` runs each factor for ``--episodes`` seeds from ``--seed`` (the same seeds under every
factor), as ``roboart sim rollout --factors-file DIR/factors.toml``; each result is
``DIR/rollouts/<factor>.json`` (skipped when present: an interrupted run resumes).

``summarise`` writes ``DIR/results.json``: per arm the hit rate (the fraction of factors with true
success < R_nom / 2) with its Wilson 95% interval, the fraction predicted below R_nom / 2, and the
Spearman rho and mean absolute error of the predictions against the measured success rates.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from roboart.core.errors import RoboartError
from roboart.core.evaluate import agreement
from roboart.core.predict import wilson_interval
from roboart.core.programs import Program

from ..config import SimError
from ..program_realise import placement_failure, realisation_library, write_realisations


def _space(search: dict[str, Any]):
    from roboart.core.search import ProgramSpace

    return ProgramSpace.from_dict(dict(search.get("space") or {}), where="search.json 'space'")


def _realisable(name: str, program: Program, seeds: list[int]) -> str | None:
    """Why the cell cannot measure ``program`` on ``seeds`` (None: it can)."""
    try:
        lib = realisation_library({name: program}, source=f"factor {name!r}")
    except (SimError, RoboartError) as exc:
        return str(exc)
    return placement_failure(lib, name, seeds)


def select(run_dir: Path, out: Path, n_max: int, seed: int, seeds: list[int], quiet: bool = False,
           random_run: Path | None = None) -> dict[str, Any]:
    from roboart.core.config import RunConfig
    from roboart.core.factors import make_factor
    from roboart.core.run import Run
    from roboart.core.runstore import RunStore
    from roboart.core.search import key, read_search

    search = read_search(run_dir)
    r_nom = float(search["r_nom"])
    chosen, skipped = [], []
    for f in search["factors"]:
        if f["round"] < 1 or f["predicted_success"] is None or f["predicted_success"] >= r_nom / 2:
            continue
        if len(chosen) >= n_max:
            break
        prog = Program.from_json(f["program"])
        why = _realisable(f["name"], prog, seeds)
        if why:
            skipped.append({"arm": "search", "name": f["name"], "program": f["program"], "why": why})
            continue
        chosen.append({"arm": "search", "name": f["name"], "program": f["program"], "describe": f["describe"],
                       "round": f["round"], "parents": f["parents"], "predicted_success": f["predicted_success"],
                       "ci_low": f["ci_low"], "ci_high": f["ci_high"], "n_kept": f["n_kept"]})
    if not chosen:
        raise SimError(f"{run_dir}: the search proposed no realisable factor predicted below R_nom / 2 = {r_nom / 2:.3f}")
    space = _space(search)
    rng = np.random.default_rng(seed)
    taken = {key(Program.from_json(f["program"])) for f in search["factors"]}
    randoms, draws = [], 0
    while len(randoms) < len(chosen):
        draws += 1
        if draws > 50 * len(chosen):
            raise SimError(f"only {len(randoms)} of {len(chosen)} random programs were realisable in {draws - 1} draws")
        prog = space.random_program(rng)
        k = key(prog)
        if k in taken:
            continue
        taken.add(k)
        name = f"rand_{'_'.join(op.name for op in prog.ops)}_{hashlib.sha256(k.encode()).hexdigest()[:6]}"
        why = _realisable(name, prog, seeds)
        if why:
            skipped.append({"arm": "random", "name": name, "program": prog.to_json(), "why": why})
            continue
        randoms.append({"arm": "random", "name": name, "program": prog.to_json(), "describe": prog.describe(),
                        "draw": draws})
    # the random arm's predictions: the search's own configuration, a run store of their own
    store = RunStore.open(run_dir)
    try:
        config = RunConfig.from_json(store.config)
    finally:
        store.close()
    rstore = RunStore.open(random_run or out / "random_run")
    try:
        pipe = Run.open(config, rstore, quiet=quiet, audit=False)
        cams = list(pipe.library.cameras)
        factors = [make_factor({"name": r["name"], "ops": r["program"]}, cams) for r in randoms]
        preds = (pipe.run(factors).get(search["policy"]) or {}).get("factors") or {}
    finally:
        rstore.close()
    for r in randoms:
        p = preds.get(r["name"]) or {}
        r.update(predicted_success=p.get("predicted_success"), ci_low=p.get("ci_low"), ci_high=p.get("ci_high"),
                 n_kept=int(p.get("n_kept", 0) or 0))
    factors_all = chosen + randoms
    write_realisations(out / "factors.toml", {f["name"]: f["program"] for f in factors_all},
                       header=f"The factors of {out / 'proposals.json'}: the search's predicted failures and as many "
                              f"random programs.")
    doc = {"search": str(run_dir / "search.json"), "policy": search["policy"], "r_nom": r_nom,
           "threshold": r_nom / 2, "random_seed": seed, "random_draws": draws, "rollout_seeds": [seeds[0], seeds[-1]],
           "factors": factors_all, "skipped": skipped}
    out.mkdir(parents=True, exist_ok=True)
    (out / "proposals.json").write_text(json.dumps(doc, indent=2))
    return doc


def rollouts(out: Path, policy: str, episodes: int, seed: int, workers: int, quiet: bool = False) -> None:
    from ..rollout import rollout

    doc = json.loads((out / "proposals.json").read_text())
    (out / "rollouts").mkdir(parents=True, exist_ok=True)
    for f in doc["factors"]:
        path = out / "rollouts" / f"{f['name']}.json"
        if path.is_file():
            continue
        res = rollout(policy, f["name"], episodes, seed, workers, factors_file=str(out / "factors.toml"), quiet=quiet)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(res, indent=2))
        tmp.replace(path)
        print(f"{f['name']}: {res['successes']}/{res['episodes']} (predicted {f['predicted_success']})", flush=True)


def summarise(out: Path) -> dict[str, Any]:
    doc = json.loads((out / "proposals.json").read_text())
    thr = float(doc["threshold"])
    arms: dict[str, Any] = {}
    rows = []
    for f in doc["factors"]:
        path = out / "rollouts" / f"{f['name']}.json"
        if not path.is_file():
            raise SimError(f"{path}: no rollout yet (run the rollout step)")
        res = json.loads(path.read_text())
        rows.append({**f, "true_success": res["success_rate"], "trials": res["episodes"], "true_ci_low": res["ci_low"],
                     "true_ci_high": res["ci_high"], "hit": res["success_rate"] < thr})
    for arm in ("search", "random"):
        sub = [r for r in rows if r["arm"] == arm]
        hits = sum(r["hit"] for r in sub)
        lo, hi = wilson_interval(hits, len(sub))
        pairs = [(r["predicted_success"], r["true_success"]) for r in sub if r["predicted_success"] is not None]
        arms[arm] = {"factors": len(sub), "hits": hits, "hit_rate": hits / len(sub) if sub else None,
                     "hit_ci_low": lo, "hit_ci_high": hi,
                     "predicted_below_threshold": sum(1 for p, _ in pairs if p < thr), **_agreement(pairs)}
    pooled = [(r["predicted_success"], r["true_success"]) for r in rows if r["predicted_success"] is not None]
    result = {"policy": doc["policy"], "r_nom": doc["r_nom"], "threshold": thr, "arms": arms,
              "pooled": _agreement(pooled), "factors": rows, "skipped": doc["skipped"]}
    (out / "results.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    return result


def _agreement(pairs: list[tuple[float, float]]) -> dict[str, Any]:
    return agreement([p for p, _ in pairs], [t for _, t in pairs])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roboart.sim.experiment.search_check", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="step", required=True)
    s = sub.add_parser("select")
    s.add_argument("run_dir", type=Path)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--max", type=int, default=8)
    s.add_argument("--seed", type=int, default=0, help="seed of the random programs")
    s.add_argument("--episodes", type=int, default=50, help="rollout seeds the distractors must fit on")
    s.add_argument("--rollout-seed", type=int, default=200000)
    s.add_argument("--random-run", type=Path, default=None,
                   help="run store of the random arm's predictions (default: OUT/random_run)")
    s.add_argument("--quiet", action="store_true")
    r = sub.add_parser("rollout")
    r.add_argument("out", type=Path)
    r.add_argument("--policy", required=True)
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--seed", type=int, default=200000)
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--quiet", action="store_true")
    m = sub.add_parser("summarise")
    m.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    try:
        if args.step == "select":
            seeds = list(range(args.rollout_seed, args.rollout_seed + args.episodes))
            doc = select(args.run_dir, args.out, args.max, args.seed, seeds, args.quiet, args.random_run)
            print(f"{args.out / 'proposals.json'}: {sum(f['arm'] == 'search' for f in doc['factors'])} search and "
                  f"{sum(f['arm'] == 'random' for f in doc['factors'])} random factors ({len(doc['skipped'])} skipped)")
        elif args.step == "rollout":
            rollouts(args.out, args.policy, args.episodes, args.seed, args.workers, args.quiet)
        else:
            res = summarise(args.out)
            for arm, a in res["arms"].items():
                print(f"{arm}: {a['hits']}/{a['factors']} truly fail (< {res['threshold']:.3f}), hit rate "
                      f"{a['hit_rate']:.2f} [{a['hit_ci_low']:.2f}, {a['hit_ci_high']:.2f}]; rho {a['spearman']}, "
                      f"MAE {a['mean_abs_error']}")
    except RoboartError as exc:
        print(f"search_check: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

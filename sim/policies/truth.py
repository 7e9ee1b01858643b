"""Measure a policy's ground truth in the sim cell and assemble its ``truth.json``.

    python -m roboart.sim.policies.truth --policy hybrid --out truth.json RESULT.json [RESULT.json ...]
    python -m roboart.sim.policies.truth --policy hybrid --out truth.json \
        --measure sample_data/policies/hybrid --results-dir DIR [--episodes 50 --nominal-episodes 100
        --seed 200000 --max-steps 150 --factors light_red,...]

``--measure`` runs ``roboart.sim.rollout.rollout`` (what ``roboart sim rollout`` runs) for nominal
and every factor with the same seeds, writes one result file per factor into ``--results-dir``
(skipping factors whose file exists, so an interrupted measurement resumes) and then the truth file.

Each result file is ``{"factor", "episodes", "successes", "success_rate", "ci_low", "ci_high",
"seeds"}``; the truth file is ``{"policy", "nominal": {...}, "factors": {NAME: {...}}}`` with
``success_rate, trials, successes, ci_low, ci_high, seeds`` per entry (the shape
``roboart evaluate`` reads ``factors.NAME.success_rate`` and ``trials``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Iterable

from roboart.core.errors import RoboartError

from .config import PolicyError

FIELDS = ("success_rate", "successes", "ci_low", "ci_high", "seeds")


def entry(result: dict[str, Any], where: str) -> dict[str, Any]:
    missing = [k for k in ("factor", "episodes", *FIELDS) if k not in result]
    if missing:
        raise PolicyError(f"{where}: rollout result lacks field(s) {missing}")
    return {"success_rate": float(result["success_rate"]), "trials": int(result["episodes"]),
            "successes": int(result["successes"]), "ci_low": float(result["ci_low"]),
            "ci_high": float(result["ci_high"]), "seeds": [int(s) for s in result["seeds"]]}


def build_truth(policy: str, results: Iterable[tuple[str, dict[str, Any]]],
                expected: Iterable[str] = ()) -> dict[str, Any]:
    """Truth dict from (source, rollout result) pairs; ``missing_factors`` lists expected factors
    without a result (empty when the measurement is complete)."""
    truth: dict[str, Any] = {"policy": policy, "nominal": None, "factors": {}}
    for where, res in results:
        e = entry(res, where)
        if res["factor"] == "nominal":
            truth["nominal"] = e
        else:
            truth["factors"][res["factor"]] = e
    if truth["nominal"] is None:
        raise PolicyError("no nominal rollout result among the inputs")
    truth["missing_factors"] = [f for f in expected if f not in truth["factors"]]
    return truth


def measure(policy_dir: str, results_dir: str, factors: list[str], episodes: int, nominal_episodes: int,
            seed: int, max_steps: int | None, workers: int = 1, quiet: bool = False) -> list[Path]:
    """Roll the policy out under nominal + ``factors`` (matched seeds); one JSON per factor."""
    from roboart.sim.config import CellConfig
    from roboart.sim.rollout import rollout

    config = CellConfig() if max_steps is None else CellConfig(max_steps=max_steps)
    out = Path(results_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in ["nominal", *factors]:
        path = out / f"{f}.json"
        paths.append(path)
        if path.is_file():
            continue
        n = nominal_episodes if f == "nominal" else episodes
        res = rollout(policy_dir, f, n, seed=seed, workers=workers, config=config, quiet=quiet)
        res["max_steps"] = config.max_steps
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(res))
        tmp.replace(path)
        if not quiet:
            print(f"{f}: {res['successes']}/{res['episodes']} = {res['success_rate']:.2f}", flush=True)
    return paths


def main(argv: list[str] | None = None) -> int:
    from roboart.core.factors import PAPER_FACTORS

    ap = argparse.ArgumentParser(prog="python -m roboart.sim.policies.truth")
    ap.add_argument("--policy", required=True, help="policy name written into the truth file")
    ap.add_argument("--out", required=True)
    ap.add_argument("--measure", default=None, help="checkpoint directory to roll out")
    ap.add_argument("--results-dir", default=None)
    ap.add_argument("--factors", default=",".join(PAPER_FACTORS))
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--nominal-episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=200000)
    ap.add_argument("--max-steps", type=int, default=None, help="episode cap (default: the cell's)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--collect-only", action="store_true",
                    help="with --results-dir: build the truth file from the result files there, measure nothing")
    ap.add_argument("results", nargs="*")
    args = ap.parse_args(argv)
    try:
        results = [Path(p) for p in args.results]
        factors = [f for f in args.factors.split(",") if f]
        if args.collect_only:
            if not args.results_dir:
                raise PolicyError("--collect-only needs --results-dir")
            results += sorted(Path(args.results_dir).glob("*.json"))
        elif args.measure:
            if not args.results_dir:
                raise PolicyError("--measure needs --results-dir")
            results += measure(args.measure, args.results_dir, factors,
                               args.episodes, args.nominal_episodes, args.seed, args.max_steps, args.workers,
                               args.quiet)
        if not results:
            raise PolicyError("no rollout results given")
        truth = build_truth(args.policy, [(str(p), json.loads(Path(p).read_text())) for p in results],
                            expected=PAPER_FACTORS)
    except (RoboartError, OSError, json.JSONDecodeError) as exc:
        print(f"roboart: error: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(json.dumps(truth, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Assemble a policy's ``truth.json`` from ``roboart sim rollout`` result files.

    python -m roboart.sim.policies.truth --policy hybrid --out truth.json RESULT.json [RESULT.json ...]

Each result file is ``{"factor", "episodes", "successes", "success_rate", "ci_low", "ci_high",
"seeds"}``; the truth file is ``{"policy", "nominal": {...}, "factors": {NAME: {...}}}`` with
``success_rate, trials, successes, ci_low, ci_high, seeds`` per entry (the core issue's shape:
``roboart evaluate`` reads ``factors.NAME.success_rate`` and ``trials``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Iterable

from .config import PolicyError

FIELDS = ("success_rate", "successes", "ci_low", "ci_high", "seeds")


def entry(result: dict[str, Any], where: str) -> dict[str, Any]:
    missing = [k for k in ("factor", "episodes", *FIELDS) if k not in result]
    if missing:
        raise PolicyError(f"{where}: rollout result lacks field(s) {missing}")
    return {"success_rate": float(result["success_rate"]), "trials": int(result["episodes"]),
            "successes": int(result["successes"]), "ci_low": float(result["ci_low"]),
            "ci_high": float(result["ci_high"]), "seeds": [int(s) for s in result["seeds"]]}


def build_truth(policy: str, results: Iterable[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    truth: dict[str, Any] = {"policy": policy, "nominal": None, "factors": {}}
    for where, res in results:
        e = entry(res, where)
        if res["factor"] == "nominal":
            truth["nominal"] = e
        else:
            truth["factors"][res["factor"]] = e
    if truth["nominal"] is None:
        raise PolicyError("no nominal rollout result among the inputs")
    return truth


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roboart.sim.policies.truth")
    ap.add_argument("--policy", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("results", nargs="+")
    args = ap.parse_args(argv)
    try:
        truth = build_truth(args.policy, [(p, json.loads(Path(p).read_text())) for p in args.results])
    except (PolicyError, OSError, json.JSONDecodeError) as exc:
        print(f"roboart: error: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(json.dumps(truth, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

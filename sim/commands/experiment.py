"""``roboart experiment``: reproduce the paper's section 5 in the sim cell (needs ``roboart.sim``).

    roboart experiment --out DIR [--preset tiny|full] [--policies hybrid,diffusion]
                       [--policy NAME=CKPT ...] [--nominal DIR] [--val DIR] [--work DIR]
                       [--steps truth,predict,real,ablation,targeted,report] [--factors a,b,...]
                       [--episodes N] [--n-edit N] [--workers W] [--r-nom NAME=R ...]
                       [--targeted-steps N] [--targeted-schedule cosine] [--targeted-demos N] [--original-data DIR] [--quiet]

Resumable: every step's result is stored in DIR with the hash of its inputs and skipped when they
are unchanged. Writes DIR/summary.json, DIR/report.md and DIR/figures/*.png.
The simulator is imported only inside the handler (``core`` never imports ``sim`` at module level).
"""
from __future__ import annotations

import argparse
import logging
import shlex
import sys
from typing import Any

from roboart.core.commandline import COMMON
from roboart.core.errors import RoboartError


def register(sub) -> None:
    p = sub.add_parser("experiment", parents=[COMMON],
                       help="the paper's section 5 in the sim cell: truth, predictions, ablation, targeted data, report")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder (summary.json, report.md, figures/)")
    p.add_argument("--preset", choices=("tiny", "full"), default="full",
                   help="full = the paper's sizes (default); tiny = seconds, for CI")
    p.add_argument("--policies", default="hybrid,diffusion", help="comma-separated policy names")
    p.add_argument("--policy", action="append", default=[], metavar="NAME=CKPT",
                   help="checkpoint of a policy (default: sample_data/policies/NAME)")
    p.add_argument("--truth", action="append", default=[], metavar="NAME=FILE",
                   help="a truth.json to reuse for a policy (default: CKPT/truth.json)")
    p.add_argument("--nominal", default=None, metavar="DIR", help="S_nom ObservationSet (default: sample_data)")
    p.add_argument("--val", default=None, metavar="DIR", help="S_val ObservationSet (default: sample_data)")
    p.add_argument("--work", default=None, metavar="DIR",
                   help="run store, rollouts, frames, demos, fine-tuned checkpoint (default: OUT/work)")
    p.add_argument("--steps", default=None, help="comma-separated subset of truth,predict,real,ablation,targeted,report")
    p.add_argument("--factors", default=None, help="comma-separated factor names (default: the preset's)")
    p.add_argument("--library", default=None, metavar="FILE",
                   help="factor library the predictions edit with (default: the paper's twelve factors)")
    p.add_argument("--episodes", type=int, default=None, help="truth episodes per condition")
    p.add_argument("--truth-seed", type=int, default=None, help="first truth seed")
    p.add_argument("--no-reuse-truth", action="store_true", help="roll out even when a truth.json could be reused")
    p.add_argument("--n-edit", type=int, default=None, help="edited observations per factor")
    p.add_argument("--n-candidates", type=int, default=None, help="candidate edits per observation")
    p.add_argument("--workers", type=int, default=None, help="rollout / collect processes")
    p.add_argument("--max-steps", type=int, default=None, help="episode cap in env steps (default: the cell's)")
    p.add_argument("--max-queries", type=int, default=None, help="episode cap in policy queries (default: the cell's)")
    p.add_argument("--r-nom", action="append", default=[], metavar="NAME=R", help="override a policy's R_nom")
    p.add_argument("--k", action="append", default=[], metavar="NAME=K", help="override a policy's k")
    p.add_argument("--n-nom", action="append", default=[], metavar="NAME=N", help="override a policy's |S_nom|")
    p.add_argument("--targeted-steps", type=int, default=None, help="co-fine-tuning steps")
    p.add_argument("--targeted-schedule", choices=("constant", "cosine"), default=None,
                   help="co-fine-tuning learning rate after warm-up (default: constant)")
    p.add_argument("--targeted-demos", type=int, default=None, help="demonstrations per targeted factor")
    p.add_argument("--targeted-episodes", type=int, default=None,
                   help="re-measure on the first N truth seeds, re-running the original policy too (cheaper)")
    p.add_argument("--targeted-measure", choices=("all", "paper", "targeted"), default=None,
                   help="re-measure nominal and every factor (all), the targeted, lighting and background "
                        "factors (paper), or the targeted ones only (targeted)")
    p.add_argument("--original-data", default=None, metavar="DIR",
                   help="the policy's original training demos (default: re-collected with its training seeds)")
    p.set_defaults(func=cmd_experiment, _parser=p)


def _pairs(items: list[str], flag: str, cast) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise RoboartError(f"{flag} must look like NAME=VALUE, got {item!r}")
        try:
            out[name] = cast(value)
        except ValueError:
            raise RoboartError(f"{flag} {item!r}: {value!r} is not a valid value") from None
    return out


def _csv(text: str | None) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    return items or None


def _given(args: argparse.Namespace, **fields: str) -> dict[str, Any]:
    """{config field: value} for the options (``field=attribute``) the user gave (not None)."""
    return {f: getattr(args, attr) for f, attr in fields.items() if getattr(args, attr) is not None}


def cmd_experiment(args) -> int:
    try:
        from roboart.sim.experiment import make_config, run_experiment
    except ModuleNotFoundError as exc:
        raise RoboartError(f"roboart experiment needs the sim cell (pip install 'roboart[sim]'): {exc.name} is "
                           f"missing") from None
    logging.basicConfig(level=logging.ERROR if args.quiet else logging.WARNING, format="roboart: %(message)s",
                        stream=sys.stderr)
    names = _csv(args.policies) or ["hybrid", "diffusion"]
    paths = _pairs(args.policy, "--policy", str)
    unknown = set(paths) - set(names)
    if unknown:
        raise RoboartError(f"--policy names {sorted(unknown)}, which --policies ({','.join(names)}) does not list")
    over: dict = {}
    for flag, key, cast in (("--r-nom", "r_nom", float), ("--k", "k", int), ("--n-nom", "n_nom", int),
                            ("--truth", "truth", str)):
        for name, v in _pairs(getattr(args, key), flag, cast).items():
            if name not in names:
                raise RoboartError(f"{flag} names policy {name!r}, which --policies does not list")
            over.setdefault(name, {})[key] = v
    truth = _given(args, episodes="episodes", seed="truth_seed")
    if args.no_reuse_truth:
        truth["reuse"] = False
    predict = _given(args, n_edit="n_edit", n_candidates="n_candidates")
    targeted = _given(args, steps="targeted_steps", schedule="targeted_schedule", demos="targeted_demos",
                      episodes="targeted_episodes", measure="targeted_measure", original_data="original_data")
    steps = _csv(args.steps)
    factors = _csv(args.factors)
    cfg = make_config(args.preset, args.out, policies=paths, names=names,
                      nominal=args.nominal, val=args.val, work=args.work, workers=args.workers, quiet=args.quiet,
                      max_steps=args.max_steps, max_queries=args.max_queries,
                      steps=tuple(steps) if steps else None, factors=tuple(factors) if factors else None,
                      library=args.library,
                      truth=truth or None, predict=predict or None, targeted=targeted or None,
                      policy_overrides=over or None)
    command = command_line(args)
    summary = run_experiment(cfg, command)
    for name, p in (summary.get("policies") or {}).items():
        if p.get("spearman") is not None or p.get("mean_abs_error") is not None:
            rho = p.get("spearman")
            print(f"{name}: Spearman rho = {'n/a' if rho is None else f'{rho:.3f}'}, mean abs error = "
                  f"{p['mean_abs_error']:.3f}")
        rf = p.get("real_frames")
        if rf:
            rho = rf.get("spearman")
            print(f"{name} (real first frames): Spearman rho = {'n/a' if rho is None else f'{rho:.3f}'}, "
                  f"mean abs error = {rf['mean_abs_error']:.3f}")
    tg = summary.get("targeted")
    if tg:
        parts = [f"{c} {r['before']:.2f}->{r['after']:.2f}" for c, r in tg["conditions"].items()]
        print(f"targeted ({', '.join(tg['worst_predicted'])}): " + "; ".join(parts))
    print(f"summary: {cfg.out / 'summary.json'}" if "report" in cfg.steps else f"results: {cfg.out}")
    if "report" in cfg.steps:
        print(f"report:  {cfg.out / 'report.md'}")
    return 0


def command_line(args) -> str:
    """The exact command, rebuilt from the parsed options (equivalent to what was typed)."""
    parts = ["roboart", "experiment"]
    parser = getattr(args, "_parser", None)
    for action in (parser._actions if parser is not None else []):
        if not action.option_strings or action.dest in ("help", "quiet"):
            continue
        value = getattr(args, action.dest, action.default)
        if value == action.default and action.dest not in ("out", "preset"):
            continue
        flag = action.option_strings[-1] if action.option_strings[-1].startswith("--") else action.option_strings[0]
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            for v in value:
                parts += [flag, str(v)]
        else:
            parts += [flag, str(value)]
    if getattr(args, "quiet", False):
        parts.append("--quiet")
    return " ".join(shlex.quote(p) for p in parts)

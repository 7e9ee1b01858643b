"""``roboart search``: red teaming that searches (``core/search/``).

    roboart search CONFIG --out RUN_DIR [--rounds N] [--budget EDITS] [--per-round K]
                   [--parents P] [--seed S] [--space SPACE.toml] [--policy NAME]
                   [--allow-config-change] [--no-audit] [--quiet]

Round 0 predicts the config's factors; each of the N rounds after it proposes up to K new factors
near the P worst-predicted ones (one-parameter mutations of their edit programs and pairwise
combinations, stepped and bounded by the program space: ``--space``, a TOML file of
``ProgramSpace`` fields, default its defaults) and predicts them into the same run store, until the edit budget is spent. Prints
one line per round and the ten worst factors; writes RUN_DIR/search.json (ranked: program, round,
parents, predicted success and its Wilson interval) beside the run's predictions.json, so that
``roboart dashboard RUN_DIR`` shows the search.
"""
from __future__ import annotations

import sys
from pathlib import Path

from roboart.layouts.audit import blueprint_for

from . import COMMON, int_at_least


def register(sub) -> None:
    p = sub.add_parser("search", parents=[COMMON],
                       help="red teaming that searches: propose factors near the worst predicted ones, round by round")
    p.add_argument("config", metavar="CONFIG", help="run configuration (TOML); its factors are round 0")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory (search.json is written there)")
    p.add_argument("--rounds", type=int_at_least(0, "--rounds"), default=3, help="rounds after round 0 (default 3)")
    p.add_argument("--budget", type=int_at_least(1, "--budget"), default=None, metavar="EDITS",
                   help="edits in all, round 0 included (one edit = one observation x one camera; "
                        "default: no limit but rounds x per-round)")
    p.add_argument("--per-round", type=int_at_least(1, "--per-round"), default=6, metavar="K",
                   help="new factors per round at most (default 6)")
    p.add_argument("--parents", type=int_at_least(1, "--parents"), default=3, metavar="P",
                   help="worst-predicted factors expanded per round (default 3)")
    p.add_argument("--seed", type=int_at_least(0, "--seed"), default=0, help="seed of the proposals (default 0)")
    p.add_argument("--space", default=None, metavar="SPACE.toml",
                   help="the program space: a TOML file of ProgramSpace fields (steps, ranges, palette, kinds; "
                        "default: core/search/space.py's defaults)")
    p.add_argument("--policy", default=None, help="the policy whose predictions rank (default: the config's first)")
    p.add_argument("--allow-config-change", action="store_true",
                   help="search in a RUN_DIR whose edits were made with another configuration (see `roboart run`)")
    p.add_argument("--no-audit", action="store_true",
                   help="do not write RUN_DIR/audit.rrd at the end (minutes for a large store; "
                        "`roboart run` on the same directory writes it later)")
    p.set_defaults(func=cmd_search)


def cmd_search(args) -> int:
    import logging

    from roboart.core.config import RunConfig
    from roboart.core.run import Run, check_run
    from roboart.core.runstore import RunStore
    from roboart.core.search import ProgramSpace, Search, SearchError, SearchSettings

    logging.basicConfig(level=logging.ERROR if args.quiet else logging.WARNING, format="roboart: %(message)s",
                        stream=sys.stderr)
    config = RunConfig.load(args.config)
    space = ProgramSpace.load(args.space) if args.space else ProgramSpace()
    settings = SearchSettings(rounds=args.rounds, per_round=args.per_round, parents=args.parents,
                              budget=args.budget, seed=args.seed, policy=args.policy)
    policies = [p.name for p in config.policies]
    if args.policy is not None and args.policy not in policies:
        raise SearchError(f"--policy {args.policy!r} is not a policy of {args.config} ({', '.join(policies)})")
    check_run(config)  # before the run directory exists or anything is paid for
    store = RunStore.open(Path(args.out))
    try:
        run = Run.open(config, store, quiet=args.quiet, allow_config_change=args.allow_config_change,
                       audit=False, audit_layout=blueprint_for)

        def on_round(r: dict) -> None:
            best = "none kept an edit" if r["best_predicted"] is None else f"{r['best']} {r['best_predicted']:.2f}"
            print(f"round {r['round']}: {len(r['factors'])} factor(s), {r['edits']} edits "
                  f"({r['edits_used']} in all); lowest predicted success: {best}", flush=True)

        result = Search(run, space=space, settings=settings, on_round=on_round).run()
        if not args.no_audit:
            run.write_audit()  # once, at the end (every round rewrote predictions.json and report.md)
    finally:
        store.close()
    print(f"stopped: {result['stopped']}; {result['edits_used']} edits; R_nom = {result['r_nom']}")
    for f in result["factors"][:10]:
        pred = "no kept edit" if f["predicted_success"] is None else (
            f"{f['predicted_success']:.2f} [{f['ci_low']:.2f}, {f['ci_high']:.2f}]")
        print(f"  {f['name']:36s} round {f['round']}  {pred}  {f['describe']}")
    print(f"search:      {Path(args.out) / 'search.json'}")
    if args.no_audit:
        print("audit:       not written (--no-audit)")
    elif run.audit_error is not None:  # as `roboart run`: a missing audit is never silent
        print(f"audit:       NOT WRITTEN, the audit recording could not be written: {run.audit_error}")
    return 0

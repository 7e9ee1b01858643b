"""``roboart run`` (the whole pipeline into a run directory) and ``roboart rescore``.

    roboart run CONFIG [--out RUN_DIR] [--factor NAME ...] [--allow-config-change]
                [--import-decisions FILE] [--quiet]
    roboart rescore RUN_DIR [--policy NAME] [--r-nom R] [--k K] [--n-nom M] [--quiet]

``run`` reads a TOML config (see ``core/data/example_run.toml``), prints the program read from every
factor written as a prompt (before anything is edited: ``roboart factors check`` prints the same
without running), writes every record to the run store in RUN_DIR (default ``runs/<config stem>``)
and prints where ``predictions.json`` and ``report.md`` are. Re-running resumes: finished edits, decisions and embeddings are reused.
``rescore`` recomputes tau, predictions and the report from the stored embeddings only.
``--import-decisions FILE`` applies a reviewer's exported decisions (the dashboard's JSON or CSV)
to the cells whose candidates are the same (``core/review_decisions.py``), then re-assembles the
factors they change, and prints one line: applied, already there, skipped and why.

A RUN_DIR whose edits were made with another edit set, editor, critic, ``edit.seed`` or
``edit.n_candidates`` is refused (its earlier factors would read "0 kept"): use a new ``--out``,
or ``--allow-config-change``. Scoring, policies, S_nom / S_val, ``n_per_factor`` and the factors
may change freely. A RUN_DIR in use by another ``roboart run`` (or a dashboard job) is refused too.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

from roboart.layouts.audit import blueprint_for

from . import COMMON


def register(sub) -> None:
    p = sub.add_parser("run", parents=[COMMON], help="run the whole pipeline (edit, critique, embed, score, predict)")
    p.add_argument("config", metavar="CONFIG", help="run configuration (TOML)")
    p.add_argument("--out", default=None, metavar="RUN_DIR", help="run directory (default: runs/<config stem>)")
    p.add_argument("--factor", action="append", default=None, metavar="NAME",
                   help="only edit this factor (repeatable; default: the config's factors)")
    p.add_argument("--allow-config-change", action="store_true",
                   help="run into a RUN_DIR whose edits were made with another edit set, editor, critic or "
                        "edit seed (refused by default: its earlier factors would no longer apply)")
    p.add_argument("--import-decisions", default=None, metavar="FILE",
                   help="apply the human review decisions exported by the dashboard (decisions.json or .csv) "
                        "to the same observations, factors, cameras and candidates of this run")
    p.set_defaults(func=cmd_run)

    r = sub.add_parser("rescore", parents=[COMMON], help="new R_nom / k / |S_nom| from a run's stored embeddings")
    r.add_argument("run_dir", metavar="RUN_DIR")
    r.add_argument("--policy", action="append", default=None, help="policy name (repeatable; default: all)")
    r.add_argument("--r-nom", type=float, default=None, help="nominal success rate R_nom in (0, 1)")
    r.add_argument("--k", type=int, default=None, help="neighbours averaged in the kNN score")
    r.add_argument("--n-nom", type=int, default=None, help="subsample S_nom to this many rows")
    r.set_defaults(func=cmd_rescore)


def _logging(quiet: bool) -> None:
    logging.basicConfig(level=logging.ERROR if quiet else logging.WARNING, format="roboart: %(message)s",
                        stream=sys.stderr)


def _fmt(value, spec: str = ".3f") -> str:
    """A number for the summary; ``undefined`` where the statistic does not exist (e.g. Spearman rho
    when every prediction ties, or tau = +inf)."""
    return "undefined" if value is None else format(value, spec)


def _fates(store, factors=None) -> None:
    """Every edit's fate per factor and camera: kept, rejected by the critic, edit failed (why, grouped)."""
    from roboart.core.fates import edit_fates

    fates = edit_fates(store)
    for factor in sorted(fates):
        if factors and factor not in factors:
            continue
        for cam in sorted(fates[factor]):
            print(f"edits {factor}/{cam}: {fates[factor][cam].line()}")


def _summary(results: dict, run_dir: Path, audit_path: Path | None = None, audit_error: str | None = None,
             settings=None) -> None:
    """``settings``: the run's stored Settings (core/settings.py): k and R_nom with where they came from."""
    for name, pred in results.items():
        ranking = pred.get("ranking") or []
        tau = "inf" if pred.get("tau_infinite") else _fmt(pred.get("tau"), ".4f")
        st = settings.policies.get(name) if settings is not None else None
        used = (f"R_nom = {st.r_nom} ({st.source('r_nom')}), k = {st.k} ({st.source('k')})" if st is not None
                else f"R_nom = {pred.get('r_nom')}")
        print(f"{name}: tau = {tau}, {used}; most adverse: "
              f"{', '.join(ranking[:3]) or '(no factor kept an edit)'}")
        ev = pred.get("evaluation") or {}
        if "spearman" in ev or "mean_abs_error" in ev:
            print(f"{name}: Spearman rho = {_fmt(ev.get('spearman'))}, "
                  f"mean abs error = {_fmt(ev.get('mean_abs_error'))}")
    print(f"predictions: {run_dir / 'predictions.json'}")
    print(f"report:      {run_dir / 'report.md'}")
    if audit_error is not None:  # the last line, also under --quiet: a missing audit is never silent
        print(f"audit:       NOT WRITTEN, the audit recording could not be written: {audit_error}")
    elif audit_path is not None:
        print(f"audit:       {audit_path}")


def cmd_run(args) -> int:
    from roboart.core.config import RunConfig
    from roboart.core.run import Run, check_run
    from roboart.core.runstore import RunStore
    from roboart.core.settings import Settings

    _logging(args.quiet)
    config = RunConfig.load(args.config)
    check_run(config, args.factor)  # before the run directory exists or anything is paid for
    _print_readings(config, args.factor, args.quiet)
    decisions = None
    if getattr(args, "import_decisions", None):  # read (and refused in one line) before anything runs
        from roboart.core.review_decisions import read_decisions

        decisions = read_decisions(args.import_decisions)
    run_dir = Path(args.out) if args.out else Path("runs") / Path(args.config).stem
    store = RunStore.open(run_dir)
    try:
        run = Run.open(config, store, quiet=args.quiet, allow_config_change=args.allow_config_change,
                       audit_layout=blueprint_for, on_estimate=None if args.quiet else _print_estimate)
        results = run.run(factors=args.factor or None)
        if decisions is not None:
            results = _import_decisions(run, store, decisions, args.import_decisions, args.factor or None, results)
        _fates(store, args.factor or None)
        _summary(results, store.root, run.audit_path, run.audit_error, Settings.load(store))
        failures = run.stats.get("critic_failures", 0) + run.stats.get("edit_failures", 0)
        if failures:
            print(f"note: {run.stats.get('critic_failures', 0)} critic failure(s) and "
                  f"{run.stats.get('edit_failures', 0)} edit failure(s) were recorded; "
                  f"re-run to retry them", file=sys.stderr)
    finally:
        store.close()
    return 0


def _print_readings(config, names, quiet: bool) -> None:
    """The program of every selected factor written as a prompt, before anything is spent."""
    if quiet:
        return
    from roboart.core.factors import FactorLibrary, reading_line

    library = FactorLibrary.load(config.factors.library)
    selected = list(names or config.factors.names or library.names)
    for name in selected:
        if name in library.factors and library[name].reading is not None:
            print(f"factor {reading_line(library[name])}")


def _print_estimate(policy: str, factor: str, entry: dict) -> None:
    """A factor's preliminary prediction, as soon as its first batch of edits is kept and scored."""
    print(f"{policy}: {factor}: predicted success {_fmt(entry.get('predicted_success'), '.2f')} "
          f"[{_fmt(entry.get('ci_low'), '.2f')}, {_fmt(entry.get('ci_high'), '.2f')}] (preliminary: "
          f"{entry.get('n_kept')} kept of the first {entry.get('n_edited')} edited)", flush=True)


def _import_decisions(run, store, decisions, source, factors, results):
    """Apply imported decisions to the run's edits (made by now), then re-run: the edits and the
    critic's verdicts are cached, so only the factors whose kept set changed are embedded again."""
    from roboart.core.review_decisions import import_decisions

    report = import_decisions(store, decisions, source=str(source))
    if report.applied:
        results = run.run(factors=factors)
    print(report.line())
    return results


def cmd_rescore(args) -> int:
    from roboart.core.config import RunConfig
    from roboart.core.errors import RoboartError
    from roboart.core.run import Run
    from roboart.core.runstore import RunStore
    from roboart.core.settings import Settings

    _logging(args.quiet)
    run_dir = Path(args.run_dir)
    if not (run_dir / "run.sqlite").is_file():
        raise RoboartError(f"{run_dir}: not a run directory (run.sqlite is missing)")
    store = RunStore.open(run_dir)
    try:
        if not store.config:
            raise RoboartError(f"{run_dir}: the run store holds no configuration")
        config = RunConfig.from_json(store.config)
        run = Run.open(config, store, quiet=args.quiet, audit_layout=blueprint_for)
        names = args.policy or [p.name for p in config.policies]
        flags = {"r_nom": "rescore --r-nom", "k": "rescore --k", "n_nom": "rescore --n-nom"}  # named in errors
        results = {n: run.rescore(n, r_nom=args.r_nom, k=args.k, n_nom=args.n_nom, source="cli rescore", flags=flags)
                   for n in names}
        from roboart.core.report import render_report

        store.write_file("report.md", render_report(store))
        run.write_audit()  # the threshold history changed: keep the audit complete
        _summary(results, store.root, run.audit_path, run.audit_error, Settings.load(store))
    finally:
        store.close()
    return 0

"""The pipeline's speed as a user meets it: a cold run, a cached rerun, a typed prompt's first and final estimate.

Each case runs in a fresh Python process and prints one JSON line: its wall time (process start
to exit, imports included), per-stage times and the peak RSS of the process and of its children
(the edit/critique workers). ``--baseline REV`` runs the same cases on an earlier commit in the
same invocation (checked out with ``git worktree add`` into a temporary folder, removed
afterwards), so that a speed-up is a ratio measured side by side on the same machine and load;
the last lines are the ratios (baseline / this tree, > 1 = faster now).

    python benchmarks/bench_pipeline.py                       # this tree, the full sample run
    python benchmarks/bench_pipeline.py --baseline 1b58f5a    # and the release measured at 48 s
    python benchmarks/bench_pipeline.py --quick --baseline 1b58f5a   # 3 factors x 20 edits, to try

Cases:

* ``cold``: ``roboart run`` on an empty run directory (the sample config, or ``--quick``'s subset);
* ``cached``: the same command again into the same directory (nothing changed);
* ``prompt``: a typed factor ("a dim blue light") into the cold run's directory, as the dashboard's
  Run button does it (``Run.run_factor``; older trees ``Pipeline.run_factor``): ``first_estimate_s`` is when its first prediction
  was stored (this tree: the preliminary one after the first 16 observations, stage ``estimate``;
  older trees: the final one), ``final_estimate_s`` when the final one was. As in the dashboard
  after its background fill, this tree's pipeline is warmed first (``Run.warm``: models
  loaded, worker processes started; ``warm_s``); older trees have nothing to warm.

Per-stage times come from the pipeline's progress reports (every version reports
``(stage, done, total)``): a stage's time is the span from its first to its last report, summed
over its passes, ``setup`` the time before the first report, ``finish`` the time after the last
(report, audit). Those are comparable between versions even where the stages changed shape; the
cold run's ``audit`` is not (the release's audit write fails on today's rerun-sdk).

The machine is shared: ``uptime``'s load average is printed with every case. Timing numbers belong
here and in the README, never in tests.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
QUICK_FACTORS = ["light_red", "trash_can_black", "table_height"]
QUICK_EDITS = 20
PROMPT = "a dim blue light"


# --- configs ------------------------------------------------------------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def write_toml(data: dict[str, Any]) -> str:
    """The few TOML shapes a run config has: tables of scalars / inline tables, arrays of tables."""
    out = []
    for name, table in data.items():
        rows = table if isinstance(table, list) else [table]
        for row in rows:
            out.append(f"[[{name}]]" if isinstance(table, list) else f"[{name}]")
            out += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in row.items()]
            out.append("")
    return "\n".join(out)


def _absolute(value: Any, base: Path) -> Any:
    return str((base / value).resolve()) if isinstance(value, str) else value


def derive_config(tree: Path, out: Path, quick: bool, factors: list[str] | None, n_edits: int | None) -> Path:
    """The tree's own ``core/data/example_run.toml`` with absolute paths (and the quick subset)."""
    src = tree / "core" / "data" / "example_run.toml"
    base = src.parent
    cfg = tomllib.loads(src.read_text())
    obs = cfg["observations"]
    for k in list(obs):
        obs[k] = _absolute(obs[k], base)
    fac = cfg.setdefault("factors", {})
    if "library" in fac:
        fac["library"] = _absolute(fac["library"], base)
    for p in cfg.get("policies", []):
        params = p.get("params", {})
        for k in list(params):
            if k in ("path", "dir") or k.endswith("_path") or k.endswith("_dir"):
                params[k] = _absolute(params[k], base)
    for k in list(cfg.get("truth", {})):
        cfg["truth"][k] = _absolute(cfg["truth"][k], base)
    names = factors or (QUICK_FACTORS if quick else None)
    if names:
        fac["names"] = names
    edit = cfg.setdefault("edit", {})
    if n_edits or quick:
        edit["n_per_factor"] = n_edits or QUICK_EDITS
    path = out / "run.toml"
    path.write_text(write_toml(cfg))
    return path


# --- one tree: an importable roboart package on PYTHONPATH -------------------------------------
def package_root(tree: Path, into: Path) -> Path:
    """A folder whose ``roboart/`` maps the tree's top-level folders (as setup.py does), so that a
    checkout of another commit imports as ``roboart`` ahead of this venv's editable install."""
    pkg = into / "roboart"
    pkg.mkdir(parents=True)
    for f in (tree / "roboart_pkg").iterdir():
        if f.suffix == ".py":
            shutil.copy(f, pkg / f.name)
    for sub in tree.iterdir():
        if sub.is_dir() and (sub / "__init__.py").is_file() and sub.name not in ("roboart_pkg", "tests"):
            (pkg / sub.name).symlink_to(sub.resolve())
    return into


def entry_point(tree: Path) -> str:
    m = re.search(r'^roboart\s*=\s*"([^"]+)"', (tree / "pyproject.toml").read_text(), re.M)
    return m.group(1) if m else "roboart.cli:main"


def load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


# --- the case runner (inside the child process) -------------------------------------------------
CHILD = r'''
import importlib, json, resource, sys, time
T0 = time.perf_counter()
case, entry, cfg, out = sys.argv[1:5]
marks = []  # (time, stage)

def record(stage, done=0, total=None):
    marks.append((time.perf_counter(), stage, done, total))

try:  # this tree: the one Run object front ends open
    from roboart.core.run import Run as Handle
except ImportError:  # a baseline from before it: the Pipeline it replaced
    from roboart.core.pipeline import Pipeline as Handle

def wrap(fn):
    def run(self, factors=None, on_progress=None, **kw):
        inner = on_progress
        def cb(stage, done=0, total=None):
            record(stage, done, total)
            if inner is not None:
                inner(stage, done, total)
        return fn(self, factors, on_progress=cb, **kw)
    return run

Handle.run = wrap(Handle.run)
first = final = None
if case in ("cold", "cached"):
    mod, _, attr = entry.partition(":")
    main = getattr(importlib.import_module(mod), attr)
    rc = main(["run", cfg, "--out", out, "--quiet"])
else:
    from roboart.core.config import RunConfig
    from roboart.core.runstore import RunStore
    store = RunStore.open(out)
    config = RunConfig.load(cfg)
    try:
        from roboart.core.editors.prompt_parser import interpret_prompt
    except ImportError:
        interpret_prompt = None
    factor = interpret_prompt(sys.argv[5], cameras=("overhead", "wrist"))[0]
    seen = []
    def on_pred(stage, done=0, total=None):
        if stage in ("predict", "estimate"):
            seen.append(time.perf_counter())
    pipe = Handle.open(config, store, quiet=True, audit=False) if hasattr(Handle, "open") else \
        Handle(config, store, quiet=True, audit=False)
    warm_s = None
    if hasattr(pipe, "warm"):  # as the dashboard after its fill: models loaded, workers started
        t = time.perf_counter()
        pipe.warm()
        warm_s = round(time.perf_counter() - t, 3)
    t = time.perf_counter()
    pipe.run_factor(factor, on_progress=on_pred)
    first = seen[0] - t if seen else None
    final = seen[-1] - t if seen else None
    rc = 0
end = time.perf_counter()
stages, setup = {}, None
if marks:
    setup = marks[0][0] - T0
    spans = []  # consecutive runs of one stage
    for t, stage, done, total in marks:
        if spans and spans[-1][0] == stage:
            spans[-1][2] = t
        else:
            spans.append([stage, t, t])
    for i, (stage, a, b) in enumerate(spans):
        # a pass runs from the previous pass's last report to its own last one
        start = spans[i - 1][2] if i else a
        stages[stage] = stages.get(stage, 0.0) + (b - start)
    stages["finish"] = end - marks[-1][0]
self_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
kids_rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print("BENCH " + json.dumps({"rc": rc, "in_process_s": round(end - T0, 3), "setup_s": None if setup is None else round(setup, 3),
      "stages_s": {k: round(v, 3) for k, v in stages.items()}, "first_estimate_s": first if first is None else round(first, 3),
      "final_estimate_s": final if final is None else round(final, 3),
      "warm_s": globals().get("warm_s"),
      "peak_rss_mb": round(self_rss, 1), "peak_rss_children_mb": round(kids_rss, 1)}))
'''


def run_case(label: str, case: str, tree: Path, pyroot: Path, cfg: Path, out: Path, timeout: float,
             extra: list[str] = ()) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(pyroot), ROBOART_NO_TQDM="1")
    before = load()
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, case, entry_point(tree), str(cfg), str(out), *extra],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t
    line = next((ln for ln in proc.stdout.splitlines()[::-1] if ln.startswith("BENCH ")), None)
    rec: dict[str, Any] = {"tree": label, "case": case, "wall_s": round(wall, 3), "load_before": before,
                           "load_after": load()}
    if line is None or proc.returncode != 0:
        rec["error"] = (proc.stderr.strip().splitlines() or ["(no output)"])[-1][:300]
    if line is not None:
        rec.update(json.loads(line[6:]))
    print(json.dumps(rec), flush=True)
    return rec


def prepare_tree(label: str, tree: Path, work: Path, args: argparse.Namespace) -> dict[str, Any]:
    """A tree's config, import root and run directory under ``work``."""
    if args.reuse and work.is_dir():
        pyroot = work / ("py" if label != "this" or args.isolate else "py-none")
        return {"label": label, "tree": tree, "pyroot": pyroot, "cfg": work / "run.toml", "out": work / "run"}
    work.mkdir(parents=True)
    if label != "this" or args.isolate:
        pyroot = package_root(tree, work / "py")
    else:  # this tree: the venv's editable install
        pyroot = work / "py-none"
        pyroot.mkdir()
    return {"label": label, "tree": tree, "pyroot": pyroot,
            "cfg": derive_config(tree, work, args.quick, args.factor, args.edits), "out": work / "run"}


def ratio_lines(base: dict[str, dict[str, Any]], this: dict[str, dict[str, Any]]) -> None:
    for case, b in base.items():
        t = this.get(case)
        if t is None:
            continue
        rec: dict[str, Any] = {"ratio": case, "baseline_over_this": {}}
        for key in ("wall_s", "first_estimate_s", "final_estimate_s"):
            if b.get(key) and t.get(key):
                rec["baseline_over_this"][key] = round(b[key] / t[key], 2)
        stages = {}
        for stage, v in (b.get("stages_s") or {}).items():
            w = (t.get("stages_s") or {}).get(stage)
            if v and w:
                stages[stage] = round(v / w, 2)
        rec["baseline_over_this"]["stages"] = stages
        print(json.dumps(rec), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", metavar="REV", help="also run the cases on this commit (a git worktree)")
    ap.add_argument("--quick", action="store_true", help=f"{len(QUICK_FACTORS)} factors x {QUICK_EDITS} edits")
    ap.add_argument("--factor", action="append", default=None, help="factor names to run (repeatable)")
    ap.add_argument("--edits", type=int, default=None, help="edits per factor")
    ap.add_argument("--cases", nargs="+", default=["cold", "cached", "prompt"], choices=["cold", "cached", "prompt"])
    ap.add_argument("--prompt", default=PROMPT)
    ap.add_argument("--timeout", type=float, default=1800.0, help="per case, seconds")
    ap.add_argument("--isolate", action="store_true",
                    help="import this tree through a package folder too (as the baseline), not the editable install")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (runs, configs)")
    ap.add_argument("--reuse", metavar="DIR", default=None,
                    help="a folder --keep left: its configs and run directories (e.g. --cases prompt again)")
    args = ap.parse_args(argv)
    tmp = Path(args.reuse) if args.reuse else Path(tempfile.mkdtemp(prefix="bench-pipeline-"))
    args.keep = args.keep or bool(args.reuse)
    worktree = None
    try:
        print(json.dumps({"machine": {"cpus": os.cpu_count(), "load": load(), "python": sys.version.split()[0],
                                      "quick": args.quick}}), flush=True)
        trees = []
        if args.baseline:
            worktree = tmp / "baseline"
            if not (args.reuse and worktree.is_dir()):
                subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(worktree), args.baseline],
                               check=True, capture_output=True)
            trees.append(prepare_tree(args.baseline, worktree, tmp / "b", args))
        trees.append(prepare_tree("this", ROOT, tmp / "t", args))
        results: dict[str, dict[str, dict[str, Any]]] = {t["label"]: {} for t in trees}
        for case in args.cases:  # case by case, the trees side by side: both see the same load
            for t in trees:
                extra = [args.prompt] if case == "prompt" else []
                results[t["label"]][case] = run_case(t["label"], case, t["tree"], t["pyroot"], t["cfg"], t["out"],
                                                     args.timeout, extra)
        if args.baseline:
            ratio_lines(results[args.baseline], results["this"])
    finally:
        if worktree is not None and not args.keep:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)],
                           capture_output=True)
        if args.keep:
            print(json.dumps({"kept": str(tmp)}))
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())

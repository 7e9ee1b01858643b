"""``roboart dashboard [RUN_DIR]`` and ``roboart audit RUN [--observation ID [--factor F]] [--web]``.

``roboart dashboard`` with no RUN_DIR opens the bundled sample: the run directory is
``~/.cache/roboart/sample-run-<key>``, one per install and example config (override with
``ROBOART_SAMPLE_RUN``), configured by
``core/data/example_run.toml`` over ``sample_data/``. The page is served at once and the factors
fill in as a background pipeline run finishes them (cached: a second start recomputes nothing).
Without ``sample_data/`` the dashboard still opens, with a message saying what is missing.

Both commands bind 127.0.0.1 unless ``--host`` says otherwise. Only the dashboard's own page may
drive it (a page elsewhere is refused on the websocket); ``--allow-origin ORIGIN`` names others.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
from pathlib import Path

from roboart.core.errors import RoboartError
from roboart.dashboard.sample import example_config_path, sample_data_dir, sample_run_dir
from roboart.layouts.audit import blueprint_for

from . import COMMON


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dashboard", parents=[COMMON], help="interactive red-teaming dashboard (viser)",
                       description="Serve the dashboard for a run directory (default: the bundled sample).")
    p.add_argument("run_dir", nargs="?", default=None, metavar="RUN_DIR",
                   help="a run directory made by `roboart run` (default: the bundled sample run)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; 0.0.0.0 exposes this machine to the network)")
    p.add_argument("--port", type=int, default=8080,
                   help="port (default 8080; 0: any free one); one already in use is an error")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="also let pages at ORIGIN (e.g. https://dash.example.org) drive the dashboard; only its "
                        "own address may by default (see dashboard/origin.py). Repeatable; for serving on "
                        "purpose with --host behind another name or a proxy")
    p.add_argument("--check", action="store_true",
                   help="open the run (default: the bundled sample) as the page would, print what it holds and "
                        "exit without serving; exit status 1 when the sample is not there")
    p.add_argument("--allow-frame-from", action="append", default=[], metavar="ORIGIN",
                   help="let pages at ORIGIN show the dashboard in a frame (Content-Security-Policy "
                        "frame-ancestors ORIGIN); by default no page may frame it. Repeatable")
    p.set_defaults(func=run_dashboard)

    a = sub.add_parser("audit", parents=[COMMON], help="open a run's audit recording in the Rerun viewer",
                       description="Open RUN/audit.rrd (written if missing) in the Rerun viewer with the default layout.")
    a.add_argument("run_dir", metavar="RUN", help="a run directory")
    a.add_argument("--observation", default=None, metavar="ID",
                   help="follow one edited observation: original -> candidates -> critic checks -> nearest S_nom -> "
                        "score against tau, on the `stage` timeline (RUN/audit-obs/ID.rrd, small)")
    a.add_argument("--factor", action="append", default=None, metavar="F",
                   help="with --observation: only this factor (repeatable; default: every factor that edited it)")
    a.add_argument("--web", action="store_true",
                   help="serve Rerun's web viewer from this machine instead of the native viewer (prints the URL "
                        "to open; never starts a browser here)")
    a.add_argument("--host", default="127.0.0.1",
                   help="address the viewer's servers bind (web page and gRPC; default 127.0.0.1)")
    a.add_argument("--port", type=int, default=9090, help="web viewer port (default 9090)")
    a.add_argument("--grpc-port", type=int, default=9876, help="the viewer's gRPC port (default 9876, Rerun's)")
    a.add_argument("--rewrite", action="store_true", help="re-write audit.rrd from the run store first")
    a.set_defaults(func=run_audit)


# --- the bundled sample (where it lives: roboart.dashboard.sample) ---------------------------
def load_sample_config():
    """(RunConfig, None) for the bundled sample, or (None, a message saying what is missing)."""
    cfg_path = example_config_path()
    data = sample_data_dir()
    if not (data / "observations" / "nominal").is_dir():
        return None, (f"The bundled sample is not there yet ({data}/observations/nominal is missing), "
                      f"so this run is empty. Make a run with 'roboart run CONFIG' and open it with "
                      f"'roboart dashboard RUN_DIR'.")
    if not cfg_path.is_file():
        return None, f"The sample configuration {cfg_path} is missing, so this run is empty."
    from roboart.core.config import RunConfig

    try:
        return RunConfig.load(cfg_path), None
    except RoboartError as exc:
        first_error = exc
    # the sample may be half there (e.g. policies trained, truth files not measured yet):
    # run what exists, with the paper's R_nom where no truth file says otherwise
    try:
        config = RunConfig.load(cfg_path, check_paths=False)
    except RoboartError:
        return None, f"The sample configuration cannot be used: {first_error}"
    missing = [str(p) for p in (config.observations.nominal, config.observations.val) if not Path(p).is_dir()]
    missing += [str(pc.params["path"]) for pc in config.policies
                if "path" in pc.params and not Path(pc.params["path"]).exists()]
    if missing:
        return None, f"The sample configuration cannot be used: {first_error}"
    config.truth = {k: v for k, v in config.truth.items() if Path(v).is_file()}
    defaulted = [pc.name for pc in config.policies
                 if pc.r_nom is None and config.scoring.r_nom is None and pc.name not in config.truth]
    note = (f"No truth file yet for {', '.join(defaulted)}: R_nom starts at {PAPER_R_NOM} (the paper's); "
            f"move the slider." if defaulted else "")
    return config, note or None


PAPER_R_NOM = 0.65  # the paper's nominal success rate (section 5): the sample's R_nom until its truth file exists


def sample_settings(pipe) -> None:
    """The sample's settings: the config's, and the paper's R_nom for a policy whose truth file is
    not measured yet (named as its source, so the page and the stored settings say so)."""
    settings = pipe.settings
    for name, st in settings.policies.items():
        if st.r_nom is None:
            settings = settings.with_policy(st.override(
                {"r_nom": "the paper's R_nom (section 5): the sample has no truth file yet"}, r_nom=PAPER_R_NOM))
    pipe.settings = settings


def load_published(data: Path) -> dict:
    """policy -> the published experiment's summary (sample_data/experiment/summary.json), which the
    README quotes; {} when it is missing or unreadable (the page then compares with nothing)."""
    import json

    try:
        policies = json.loads((data / "experiment" / "summary.json").read_text()).get("policies")
    except (OSError, ValueError, AttributeError):
        return {}
    return {k: v for k, v in policies.items() if isinstance(v, dict)} if isinstance(policies, dict) else {}


def open_sample(quiet: bool = True, fill: bool = True):
    """A DashboardModel on the sample run (and, with ``fill``, a background job per missing factor).

    An empty sample run is first seeded from the bundled snapshot of the sample's results
    (``roboart.dashboard.snapshot``), so that every factor's predictions show at once."""
    from roboart.core.runstore import RunStore
    from roboart.dashboard import snapshot
    from roboart.dashboard.model import DashboardModel

    store = RunStore.open(sample_run_dir())
    config, message = load_sample_config()
    seeded = None if config is None else snapshot.seed(store, config, snapshot.default_path(sample_data_dir()))
    model = DashboardModel(store, message=" ".join(m for m in (message, seeded) if m))
    model.sample_config = config
    model.published = load_published(sample_data_dir())
    model.sample_note = message if config is not None else None
    model.snapshot_note = seeded
    if config is not None and fill:
        fill_in_background(model, config, quiet=quiet)
    return model


FILL_WAITS_FOR_PAGE_S = 20.0  # at most: without a browser, the fill starts after this long


def fill_in_background(model, config, quiet: bool = True) -> None:
    """Queue the pipeline factor by factor, so that each factor appears as soon as it is done."""
    from roboart.core.run import Run

    pipe = Run.open(config, model.store, quiet=quiet, audit_layout=blueprint_for)
    sample_settings(pipe)
    model.job_fn = lambda m, factor, on_progress: pipe.run_factor(factor, on_progress=on_progress)
    names = config.factors.names or pipe.library.names
    scored = [n for n in names if model.policies and all(n in d.factors for d in model.policies.values())]
    edited = set(model.store.edited_factors())  # a factor seeded from the snapshot has scores, no edits yet
    todo = [n for n in names if n not in scored or n not in edited]
    if not todo:
        return

    def note(left: int) -> str:  # the page's message follows the fill: how many factors are still to come
        return " ".join(m for m in (getattr(model, "snapshot_note", None),
                                    f"Filling in the sample run in the background ({left} of {len(todo)} "
                                    f"factor(s) still to compute; cached results are reused).") if m)

    model.message = note(len(todo))

    def work(name):
        def job(on_progress):
            # the first paint first: a fill imports torch and embeds, which slows a page still loading
            if not model.page_served.wait(FILL_WAITS_FOR_PAGE_S):
                model.page_served.set()  # no browser came: the next jobs need not wait either
            pipe.run([name], on_progress=on_progress)
            if pipe.audit:  # the run re-wrote audit.rrd: its outcome goes on the page
                model.note_audit(pipe.audit_error)
            if name == todo[-1]:  # models loaded, workers started: a typed prompt pays for its edits only
                pipe.warm()
        return job

    def done_cb(_status):
        model.reload()
        left = sum(j.state in ("queued", "running") for j in model.jobs.jobs.values()) - 1  # not this one
        model.message = note(left) if left > 0 else (getattr(model, "sample_note", None) or "")
        model.dirty.mark("status")

    from roboart.dashboard.jobs import BACKGROUND

    for n in todo:  # behind anything the user asks for meanwhile (a typed prompt goes first)
        model.jobs.submit(n, work(n), on_done=done_cb, priority=BACKGROUND)


# --- handlers --------------------------------------------------------------------------------
def _open_run_dir(path: str):
    from roboart.core.runstore import RunStore

    p = Path(path).expanduser()
    if not p.is_dir():
        raise RoboartError(f"{p}: no such run directory (make one with `roboart run CONFIG`)")
    if not (p / "run.sqlite").is_file():
        raise RoboartError(f"{p}: not a run directory (no run.sqlite; make one with `roboart run CONFIG`)")
    return RunStore.open(p)


def check_dashboard(args: argparse.Namespace) -> int:
    """``roboart dashboard --check``: the page's loading path (the sample's config, snapshot and run
    store, or RUN_DIR's store), printed, with nothing served or computed."""
    from roboart.dashboard.model import DashboardModel

    if args.run_dir is None:
        model = open_sample(quiet=True, fill=False)
        print(f"sample data: {sample_data_dir()}\nsample config: {example_config_path()}\n"
              f"sample run: {model.store.root}")
    else:
        model = DashboardModel(_open_run_dir(args.run_dir))
        print(f"run: {model.store.root}")
    for name, d in model.policies.items():
        r_nom = "unknown" if d.r_nom is None else f"{d.r_nom:g}"
        print(f"policy {name}: {len(d.factors)} factor(s) scored, k={d.k}, R_nom={r_nom} ({d.r_nom_source})")
    if model.message:
        print(model.message)
    return 1 if args.run_dir is None and getattr(model, "sample_config", None) is None else 0


def run_dashboard(args: argparse.Namespace) -> int:
    if getattr(args, "check", False):
        return check_dashboard(args)
    from roboart.dashboard.app import serve
    from roboart.dashboard.model import DashboardModel
    from roboart.dashboard.origin import check_origins

    check_origins(args.allow_origin)  # before the run is opened
    check_origins(args.allow_frame_from, option="--allow-frame-from")
    if args.run_dir is None:
        def make():
            return open_sample(quiet=True, fill=False)
    else:
        store = _open_run_dir(args.run_dir)  # a missing or unreadable run: one line, before serving

        def make():
            return DashboardModel(store)
    try:  # the page is served first, the run read while the browser loads it (and before the heavy imports)
        app = serve(make, host=args.host, port=args.port, block=False, allow_origins=args.allow_origin,
                    allow_frame_from=args.allow_frame_from)
    except OSError as exc:
        raise RoboartError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
    model = app.model
    if args.run_dir is None:
        if model.sample_config is not None:
            fill_in_background(model, model.sample_config, quiet=True)
    else:
        attach_pipeline(model)
    model.dirty.mark("status", "factors")
    _sigterm_as_interrupt()
    app.wait()  # Ctrl+C (or SIGTERM): pending threshold changes and the audit are written first
    return 0


def _sigterm_as_interrupt() -> None:
    import signal
    import threading

    def handler(_signum, _frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


def attach_pipeline(model) -> None:
    """Let the dashboard run new factors with the run's own configuration (when it is usable)."""
    try:
        from roboart.core.config import RunConfig
        from roboart.core.run import Run

        config = RunConfig.from_json(model.store.config)
        pipe = Run.open(config, model.store, quiet=True, audit_layout=blueprint_for)
    except Exception as exc:  # a run without a usable config can still be reviewed
        model.message = f"This run's configuration cannot run new factors here ({exc}); review works."
        return
    model.job_fn = lambda m, factor, on_progress: pipe.run_factor(factor, on_progress=on_progress)


def _has_display() -> bool:
    """Whether a native window can open here (Linux/BSD need an X11 or Wayland display)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def audit_viewer_command(path: Path, web: bool, host: str, port: int, grpc_port: int) -> list[str]:
    """The Rerun viewer's command line. Both viewers host a gRPC server (the native one for SDKs
    that connect to it, the web one to stream the file to the page); Rerun binds it to 0.0.0.0
    unless told, so it always gets ``--bind`` (127.0.0.1 by default)."""
    cmd = [sys.executable, "-m", "rerun", str(path), "--bind", host, "--port", str(grpc_port)]
    if web:  # --serve-web hosts the page and streams the file; --web-viewer would also open a browser here
        cmd += ["--serve-web", "--web-viewer-port", str(port)]
    return cmd


def audit_url(host: str, port: int, grpc_port: int) -> str:
    """The web viewer's address, with the recording's gRPC stream to load."""
    from urllib.parse import quote

    return f"http://{host}:{port}?url={quote(f'rerun+http://{host}:{grpc_port}/proxy', safe='')}"


def _observation_recording(store, args) -> Path:
    """RUN/audit-obs/<ID>.rrd: one observation's stages (written afresh: it takes a second)."""
    from roboart.core.audit import audit_failure
    from roboart.core.observation_audit import write_observation_recording
    from roboart.layouts.audit import observation_blueprint_for

    obs = args.observation
    if store.observation("edit", obs) is None:
        known = store.observation_ids("edit")
        raise RoboartError(f"{obs!r} is not an edited observation of {store.root} (it has {len(known)}, e.g. "
                           f"{', '.join(known[:3]) or 'none'})")
    names = [f.name for f in store.factors()]
    for f in args.factor or ():
        if f not in names:
            raise RoboartError(f"{f!r} is not a factor of {store.root} (it has: {', '.join(names) or 'none'})")
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in obs)
    path = store.root / "audit-obs" / f"{safe}.rrd"
    try:
        path, counts = write_observation_recording(store, path, obs, args.factor,
                                                   blueprint=observation_blueprint_for(store, obs, args.factor))
    except Exception as exc:
        raise RoboartError(f"cannot write the audit recording {path}: {audit_failure(exc)}") from None
    if not args.quiet:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB: " +
              ", ".join(f"{n} {stage}" for stage, n in counts.items()) + ")")
    return path


def run_audit(args: argparse.Namespace) -> int:
    from roboart.core.audit import audit_failure, write_run_recording

    store = _open_run_dir(args.run_dir)
    path = store.root / "audit.rrd"
    if args.factor and not args.observation:
        raise RoboartError("--factor needs --observation ID (the run's recording has every factor)")
    if not args.web and not _has_display():
        raise RoboartError("no display here (DISPLAY / WAYLAND_DISPLAY are unset), so the native Rerun viewer "
                           f"cannot open; serve it to a browser instead: roboart audit {args.run_dir} --web")
    if args.observation:
        path = _observation_recording(store, args)
    elif args.rewrite or not path.is_file():
        try:
            write_run_recording(store, path, blueprint=blueprint_for(store))
        except Exception as exc:
            raise RoboartError(f"cannot write the audit recording {path}: {audit_failure(exc)}") from None
        if not args.quiet:
            print(f"wrote {path}")
    cmd = audit_viewer_command(path, args.web, args.host, args.port, args.grpc_port)
    if args.web:  # the URL, also under --quiet: nothing opens a browser on this machine
        print(f"serving the Rerun web viewer: open {audit_url(args.host, args.port, args.grpc_port)} "
              f"(Ctrl+C to stop)", flush=True)
    _sigterm_as_interrupt()
    try:
        proc = subprocess.Popen(cmd, start_new_session=True)  # its own group: `python -m rerun` forks the viewer
    except OSError as exc:
        raise RoboartError(f"cannot start the Rerun viewer ({exc}); open {path} with `rerun {path}`") from None
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        _stop_group(proc)  # the viewer goes when we go (Ctrl+C or SIGTERM)


def _stop_group(proc) -> None:
    import signal

    pid = getattr(proc, "pid", None)
    if pid is None:
        return
    try:
        os.killpg(pid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError):
        return
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGKILL)

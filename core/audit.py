"""The audit recording of a run: a Rerun ``.rrd`` with one timeline per edited observation.

``write_run_recording(store, path)`` reads a run store and writes everything a reviewer needs to
audit a prediction, through an explicit ``rr.RecordingStream`` (never Rerun's global one):

- per edited observation its original (``/observations/<obs>/<camera>``, stage 0), and per
  observation x factor x camera, on the sequence timeline ``stage``: the candidates (1), the
  critic's (or a human's) decision with its reasoning and the chosen candidate (2), and per
  policy the embedding (3), the anomaly score (4) and the flag (5); the sequence timeline
  ``observation`` is the observation's index in the edited set;
- human overrides at their time stamps, on the timestamp timeline ``time``;
- the threshold history (R_nom and tau per policy) on ``time``;
- the run configuration, factor prompts and latest predictions as static documents.

The entity tree and the default viewer layout (passed in by the front ends, never imported
here) are documented in ``roboart.layouts.audit``. One
function logs each entity subtree. Originals are the run store's PNG blobs as they are; the
candidates of an edit are one JPEG strip, cached in ``RUN/audit-cache/`` so that a re-write
re-encodes nothing. The file is written to a temporary name and renamed, so a reader sees the
old or the new recording, never a half-written one. API keys never enter the run store, hence
never the recording. Rerun is imported inside the functions (``roboart --help`` stays fast).
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import threading
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .audit_images import CHOSEN_SIDE
from .audit_images import strip as _strip
from .audit_images import thumb as _thumb

APP_ID = "roboart"
EMBEDDING_DIMS_SHOWN = 64  # a bar chart of the first dims: enough to see a change, small on disk


def _part(name: str) -> str:
    import rerun as rr

    return rr.escape_entity_path_part(str(name))


def _ts(iso: str | None) -> float | None:
    if not iso:
        return None
    try:
        return _dt.datetime.fromisoformat(iso).timestamp()
    except ValueError:
        return None


def _png(store: Any, blob: str | None) -> Any | None:
    import rerun as rr

    if not blob:
        return None
    path = store.blob_path(blob)
    if not path.is_file():
        return None
    return rr.EncodedImage(contents=path.read_bytes(), media_type="image/png")


def _at(rec: Any, *, stage: int | None = None, observation: int | None = None, time: float | None = None) -> None:
    rec.reset_time()
    if stage is not None:
        rec.set_time("stage", sequence=stage)
    if observation is not None:
        rec.set_time("observation", sequence=observation)
    if time is not None:
        rec.set_time("time", timestamp=time)


# --- one function per entity subtree ----------------------------------------------------------
def log_run(rec: Any, store: Any) -> None:
    """/run/config: the exact configuration (static)."""
    import rerun as rr

    text = json.dumps(store.config or {}, indent=2, sort_keys=True, default=str)
    rec.log("run/config", rr.TextDocument(f"```json\n{text}\n```", media_type="text/markdown"), static=True)


def log_factors(rec: Any, store: Any) -> None:
    """/factors/<factor>/prompt/<camera> and /factors/<factor>/instruction (static)."""
    import rerun as rr

    for f in store.factors():
        base = f"factors/{_part(f.name)}"
        for cam, prompt in f.prompts.items():
            rec.log(f"{base}/prompt/{_part(cam)}", rr.TextDocument(prompt), static=True)
        rec.log(f"{base}/instruction", rr.TextDocument(f"[{f.kind}] {f.instruction}"), static=True)


def _policy_tables(store: Any) -> dict[str, dict[str, Any]]:
    """Per policy: tau (latest threshold), and per set the scores and embeddings by obs id."""
    out: dict[str, dict[str, Any]] = {}
    for p in store.policies():
        th = store.thresholds(p)
        tau = th[-1]["tau"] if th else None
        if tau is None:
            pred = store.latest_predictions(p) or {}
            tau = math.inf if pred.get("tau_infinite") else pred.get("tau")
        out[p] = {"tau": tau, "scores": {}, "embeddings": {}}
        for f in store.factors():
            sc = store.scores(p, f.name)
            if sc is not None:
                out[p]["scores"][f.name] = dict(zip(sc[0], np.asarray(sc[1], dtype=float).tolist()))
            try:
                ids, emb = store.embeddings(p, f.name)
                out[p]["embeddings"][f.name] = (ids, emb)
            except Exception:
                pass
    return out


def log_observations(rec: Any, store: Any) -> int:
    """/observations/<obs>/<camera>: each edited observation's original, once (stage 0)."""
    n = 0
    for i, obs in enumerate(store.observation_ids("edit")):
        rec_obs = store.observation("edit", obs) or {"images": {}}
        for cam, blob in rec_obs["images"].items():
            img = _png(store, blob)
            if img is not None:
                _at(rec, stage=0, observation=i)
                rec.log(f"observations/{_part(obs)}/{_part(cam)}", img)
                n += 1
    return n


def _factor_cells(store: Any, factor: str, cells: dict[str, Any] | None) -> dict[tuple[str, str], Any]:
    """(obs_id, camera) -> (candidates, critic decision, effective decision) of a factor's edited cells."""
    return cells[factor] if cells is not None and factor in cells else store.factor_cells(factor)


def log_edits(rec: Any, store: Any, tables: dict[str, dict[str, Any]] | None = None,
              candidates: str = "all", cells: dict[str, Any] | None = None) -> int:
    """/edits/<factor>/<obs>/...: the per-observation timelines (stages 1..5). Returns cells logged.

    ``candidates``: "all" logs every candidate (one strip image per edit, left to right in index
    order), "chosen" only the kept one (smaller recordings). ``cells``: each factor's
    ``store.factor_cells`` where read already.
    """
    import rerun as rr

    tables = _policy_tables(store) if tables is None else tables
    cameras = list((store.config or {}).get("cameras") or [])
    obs_ids = store.observation_ids("edit")
    n_cells = 0
    for f in store.factors():
        cams = cameras or list(f.prompts)
        emb_rows = {p: ({o: i for i, o in enumerate(t["embeddings"][f.name][0])} if f.name in t["embeddings"] else {})
                    for p, t in tables.items()}
        found = _factor_cells(store, f.name, cells)
        for i, obs in enumerate(obs_ids):
            base = f"edits/{_part(f.name)}/{_part(obs)}"
            logged_any = False
            for cam in cams:
                cands, dec, eff = found.get((obs, cam), ([], None, None))
                if not cands:
                    continue
                logged_any = True
                n_cells += 1
                cbase = f"{base}/{_part(cam)}"
                _at(rec, stage=1, observation=i)
                if candidates == "all":  # one image: the candidates left to right, index order
                    im = _strip(store, [blob for _idx, blob, _p in sorted(cands)])
                    if im is not None:
                        rec.log(f"{cbase}/candidates", im)
                _at(rec, stage=2, observation=i)
                if dec is not None:
                    verdict = f"accepted, candidate {dec.best}" if dec.accepted else "rejected all candidates"
                    rec.log(f"{cbase}/decision", rr.TextDocument(
                        f"**{dec.source}**: {verdict}\n\n{dec.reasoning}", media_type="text/markdown"))
                if eff is not None and eff.accepted and eff.best is not None:
                    blob = next((b for idx, b, _ in cands if idx == eff.best), None)
                    im = _thumb(store, blob, side=CHOSEN_SIDE)  # full size (small images), JPEG
                    if im is not None:
                        rec.log(f"{cbase}/chosen", im)
            if not logged_any:
                continue
            for p, t in tables.items():
                score = t["scores"].get(f.name, {}).get(obs)
                row = emb_rows[p].get(obs)
                if row is not None:
                    vec = np.asarray(t["embeddings"][f.name][1][row], dtype=np.float32)
                    _at(rec, stage=3, observation=i)
                    rec.log(f"{base}/embedding/{_part(p)}", rr.BarChart(vec[:EMBEDDING_DIMS_SHOWN]))
                if score is None:
                    continue
                _at(rec, stage=4, observation=i)
                rec.log(f"{base}/score/{_part(p)}", rr.Scalars(float(score)))
                tau = t["tau"]
                if tau is not None:
                    flagged = float(score) > float(tau)
                    _at(rec, stage=5, observation=i)
                    rec.log(f"{base}/flag/{_part(p)}", rr.TextLog(
                        f"{p}: {'ANOMALOUS' if flagged else 'nominal'} (score {score:.4f} "
                        f"{'>' if flagged else '<='} tau {float(tau):.4f})",
                        level="WARN" if flagged else "INFO"))
    return n_cells


def log_overview(rec: Any, store: Any, tables: dict[str, dict[str, Any]] | None = None,
                 cells: dict[str, Any] | None = None) -> int:
    """/overview/<factor>/<camera> (kept edit) and /overview/<factor>/score/<policy>, on the
    ``observation`` timeline only: scrub through a factor's observations in one view."""
    import rerun as rr

    tables = _policy_tables(store) if tables is None else tables
    obs_ids = store.observation_ids("edit")
    n = 0
    for f in store.factors():
        fbase = f"overview/{_part(f.name)}"
        found = _factor_cells(store, f.name, cells)
        for i, obs in enumerate(obs_ids):
            logged = False
            for cam in f.prompts:
                cands, _dec, eff = found.get((obs, cam), ([], None, None))
                if eff is None or not eff.accepted or eff.best is None:
                    continue
                blob = next((b for idx, b, _ in cands if idx == eff.best), None)
                im = _thumb(store, blob)
                if im is not None:
                    _at(rec, observation=i)
                    rec.log(f"{fbase}/{_part(cam)}", im)
                    logged = True
            for p, t in tables.items():
                score = t["scores"].get(f.name, {}).get(obs)
                if score is not None:
                    _at(rec, observation=i)
                    rec.log(f"{fbase}/score/{_part(p)}", rr.Scalars(float(score)))
                    logged = True
            n += logged
    return n


def log_overrides(rec: Any, store: Any) -> int:
    """/edits/<factor>/<obs>/<camera>/override: every human override at its time stamp."""
    import rerun as rr

    obs_index = {o: i for i, o in enumerate(store.observation_ids("edit"))}
    rows = store.overrides()
    for r in rows:
        base = f"edits/{_part(r['factor'])}/{_part(r['obs_id'])}/{_part(r['camera'])}"
        verdict = f"accepted candidate {r['best']}" if r["accepted"] else "rejected all candidates"
        _at(rec, time=_ts(r.get("created_at")), observation=obs_index.get(r["obs_id"]))
        rec.log(f"{base}/override", rr.TextLog(f"human override: {verdict} ({r.get('reason') or ''})".strip(),
                                               level="WARN"))
        rec.log(f"{base}/decision", rr.TextDocument(
            f"**human** (override at {r.get('created_at')}): {verdict}\n\n{r.get('reason') or ''}",
            media_type="text/markdown"))
    return len(rows)


def log_thresholds(rec: Any, store: Any) -> int:
    """/thresholds/<policy>/{tau,r_nom,log}: the threshold history on the ``time`` timeline."""
    import rerun as rr

    n = 0
    for p in store.policies():
        for r in store.thresholds(p):
            _at(rec, time=_ts(r.get("created_at")))
            base = f"thresholds/{_part(p)}"
            rec.log(f"{base}/r_nom", rr.Scalars(float(r["r_nom"])))
            if r["tau"] is not None and math.isfinite(r["tau"]):
                rec.log(f"{base}/tau", rr.Scalars(float(r["tau"])))
            rec.log(f"{base}/log", rr.TextLog(
                f"{r.get('source', '')}: R_nom {r['r_nom']:.3f} -> tau {r['tau']} "
                f"({r.get('threshold')}, k {r.get('k')}, |S_nom| {r.get('n_nom')}, n_val {r.get('n_val')})"))
            n += 1
    return n


def log_predictions(rec: Any, store: Any) -> None:
    """/predictions/<policy>: the latest predictions as a Markdown table (static)."""
    import rerun as rr

    for p in store.policies():
        pred = store.latest_predictions(p)
        if not pred:
            continue
        lines = [f"tau = {pred.get('tau')}, R_nom = {pred.get('r_nom')}", "",
                 "| rank | factor | predicted success | interval | n |", "|---|---|---|---|---|"]
        for rank, name in enumerate(pred.get("ranking", []), 1):
            fp = pred["factors"][name]
            lines.append(f"| {rank} | {name} | {fp.get('predicted_success')} | "
                         f"[{fp.get('ci_low')}, {fp.get('ci_high')}] | {fp.get('n')} |")
        rec.log(f"predictions/{_part(p)}", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)


def audit_failure(exc: BaseException) -> str:
    """One line saying why the recording could not be written, naming the installed rerun-sdk
    (the usual cause is a rerun-sdk outside the tested range; see pyproject.toml)."""
    if isinstance(exc, ImportError) and (getattr(exc, "name", "") or "").split(".")[0] == "rerun":
        return "rerun-sdk is not installed (pip install -e . installs the tested version)"
    try:
        from importlib.metadata import version

        installed = f" (rerun-sdk {version('rerun-sdk')})"
    except Exception:
        installed = ""
    text = (str(exc).strip().splitlines() or [""])[0]
    return f"{type(exc).__name__}: {text}{installed}" if text else f"{type(exc).__name__}{installed}"


@contextlib.contextmanager
def saved_recording(path: str | os.PathLike, recording_id: str, blueprint: Any | None = None) -> Iterator[Any]:
    """A ``RecordingStream`` that saves to ``path`` atomically: written under a temporary name beside
    it (one a killed writer leaves is removed by the next run, core/runstore.py), renamed once every
    entity is logged and flushed; nothing at ``path`` changes when the logging fails."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id, send_properties=False)
    try:
        rec.save(tmp, default_blueprint=blueprint)
        yield rec
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_run_recording(store: Any, path: str | os.PathLike, candidates: str = "all",
                        blueprint: Any | None = None) -> Path:
    """Write the run's audit recording to ``path`` (atomically); returns the path.

    ``blueprint``: the viewer layout stored with the recording as its default (a front end passes
    ``roboart.layouts.audit.blueprint_for(store)``); None leaves the layout to the viewer.
    """
    with saved_recording(path, f"run-{store.root.name}", blueprint) as rec:
        log_run(rec, store)
        log_factors(rec, store)
        log_observations(rec, store)
        tables = _policy_tables(store)
        cells = {f.name: store.factor_cells(f.name) for f in store.factors()}
        log_edits(rec, store, tables, candidates=candidates, cells=cells)
        log_overview(rec, store, tables, cells=cells)
        log_overrides(rec, store)
        log_thresholds(rec, store)
        log_predictions(rec, store)
    return Path(path)

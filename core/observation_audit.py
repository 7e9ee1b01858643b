"""One observation's audit recording (``roboart audit RUN --observation ID [--factor F]``): the
observation followed stage by stage on the ``stage`` timeline, small enough (encoded images,
candidate thumbnails) to load in Rerun's web viewer at once.

Stages (the layout is ``roboart.layouts.audit.observation_blueprint``): 0 the original, 1 each
candidate, 2 the critic's checks and the kept candidate, 3 the nearest S_nom observations per
policy, 4 the score against τ. The images, thumbnails and time helpers are ``core/audit.py``'s.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .audit import _at, _part, _png, _policy_tables, _thumb, saved_recording

OBS_STAGES = ("original", "candidates", "checks", "neighbours", "score")
NEIGHBOUR_SIDE = 96  # the nearest S_nom observations, as JPEG thumbnails


def _checks_markdown(dec: Any, n_candidates: int) -> str:
    """The critic's verdict and, per candidate, its checks (measured value, limit, pass) as Markdown."""
    if dec is None:
        return "No decision yet (the critic has not judged these candidates)."
    verdict = f"keeps candidate {dec.best}" if dec.accepted else "rejects every candidate"
    lines = [f"**{dec.source}** {verdict}.", ""]
    if dec.checks:
        for i, rows in enumerate(dec.checks):
            ok = all(bool(c.get("passed")) for c in rows)
            lines += [f"**candidate {i}**: {'passes' if ok else 'fails'}" + (" (chosen)" if dec.best == i and dec.accepted
                                                                               else ""), "",
                      "| check | value | limit | |", "|---|---:|---|---|"]
            lines += [f"| {c.get('name')} | {c.get('value')} | {c.get('op', '')} {c.get('limit')} | "
                      f"{'pass' if c.get('passed') else 'FAIL'} |" for c in rows]
            lines.append("")
    elif dec.reasoning:
        lines += ["Reasoning (a critic that answers in text):", "", str(dec.reasoning)]
    return "\n".join(lines)


def _nearest(store: Any, policy: str, vector: np.ndarray, k: int) -> tuple[list[str], list[float]]:
    """The k nearest S_nom observations of one embedding under ``policy`` (cosine distance), as scored."""
    from .scoring import KNNScorer

    try:
        ids, nominal = store.embeddings(policy, "nominal")
    except Exception:
        return [], []
    th = store.thresholds(policy)
    n_nom = th[-1].get("n_nom") if th else None
    seed = int(((store.config or {}).get("scoring") or {}).get("seed") or 0)
    metric = "euclidean" if th and th[-1].get("score") == "knn-euclidean" else "cosine"
    scorer = KNNScorer(k=1, metric=metric, n_nom=n_nom, seed=seed).fit(np.asarray(nominal, np.float32))
    dist, idx = scorer.kneighbors(np.asarray(vector, np.float32).reshape(1, -1), min(k, len(ids)))
    return [ids[int(i)] for i in np.asarray(idx).reshape(-1)], [float(d) for d in np.asarray(dist).reshape(-1)]


def log_observation(rec: Any, store: Any, obs_id: str, factors: list[str] | None = None) -> dict[str, int]:
    """One observation's audit on the ``stage`` timeline, every stage of every factor:

    - 0 ``/observations/<obs>/<camera>``: the original (the store's PNG, as it is);
    - 1 ``/edits/<factor>/<obs>/<camera>/candidates/<i>``: each candidate, a JPEG thumbnail;
    - 2 ``/edits/<factor>/<obs>/<camera>/checks`` (the critic's verdict, per candidate its checks)
      and ``.../chosen`` (the kept candidate, JPEG);
    - 3 ``/edits/<factor>/<obs>/neighbours/<policy>/<rank>`` (the nearest S_nom observation's
      first camera, JPEG) and ``.../neighbours/<policy>/list`` (ids and distances);
    - 4 ``/edits/<factor>/<obs>/score/<policy>`` and ``.../tau/<policy>`` (Scalars) and
      ``.../verdict/<policy>`` (score against τ in words).

    Each entity is logged once, so at the end of the timeline (where the viewer puts its cursor)
    every stage is on screen. Returns counts per stage (for the caller's line)."""
    import rerun as rr

    counts = {s: 0 for s in OBS_STAGES}
    record = store.observation("edit", obs_id)
    if record is None:
        raise KeyError(obs_id)
    _at(rec, stage=0)
    for cam, blob in record["images"].items():
        img = _png(store, blob)
        if img is not None:
            rec.log(f"observations/{_part(obs_id)}/{_part(cam)}", img)
            counts["original"] += 1
    tables = _policy_tables(store)
    names = factors or [f.name for f in store.factors()]
    for factor in names:
        f = store.factor(factor)
        if f is None:
            continue
        base = f"edits/{_part(factor)}/{_part(obs_id)}"
        edited = False
        for cam in f.prompts:
            cands = store.candidates(obs_id, factor, cam)
            if not cands:
                continue
            edited = True
            cbase = f"{base}/{_part(cam)}"
            _at(rec, stage=1)
            for idx, blob, _p in sorted(cands):
                im = _thumb(store, blob)
                if im is not None:
                    rec.log(f"{cbase}/candidates/{idx}", im)
                    counts["candidates"] += 1
            _at(rec, stage=2)
            dec = store.effective_decision(obs_id, factor, cam)
            critic = store.critic_decision(obs_id, factor, cam)
            text = _checks_markdown(critic, len(cands))
            if dec is not None and dec.source == "human":
                text = (f"**human override**: {'keeps candidate ' + str(dec.best) if dec.accepted else 'rejects every candidate'}"
                        f" ({dec.reasoning})\n\n") + text
            rec.log(f"{cbase}/checks", rr.TextDocument(text, media_type="text/markdown"))
            counts["checks"] += 1
            if dec is not None and dec.accepted and dec.best is not None:
                blob = next((b for i, b, _ in cands if i == dec.best), None)
                im = _thumb(store, blob, side=256)
                if im is not None:
                    rec.log(f"{cbase}/chosen", im)
        if not edited:
            continue
        for p, t in tables.items():
            emb = t["embeddings"].get(factor)
            row = None if emb is None else {o: i for i, o in enumerate(emb[0])}.get(obs_id)
            if row is not None:
                k = int((store.thresholds(p) or [{}])[-1].get("k") or 5)
                ids, dists = _nearest(store, p, emb[1][row], k)
                _at(rec, stage=3)
                for rank, (nid, d) in enumerate(zip(ids, dists), 1):
                    nrec = store.observation("nominal", nid) or {"images": {}}
                    blob = next(iter(nrec["images"].values()), None)
                    im = _thumb(store, blob, side=NEIGHBOUR_SIDE)
                    if im is not None:
                        rec.log(f"{base}/neighbours/{_part(p)}/{rank}", im)
                rec.log(f"{base}/neighbours/{_part(p)}/list", rr.TextDocument(
                    "\n".join(f"{r}. {nid}: distance {d:.4g}" for r, (nid, d) in enumerate(zip(ids, dists), 1))
                    or "no S_nom embeddings"))
                counts["neighbours"] += len(ids)
            score = t["scores"].get(factor, {}).get(obs_id)
            if score is None:
                continue
            _at(rec, stage=4)
            rec.log(f"{base}/score/{_part(p)}", rr.Scalars(float(score)))
            tau = t["tau"]
            if tau is not None and math.isfinite(float(tau)):
                rec.log(f"{base}/tau/{_part(p)}", rr.Scalars(float(tau)))
                flagged = float(score) > float(tau)
                words = (f"{p}: score {score:.4g} {'>' if flagged else '<='} tau {float(tau):.4g}: "
                         f"{'ANOMALOUS (counts against the predicted success)' if flagged else 'nominal-looking'}")
            else:
                words = f"{p}: score {score:.4g}, tau = +inf (nothing is flagged)"
            rec.log(f"{base}/verdict/{_part(p)}", rr.TextDocument(words))
            counts["score"] += 1
    return counts


def write_observation_recording(store: Any, path: str | os.PathLike, obs_id: str, factors: list[str] | None = None,
                                blueprint: Any | None = None) -> tuple[Path, dict[str, int]]:
    """One observation's audit recording (:func:`log_observation`) at ``path``, atomically; small
    (encoded images, thumbnails): it loads in Rerun's web viewer at once. Returns (path, counts)."""
    with saved_recording(path, f"run-{store.root.name}-{obs_id}", blueprint) as rec:
        counts = log_observation(rec, store, obs_id, factors)
    return Path(path), counts

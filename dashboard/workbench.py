"""The review workbench: what the main view shows of the observation under review, as plain data
(:func:`review_view`) and as one HTML element (:func:`render_html`), both testable without a browser.

The view, top to bottom: where the item stands in the queue and why it is there; the factor's
predicted success per policy (it moves when a decision is re-scored); both cameras side by side,
the original above the kept edit, 384 px each (the 96 px renders upscaled by the browser with
nearest-neighbour sampling, ``image-rendering: pixelated``, so no pixel is blurred or invented);
beside them each policy's score as a bar against τ and the k nearest S_nom observations with their
cosine distances; below, the candidates of both cameras in one strip; then the verdict per camera:
the critic's decision and the human one with who and when, and one table per candidate with one
row per critic check (measured value, limit, pass / fail) or, for a critic that answers in text
only, its reasoning.

Why HTML (``gui.add_html``) and not ``gui.add_image`` or ``scene.add_image``: one element lays out
images, captions, bars and tables side by side at exact CSS sizes (viser stacks GUI elements one
per row, and scene images move with the 3-D camera); the browser upscales the PNGs this process
sends at their own size (a 96 px PNG, not a 384 px one). Every text from outside goes through
:func:`~roboart.dashboard.text.html_text`, every image through :func:`~roboart.dashboard.text.html_image`.
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Any, Callable

import numpy as np

from .text import html_image, html_text

BIG_PX = 384  # original and kept edit, per camera
THUMB_PX = 112  # candidates
NEIGHBOUR_PX = 56  # nominal neighbours
KEPT, HUMAN, FAIL = "#28aa3c", "#e67800", "#c8283c"

CSS = f"""<style>
.rbw {{ font-size: 13px; line-height: 1.35; color: #222; padding-right: 10px;
  max-height: calc(100vh - 240px); overflow-y: auto; }}  /* Decide / Keep stay in view while reading */
.rbw-fates {{ font-size: 12px; color: #444; margin-bottom: 4px; }}
.rbw-img {{ image-rendering: pixelated; display: block; width: 100%; height: auto; background: #eee; }}
.rbw-head {{ font-size: 14px; margin: 2px 0 4px; }}
.rbw-sub {{ color: #555; margin-bottom: 8px; }}
.rbw-main {{ display: flex; gap: 14px; align-items: flex-start; }}
.rbw-grid {{ display: grid; grid-template-columns: repeat(2, minmax(0, {BIG_PX}px)); gap: 6px 10px;
  flex: 0 1 auto; min-width: 0; }}
.rbw-fig {{ margin: 0; }}
.rbw-fig figcaption {{ font-size: 12px; color: #444; margin-top: 2px; white-space: nowrap; overflow: hidden;
  text-overflow: ellipsis; }}
.rbw-frame {{ border: 3px solid transparent; border-radius: 3px; }}
.rbw-none {{ aspect-ratio: 1; display: flex; align-items: center; justify-content: center; text-align: center;
  background: #f3f3f3; color: #777; border: 1px dashed #bbb; padding: 8px; }}
.rbw-focus {{ outline: 2px solid #5b8def; outline-offset: 3px; border-radius: 3px; }}
.rbw-side {{ flex: 1 0 220px; min-width: 220px; }}
.rbw-h {{ font-weight: 600; margin: 10px 0 4px; }}
.rbw-side .rbw-h:first-child {{ margin-top: 0; }}
.rbw-bar {{ position: relative; height: 12px; border-radius: 6px; margin: 3px 0 2px;
  background: linear-gradient(90deg, #d9efdd 0 var(--tau), #f6d6da var(--tau) 100%); }}
.rbw-tau {{ position: absolute; top: -3px; bottom: -3px; width: 2px; background: #333; }}
.rbw-dot {{ position: absolute; top: 1px; width: 10px; height: 10px; margin-left: -5px; border-radius: 50%;
  border: 1px solid #fff; }}
.rbw-score {{ margin-bottom: 8px; font-size: 12px; }}
.rbw-nb {{ display: flex; gap: 4px; align-items: center; margin-bottom: 4px; font-size: 12px; }}
.rbw-nb .rbw-img {{ width: {NEIGHBOUR_PX}px; }}
.rbw-strip {{ display: flex; flex-wrap: wrap; gap: 4px 22px; margin-top: 4px; }}
.rbw-cands {{ display: flex; gap: 6px; }}
.rbw-cand {{ width: {THUMB_PX}px; font-size: 11px; }}
.rbw-verdicts {{ display: grid; grid-template-columns: 1fr 1fr; gap: 16px; margin-top: 4px; }}
.rbw-dec {{ margin-bottom: 6px; }}
.rbw-human {{ color: {HUMAN}; font-weight: 600; }}
.rbw-t {{ border-collapse: collapse; width: 100%; margin-bottom: 8px; font-size: 12px; }}
.rbw-t caption {{ text-align: left; font-weight: 600; padding: 2px 0; }}
.rbw-t th, .rbw-t td {{ border-bottom: 1px solid #e4e4e4; padding: 2px 4px; text-align: left; }}
.rbw-t td.num {{ text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }}
.rbw-pass {{ color: {KEPT}; font-weight: 600; }}
.rbw-fail {{ color: {FAIL}; font-weight: 600; }}
.rbw-reason {{ white-space: pre-wrap; background: #f7f7f7; border-radius: 4px; padding: 6px; margin: 0 0 8px;
  font-family: inherit; font-size: 12px; }}
</style>"""


class PngCache:
    """PNG bytes of images the page shows, by a key (blob hash, or set/observation/camera); bounded."""

    def __init__(self, size: int = 512) -> None:
        self.size = size
        self._d: OrderedDict[Any, bytes] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Any, load: Callable[[], np.ndarray | None]) -> bytes | None:
        with self._lock:
            if key in self._d:
                self._d.move_to_end(key)
                return self._d[key]
        img = load()
        if img is None:
            return None
        from roboart.core.png import encode_png

        png = encode_png(np.asarray(img, np.uint8))
        with self._lock:
            self._d[key] = png
            while len(self._d) > self.size:
                self._d.popitem(last=False)
        return png


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        v = float(v)
    except (TypeError, ValueError):  # a critic's check value that is no number: shown as text
        return html_text(v)
    if math.isinf(v):
        return "+∞" if v > 0 else "−∞"
    if math.isnan(v):
        return "n/a"
    if v != 0 and (abs(v) < 10 ** -digits or abs(v) >= 10 ** 5):
        return f"{v:.{digits}g}"
    return f"{v:.{digits}f}"


def _sig(v: Any) -> str:
    """A score or τ with four significant digits (kNN cosine scores are often around 0.003)."""
    if v is None:
        return "–"
    v = float(v)
    return ("+∞" if v > 0 else "−∞") if math.isinf(v) else f"{v:.4g}"


def _when(ts: str | None) -> str:
    """An ISO time stamp as 'YYYY-MM-DD HH:MM:SS' (UTC, as recorded)."""
    if not ts:
        return "time not recorded"
    return ts.replace("T", " ")[:19] + " UTC"


# --- the view as data ---------------------------------------------------------------------------
def review_view(model: Any, cache: PngCache, neighbours: dict[str, Any] | None = None,
                session: Any = None) -> dict[str, Any] | None:
    """What the workbench shows for the queue's current item of ``session`` (default: the model's
    own; None: nothing to review); ``neighbours`` from :func:`neighbour_view` (None: still to be computed)."""
    rv = (session or model.session).review
    it = rv.current
    if it is None:
        return None
    store = model.store
    from roboart.core.fates import edit_fates

    fates = edit_fates(store, rv.cells or None).get(it.factor, {})
    failures = store.edit_failures(it.factor)
    reviewed, total = rv.progress()
    value, why = rv.impact_of(it)
    cams = []
    for cam in model.cameras:
        cands = store.candidates(it.obs_id, it.factor, cam)
        critic = store.critic_decision(it.obs_id, it.factor, cam)
        human = store.override_record(it.obs_id, it.factor, cam)
        eff = store.effective_decision(it.obs_id, it.factor, cam)
        rec = store.observation("edit", it.obs_id)
        orig_key = ("edit", it.obs_id, cam, (rec or {}).get("images", {}).get(cam))
        cams.append({
            "camera": cam,
            "original": cache.get(orig_key, lambda c=cam: model.original(it.obs_id, c)),
            "candidates": [cache.get(blob, lambda b=blob: _load(store, b)) for _i, blob, _p in cands],
            "kept": eff.best if eff is not None and eff.accepted else None,
            "decided": eff is not None,
            "critic": critic,
            "human": human,
            "focus": cam == it.camera,
            "history": store.history(it.obs_id, it.factor, cam),
            "failure": failures.get((it.obs_id, it.factor, cam)),
            "fates": fates.get(cam),
        })
    scores = []
    for name, th in model.thresholds.items():
        d = th.data
        s = d.score(it.factor, it.obs_id) if it.factor in d.factors else None
        fp = None if th.predictions is None else th.predictions.factors.get(it.factor)
        scores.append({"policy": name, "score": s, "tau": th.tau, "current": name == model.current_policy,
                       "val": d.val_scores, "predicted": None if fp is None else fp.predicted_success,
                       "ci": None if fp is None else (fp.ci_low, fp.ci_high),
                       "n_kept": None if fp is None else fp.n_kept})
    return {"item": it, "position": rv.position + 1, "total": total, "reviewed": reviewed, "impact": value,
            "why": why, "order": rv.order, "cameras": cams, "scores": scores,
            "neighbours": {"pending": True} if neighbours is None else neighbours}


def neighbour_view(model: Any, cache: PngCache, factor: str, obs_id: str) -> dict[str, Any]:
    """The observation's nearest S_nom observations for the current policy, with their images."""
    got = model.neighbours(factor=factor, obs_id=obs_id)
    if got is None or got.get("missing"):
        return {"missing": model.why_no_embedding(factor, obs_id)}
    return {"policy": model.current_policy, "ids": got["ids"], "distances": got["distances"],
            "images": [[cache.get(("nominal", oid, cam), lambda o=oid, c=cam: model.original(o, c, "nominal"))
                        for cam in model.cameras] for oid in got["ids"]]}


def _load(store: Any, blob: str) -> np.ndarray | None:
    try:
        return store.load_image(blob)
    except Exception:
        return None


# --- the view as HTML ---------------------------------------------------------------------------
def _img(png: bytes | None, missing: str = "no image") -> str:
    return html_image(png) if png is not None else f'<div class="rbw-none">{html_text(missing)}</div>'


def _decision_words(dec: Any) -> str:
    if dec is None:
        return "no decision yet"
    if dec.source == "critic-failure":
        return "the critic failed"
    return f"accepted candidate {html_text(dec.best)}" if dec.accepted else "rejected every candidate"


def _score_bar(s: dict[str, Any]) -> str:
    tau, score = s["tau"], s["score"]
    name = html_text(s["policy"]) + (" (shown)" if s["current"] else "")
    if score is None:
        return f'<div class="rbw-score">{name}: not kept, so not scored</div>'
    if not math.isfinite(tau):
        return f'<div class="rbw-score">{name}: score {_sig(score)}, τ = +∞ (nothing is flagged)</div>'
    val = np.asarray(s["val"], float)
    hi = max(float(np.percentile(val, 99)) if len(val) else 0.0, 2 * tau, 1.1 * score, 1e-12)
    lo = min(float(np.min(val)) if len(val) else 0.0, score, 0.0)
    pos = lambda v: 100.0 * (v - lo) / (hi - lo)  # noqa: E731
    flagged = score > tau
    colour = FAIL if flagged else KEPT
    verdict = "anomalous" if flagged else "nominal-looking"
    return (f'<div class="rbw-score">{name}: score <strong>{_sig(score)}</strong> '
            f'{"&gt;" if flagged else "≤"} τ {_sig(tau)} → <span style="color:{colour}">{verdict}</span>'
            f'<div class="rbw-bar" style="--tau:{pos(tau):.1f}%">'
            f'<div class="rbw-tau" style="left:{pos(tau):.1f}%"></div>'
            f'<div class="rbw-dot" style="left:{pos(score):.1f}%;background:{colour}"></div></div></div>')


def _checks_table(i: int, checks: list[dict[str, Any]], chosen: bool) -> str:
    ok = all(bool(c.get("passed")) for c in checks)
    head = (f'candidate {i}: <span class="{"rbw-pass" if ok else "rbw-fail"}">{"passes" if ok else "fails"}</span>'
            + (" · the critic's choice" if chosen else ""))
    rows = "".join(
        f'<tr><td>{html_text(c.get("name"))}{" (keep)" if c.get("role") == "keep" else ""}</td>'
        f'<td class="num">{_fmt(c.get("value"))}</td>'
        f'<td class="num">{html_text(c.get("op", ""))} {_fmt(c.get("limit"))}</td>'
        f'<td class="{"rbw-pass" if c.get("passed") else "rbw-fail"}">{"pass" if c.get("passed") else "FAIL"}</td></tr>'
        for c in checks)
    return (f'<table class="rbw-t"><caption>{head}</caption><tr><th>check</th><th>value</th><th>limit</th>'
            f'<th></th></tr>{rows}</table>')


def _value(v: dict[str, Any] | None) -> str:
    if not v or v.get("accepted") is None:
        return "no decision"
    what = f"keep candidate {html_text(v.get('best'))}" if v["accepted"] else "reject every candidate"
    return f"{html_text(v.get('source') or 'human')}: {what}"


def _history(rows: list[dict[str, Any]]) -> str:
    """Every decision on this camera's edit, oldest first: when, who, what, and what it replaced."""
    body = "".join(f'<tr><td class="num">{html_text(_when(h.get("created_at")))}</td>'
                   f'<td>{html_text(h.get("reviewer") or "–")}</td><td>{html_text(h.get("action"))}</td>'
                   f'<td>{_value(h)}</td><td>{_value(h.get("previous"))}</td></tr>' for h in rows)
    return (f'<table class="rbw-t rbw-hist"><caption>History ({len(rows)} decision{"s" if len(rows) != 1 else ""})'
            f'</caption><tr><th>when</th><th>who</th><th>action</th><th>now</th><th>replaced</th></tr>{body}</table>')


def _fates_line(c: dict[str, Any]) -> str:
    """This factor's edits of this camera by fate: kept, rejected by the critic, edit failed (why)."""
    f = c.get("fates")
    if f is None:
        return ""
    return (f'<div class="rbw-fates">{html_text(c["camera"])} edits of this factor: {html_text(f.line())}</div>')


def _verdict(c: dict[str, Any]) -> str:
    crit, human = c["critic"], c["human"]
    parts = [f'<div class="rbw-h">{html_text(c["camera"])}: verdict</div>', _fates_line(c)]
    if c.get("failure") is not None:
        parts.append(f'<div class="rbw-dec rbw-fail">Edit failed: {html_text(c["failure"])} (retried next run)</div>')
    parts.append(f'<div class="rbw-dec">Critic: {_decision_words(crit)}.')
    if human is not None:
        what = (f"chose candidate {html_text(human['best'])}" if human["accepted"] else "rejected every candidate")
        who = html_text(human.get("reviewer") or "a reviewer (name not recorded)")
        parts.append(f'<br><span class="rbw-human">Human: {what}</span> — {who}, {html_text(_when(human.get("created_at")))}'
                     + (f' · “{html_text(human["reason"])}”' if human.get("reason") else ""))
    else:
        parts.append("<br>Human: not reviewed yet.")
    parts.append("</div>")
    if c.get("history"):
        parts.append(_history(c["history"]))
    if crit is not None and crit.checks:
        chosen = crit.best if crit.accepted else None
        parts += [_checks_table(i, rows, i == chosen) for i, rows in enumerate(crit.checks)]
    elif crit is not None:
        parts.append(f'<div class="rbw-reason">{html_text(crit.reasoning)}</div>')
    return "<div>" + "".join(parts) + "</div>"


def render_html(view: dict[str, Any] | None, empty: str = "Nothing to review.") -> str:
    """The workbench as one HTML string (safe: outside text escaped, images as data URIs)."""
    if view is None:
        return CSS + f'<div class="rbw"><div class="rbw-head">{html_text(empty)}</div></div>'
    it = view["item"]
    order = "by impact" if view["order"] == "impact" else "in the run's order"
    why = ""
    if view["order"] == "impact" and view["impact"] is not None:
        why = f" · impact {view['impact']:.2f}" + (f": {html_text(view['why'])}" if view["why"] else "")
    head = (f'<div class="rbw-head"><strong>{view["position"]} of {view["total"]}</strong> in this queue ({order}; '
            f'reviewed {view["reviewed"]} of {view["total"]}){why}<br>observation <strong>{html_text(it.obs_id)}</strong>'
            f' · factor <strong>{html_text(it.factor)}</strong> · deciding the <strong>{html_text(it.camera)}</strong> edit'
            f' (framed blue)</div>')
    preds = []
    for s in view["scores"]:
        if s["predicted"] is None:
            preds.append(f"{html_text(s['policy'])} –")
        else:
            lo, hi = s["ci"]
            preds.append(f"{html_text(s['policy'])} <strong>{_fmt(s['predicted'], 2)}</strong> "
                         f"[{_fmt(lo, 2)}, {_fmt(hi, 2)}] from {html_text(s['n_kept'])} kept edits")
    sub = f'<div class="rbw-sub">Predicted success under {html_text(it.factor)}: {" · ".join(preds)}</div>'
    grid = []
    for row in ("original", "kept"):
        for c in view["cameras"]:
            focus = " rbw-focus" if c["focus"] else ""
            if row == "original":
                body, cap = _img(c["original"], "original not readable"), f"{html_text(c['camera'])} · original"
            elif c["kept"] is not None and c["kept"] < len(c["candidates"]):
                who = "human" if c["human"] is not None else "critic"
                body = _img(c["candidates"][c["kept"]])
                cap = f"{html_text(c['camera'])} · kept edit: candidate {c['kept']} ({who})"
            else:
                if c.get("failure") is not None:
                    body = _img(None, f"edit failed: {c['failure']}")
                    cap = f"{html_text(c['camera'])} · edit failed"
                else:
                    body = _img(None, "no edit kept (rejected)" if c["decided"] else "not decided yet")
                    cap = f"{html_text(c['camera'])} · no edit kept"
            grid.append(f'<figure class="rbw-fig{focus}">{body}<figcaption>{cap}</figcaption></figure>')
    side = ['<div class="rbw-h">Score against τ</div>'] + [_score_bar(s) for s in view["scores"]]
    nb = view["neighbours"]
    if nb.get("pending"):
        side.append('<div class="rbw-h">Nearest S_nom observations</div><div>computing…</div>')
    elif "missing" in nb:
        side.append(f'<div class="rbw-h">Nearest S_nom observations</div><div>none: {html_text(nb["missing"])}</div>')
    else:
        side.append(f'<div class="rbw-h">Nearest S_nom ({html_text(nb["policy"])}, k = {len(nb["ids"])}), '
                    f'cosine distance</div>')
        for i, (oid, d, imgs) in enumerate(zip(nb["ids"], nb["distances"], nb["images"]), 1):
            thumbs = "".join(_img(png, "–") for png in imgs)
            side.append(f'<div class="rbw-nb">{thumbs}<div>#{i} {html_text(oid)}<br>d = {_sig(d)}</div></div>')
    strip = []
    for c in view["cameras"]:
        crit = c["critic"]
        cells = []
        for i, png in enumerate(c["candidates"]):
            passed = None
            if crit is not None and crit.checks and i < len(crit.checks):
                passed = all(bool(x.get("passed")) for x in crit.checks[i])
            colour = (HUMAN if c["human"] is not None else KEPT) if c["kept"] == i else "transparent"
            mark = "" if passed is None else (' <span class="rbw-pass">✓</span>' if passed
                                               else ' <span class="rbw-fail">✗</span>')
            pick = crit is not None and crit.accepted and crit.best == i
            label = f"{i}{mark}" + (" kept" if c["kept"] == i else "") + (
                " · critic's pick" if pick and c["kept"] != i else "")
            cells.append(f'<div class="rbw-cand"><div class="rbw-frame" style="border-color:{colour}">{_img(png)}</div>'
                         f'{label}</div>')
        strip.append(f'<div><div class="rbw-h">{html_text(c["camera"])} candidates</div>'
                     f'<div class="rbw-cands">{"".join(cells) or "none"}</div></div>')
    verdicts = "".join(_verdict(c) for c in view["cameras"])
    return (CSS + '<div class="rbw">' + head + sub
            + f'<div class="rbw-main"><div class="rbw-grid">{"".join(grid)}</div>'
            + f'<div class="rbw-side">{"".join(side)}</div></div>'
            + f'<div class="rbw-strip">{"".join(strip)}</div>'
            + f'<div class="rbw-verdicts">{verdicts}</div></div>')

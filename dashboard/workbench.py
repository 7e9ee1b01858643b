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
:func:`~roboart.dashboard.text.html_text`, every image through :func:`~roboart.dashboard.text.html_image`,
and the whole is :class:`~roboart.dashboard.text.Html` built by ``html()`` templates; a critic's
reasoning shows its first :data:`MAX_REASONING` characters and says how long it was.
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Any, Callable

import numpy as np

from .text import Html, html, html_image, html_text

BIG_PX = 384  # original and kept edit, per camera
THUMB_PX = 112  # candidates
NEIGHBOUR_PX = 56  # nominal neighbours
KEPT, HUMAN, FAIL = "#28aa3c", "#e67800", "#c8283c"

# a critic's reasoning is the one long text (a 10 MB reply was 21 MB of HTML on every render)
MAX_REASONING = 8_000

CSS = Html(f"""<style>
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
</style>""")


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
    except (TypeError, ValueError, OverflowError):  # a critic's check value that is no number: shown as text
        return html_text(v, limit=200)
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
    try:
        v = float(v)
    except (TypeError, ValueError, OverflowError):
        return html_text(v, limit=200)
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
    # the run's fates, computed once per change of the store (every tab's workbench reads them)
    fates = model.edit_fates().get(it.factor, {})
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
# Every piece is :class:`Html` built by html() templates (text.py): an argument that is not Html is
# escaped, so outside text cannot leave its element; numbers and colours come from this module.
def _img(png: bytes | None, missing: str = "no image") -> Html:
    return html_image(png) if png is not None else html('<div class="rbw-none">{}</div>', missing)


def _decision_words(dec: Any) -> Html:
    if dec is None:
        return Html("no decision yet")
    if dec.source == "critic-failure":
        return Html("the critic failed")
    return html("accepted candidate {}", dec.best) if dec.accepted else Html("rejected every candidate")


def _score_bar(s: dict[str, Any]) -> Html:
    tau, score = s["tau"], s["score"]
    name = html("{}{}", s["policy"], Html(" (shown)") if s["current"] else Html(""))
    if score is None:
        return html('<div class="rbw-score">{}: not kept, so not scored</div>', name)
    if not math.isfinite(tau):
        return html('<div class="rbw-score">{}: score {}, τ = +∞ (nothing is flagged)</div>', name, _sig(score))
    val = np.asarray(s["val"], float)
    hi = max(float(np.percentile(val, 99)) if len(val) else 0.0, 2 * tau, 1.1 * score, 1e-12)
    lo = min(float(np.min(val)) if len(val) else 0.0, score, 0.0)
    pos = lambda v: 100.0 * (v - lo) / (hi - lo)  # noqa: E731
    flagged = score > tau
    colour = Html(FAIL if flagged else KEPT)
    verdict = "anomalous" if flagged else "nominal-looking"
    return html('<div class="rbw-score">{}: score <strong>{}</strong> {} τ {} → <span style="color:{}">{}</span>'
                '<div class="rbw-bar" style="--tau:{:.1f}%"><div class="rbw-tau" style="left:{:.1f}%"></div>'
                '<div class="rbw-dot" style="left:{:.1f}%;background:{}"></div></div></div>',
                name, _sig(score), Html("&gt;" if flagged else "≤"), _sig(tau), colour, verdict, pos(tau), pos(tau),
                pos(score), colour)


def _checks_table(i: int, checks: list[dict[str, Any]], chosen: bool) -> Html:
    ok = all(bool(c.get("passed")) for c in checks)
    head = html('candidate {}: <span class="{}">{}</span>{}', i, Html("rbw-pass" if ok else "rbw-fail"),
                "passes" if ok else "fails", Html(" · the critic's choice" if chosen else ""))
    rows = Html("").join(
        html('<tr><td>{}{}</td><td class="num">{}</td><td class="num">{} {}</td><td class="{}">{}</td></tr>',
             c.get("name"), " (keep)" if c.get("role") == "keep" else "", _fmt(c.get("value")), c.get("op", ""),
             _fmt(c.get("limit")), Html("rbw-pass" if c.get("passed") else "rbw-fail"),
             "pass" if c.get("passed") else "FAIL")
        for c in checks)
    return html('<table class="rbw-t"><caption>{}</caption><tr><th>check</th><th>value</th><th>limit</th>'
                '<th></th></tr>{}</table>', head, rows)


def _value(v: dict[str, Any] | None) -> Html:
    if not v or v.get("accepted") is None:
        return Html("no decision")
    what = html("keep candidate {}", v.get("best")) if v["accepted"] else Html("reject every candidate")
    return html("{}: {}", v.get("source") or "human", what)


def _history(rows: list[dict[str, Any]]) -> Html:
    """Every decision on this camera's edit, oldest first: when, who, what, and what it replaced."""
    body = Html("").join(html('<tr><td class="num">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>',
                              _when(h.get("created_at")), h.get("reviewer") or "–", h.get("action"), _value(h),
                              _value(h.get("previous"))) for h in rows)
    return html('<table class="rbw-t rbw-hist"><caption>History ({} decision{})</caption><tr><th>when</th>'
                '<th>who</th><th>action</th><th>now</th><th>replaced</th></tr>{}</table>', len(rows),
                "s" if len(rows) != 1 else "", body)


def _fates_line(c: dict[str, Any]) -> Html:
    """This factor's edits of this camera by fate: kept, rejected by the critic, edit failed (why)."""
    f = c.get("fates")
    if f is None:
        return Html("")
    return html('<div class="rbw-fates">{} edits of this factor: {}</div>', c["camera"], f.line())


def _verdict(c: dict[str, Any]) -> Html:
    crit, human = c["critic"], c["human"]
    parts = [html('<div class="rbw-h">{}: verdict</div>', c["camera"]), _fates_line(c)]
    if c.get("failure") is not None:
        parts.append(html('<div class="rbw-dec rbw-fail">Edit failed: {} (retried next run)</div>', c["failure"]))
    parts.append(html('<div class="rbw-dec">Critic: {}.', _decision_words(crit)))
    if human is not None:
        what = html("chose candidate {}", human["best"]) if human["accepted"] else Html("rejected every candidate")
        who = human.get("reviewer") or "a reviewer (name not recorded)"
        parts.append(html('<br><span class="rbw-human">Human: {}</span> — {}, {}{}', what, who, _when(human.get("created_at")),
                          html(" · “{}”", human["reason"]) if human.get("reason") else Html("")))
    else:
        parts.append(Html("<br>Human: not reviewed yet."))
    parts.append(Html("</div>"))
    if c.get("history"):
        parts.append(_history(c["history"]))
    if crit is not None and crit.checks:
        chosen = crit.best if crit.accepted else None
        parts += [_checks_table(i, rows, i == chosen) for i, rows in enumerate(crit.checks)]
    elif crit is not None:
        parts.append(html('<div class="rbw-reason">{}</div>', html_text(crit.reasoning, limit=MAX_REASONING)))
    return html("<div>{}</div>", Html("").join(parts))


def render_html(view: dict[str, Any] | None, empty: str = "Nothing to review.") -> Html:
    """The workbench as one HTML string (safe: outside text escaped, images as data URIs)."""
    if view is None:
        return CSS + html('<div class="rbw"><div class="rbw-head">{}</div></div>', empty)
    it = view["item"]
    order = Html("by impact" if view["order"] == "impact" else "in the run's order")
    why = Html("")
    if view["order"] == "impact" and view["impact"] is not None:
        why = html(" · impact {:.2f}", view["impact"]) + (html(": {}", view["why"]) if view["why"] else Html(""))
    head = html('<div class="rbw-head"><strong>{} of {}</strong> in this queue ({}; reviewed {} of {}){}<br>observation '
                '<strong>{}</strong> · factor <strong>{}</strong> · deciding the <strong>{}</strong> edit (framed blue)'
                '</div>', view["position"], view["total"], order, view["reviewed"], view["total"], why, it.obs_id,
                it.factor, it.camera)
    preds = []
    for s in view["scores"]:
        if s["predicted"] is None:
            preds.append(html("{} –", s["policy"]))
        else:
            lo, hi = s["ci"]
            preds.append(html("{} <strong>{}</strong> [{}, {}] from {} kept edits", s["policy"], _fmt(s["predicted"], 2),
                              _fmt(lo, 2), _fmt(hi, 2), s["n_kept"]))
    sub = html('<div class="rbw-sub">Predicted success under {}: {}</div>', it.factor, Html(" · ").join(preds))
    grid = []
    for row in ("original", "kept"):
        for c in view["cameras"]:
            focus = Html(" rbw-focus" if c["focus"] else "")
            if row == "original":
                body, cap = _img(c["original"], "original not readable"), html("{} · original", c["camera"])
            elif c["kept"] is not None and c["kept"] < len(c["candidates"]):
                who = "human" if c["human"] is not None else "critic"
                body = _img(c["candidates"][c["kept"]])
                cap = html("{} · kept edit: candidate {} ({})", c["camera"], c["kept"], who)
            else:
                if c.get("failure") is not None:
                    body = _img(None, f"edit failed: {c['failure']}")
                    cap = html("{} · edit failed", c["camera"])
                else:
                    body = _img(None, "no edit kept (rejected)" if c["decided"] else "not decided yet")
                    cap = html("{} · no edit kept", c["camera"])
            grid.append(html('<figure class="rbw-fig{}">{}<figcaption>{}</figcaption></figure>', focus, body, cap))
    side = [Html('<div class="rbw-h">Score against τ</div>')] + [_score_bar(s) for s in view["scores"]]
    nb = view["neighbours"]
    if nb.get("pending"):
        side.append(Html('<div class="rbw-h">Nearest S_nom observations</div><div>computing…</div>'))
    elif "missing" in nb:
        side.append(html('<div class="rbw-h">Nearest S_nom observations</div><div>none: {}</div>', nb["missing"]))
    else:
        side.append(html('<div class="rbw-h">Nearest S_nom ({}, k = {}), cosine distance</div>', nb["policy"],
                         len(nb["ids"])))
        for i, (oid, d, imgs) in enumerate(zip(nb["ids"], nb["distances"], nb["images"]), 1):
            thumbs = Html("").join(_img(png, "–") for png in imgs)
            side.append(html('<div class="rbw-nb">{}<div>#{} {}<br>d = {}</div></div>', thumbs, i, oid, _sig(d)))
    strip = []
    for c in view["cameras"]:
        crit = c["critic"]
        cells = []
        for i, png in enumerate(c["candidates"]):
            passed = None
            if crit is not None and crit.checks and i < len(crit.checks):
                passed = all(bool(x.get("passed")) for x in crit.checks[i])
            colour = Html((HUMAN if c["human"] is not None else KEPT) if c["kept"] == i else "transparent")
            mark = Html("" if passed is None else (' <span class="rbw-pass">✓</span>' if passed
                                                    else ' <span class="rbw-fail">✗</span>'))
            pick = crit is not None and crit.accepted and crit.best == i
            label = html("{}{}{}{}", i, mark, " kept" if c["kept"] == i else "",
                         Html(" · critic's pick" if pick and c["kept"] != i else ""))
            cells.append(html('<div class="rbw-cand"><div class="rbw-frame" style="border-color:{}">{}</div>{}</div>',
                              colour, _img(png), label))
        strip.append(html('<div><div class="rbw-h">{} candidates</div><div class="rbw-cands">{}</div></div>',
                          c["camera"], Html("").join(cells) or Html("none")))
    verdicts = Html("").join(_verdict(c) for c in view["cameras"])
    return (CSS + Html('<div class="rbw">') + head + sub
            + html('<div class="rbw-main"><div class="rbw-grid">{}</div><div class="rbw-side">{}</div></div>',
                   Html("").join(grid), Html("").join(side))
            + html('<div class="rbw-strip">{}</div>', Html("").join(strip))
            + html('<div class="rbw-verdicts">{}</div></div>', verdicts))

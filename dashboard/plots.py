"""Matplotlib figures rendered to RGB arrays for the dashboard's image elements.

Figures are built with ``matplotlib.figure.Figure`` and the Agg canvas (no pyplot, no global
state), so they can be drawn from the render thread while callbacks run elsewhere.

:func:`draw` draws a figure in a worker process once :func:`start_worker` has started one (the
serving dashboard does): matplotlib holds the GIL for seconds per figure, and in the server's own
process that time was taken from every client's updates. Without a worker (tests, a failed start)
it draws here.

Every text in a figure that comes from outside (factor and policy names) goes through :func:`label`:
cut to :data:`MAX_LABEL` characters and its ``$`` escaped, so that matplotlib draws it as plain text
(a ``$…$`` would be parsed as mathtext: a 1 MB name took minutes, nested ``\\sqrt`` raised
RecursionError).
"""
from __future__ import annotations

import math
import os
from typing import Any, Sequence

import numpy as np

from .embedding_map import factor_color
from .threshold import ThresholdState, predicted_ranks, true_ranks

_worker: Any = None  # a ProcessPoolExecutor of one, or None: figures drawn in this process


def start_worker() -> bool:
    """Draw figures in a worker process from now on (True), or here if none can start (False)."""
    global _worker
    if _worker is not None:
        return True
    try:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from roboart.core.execution import exit_with_parent

        # the worker exits with this process (a killed dashboard leaves no figure process behind)
        _worker = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("forkserver"),
                                      initializer=exit_with_parent, initargs=(os.getpid(),))
        _worker.submit(_warm)  # imports matplotlib there before the first figure (not waited for)
    except Exception:
        stop_worker()
        return False
    return True


def stop_worker() -> None:
    global _worker
    w, _worker = _worker, None
    if w is not None:
        w.shutdown(wait=False, cancel_futures=True)


def _warm() -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401

    return True


def _light(th: ThresholdState) -> ThresholdState:
    """``th`` without its embeddings (what a figure needs is scores, predictions and truth)."""
    import copy

    data = copy.copy(th.data)
    data.nominal_embeddings = np.zeros((0, 0), np.float32)
    data.factors = {}
    for name, f in th.data.factors.items():
        g = copy.copy(f)
        g.embeddings = None
        data.factors[name] = g
    out = copy.copy(th)
    out.data = data
    out.history = []
    return out


def draw(name: str, *thresholds: Any) -> np.ndarray | None:
    """``histograms(th)``, ``figure6(th)`` or ``compare(ths)`` by name, in the worker when one runs."""
    fn = {"histograms": histograms, "figure6": figure6, "compare": compare}[name]
    w = _worker
    if w is not None:
        try:
            args = [[_light(t) for t in a] if isinstance(a, (list, tuple)) else _light(a) for a in thresholds]
            return w.submit(fn, *args).result(timeout=300)
        except Exception:  # a broken worker: draw here from now on
            stop_worker()
    return fn(*thresholds)


MAX_LABEL = 48  # characters of a name in a figure: a title or an annotation, not a paragraph


def label(text: object, limit: int = MAX_LABEL) -> str:
    """Outside text as matplotlib draws it literally: at most ``limit`` characters, no mathtext."""
    s = str(text)
    if len(s) > limit:
        s = s[: limit - 1] + "…"
    return s.replace("$", r"\$")  # no unescaped "$": matplotlib draws it as text, each "\$" as "$"


def _render(fig: Any) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()  # (H, W, 3) uint8


# The control panel shows an image at its own width (384 px, layouts/dashboard.py): a figure drawn at
# about that width is shown 1:1, so its 7-9 pt text is 10-12 px on the page (drawn 512 px wide and
# shrunk, it was 5 px: unreadable).
PANEL_IN, DPI = 3.8, 100


def _figure(w: float, h: float, dpi: int = DPI) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=dpi)  # fixed margins: constrained layout costs ~0.3 s a figure


def _hist(ax: Any, values: Any, bins: np.ndarray, **style: Any) -> None:
    """A density histogram as one filled step artist (``ax.hist`` makes a patch per bin: with 13
    panels of 24 bins, most of a figure's drawing time)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return
    counts, _ = np.histogram(v, bins=bins, density=True)
    ax.stairs(counts, bins, fill=True, **style)


def histograms(th: ThresholdState, columns: int = 2) -> np.ndarray:
    """Per-factor score histograms (nominal validation scores in grey behind) with tau."""
    data = th.data
    names = list(data.factors)
    n = len(names) + 1
    columns = min(columns, n)
    rows = max(1, math.ceil(n / columns))
    height = 1.45 * rows + 0.5
    fig = _figure(PANEL_IN, height)
    axes = fig.subplots(rows, columns, squeeze=False, sharex=True)
    allv = [data.val_scores] + [f.scores for f in data.factors.values()]
    allv = np.concatenate([v for v in allv if len(v)]) if any(len(v) for v in allv) else np.zeros(1)
    lo, hi = float(np.min(allv)), float(np.max(allv))
    if math.isfinite(th.tau):
        lo, hi = min(lo, th.tau), max(hi, th.tau)
    bins = np.linspace(lo, hi + 1e-9, 25)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        _hist(ax, data.val_scores, bins, color="0.75")
        if i == 0:
            title = f"nominal S_val (n={len(data.val_scores)})"
        else:
            f = data.factors[names[i - 1]]
            _hist(ax, f.scores, bins, color=factor_color(names, f.name) / 255.0, alpha=0.8)
            fp = th.predictions.factors[f.name]
            rate = "n/a" if fp.anomaly_rate is None else f"{fp.anomaly_rate:.0%}"
            title = f"{label(f.name)}: α={rate} (n={len(f.scores)})"
        if math.isfinite(th.tau):
            ax.axvline(th.tau, color="crimson", lw=1.5)
        ax.set_title(title, fontsize=7.5)
        ax.tick_params(labelsize=7)
        ax.set_yticks([])
    fig.suptitle(f"anomaly scores, τ = {th.tau:.4f} (red line)", fontsize=9, y=0.995)
    fig.subplots_adjust(left=0.03, right=0.97, bottom=0.3 / height, top=1 - 0.5 / height,
                        hspace=0.75, wspace=0.1)
    return _render(fig)


def figure6(th: ThresholdState) -> np.ndarray | None:
    """The paper's figure 6 for one policy: rank vs rank, and predicted vs true success."""
    truth = th.data.truth
    if not truth or not truth.get("factors"):
        return None
    rows = [r for r in th.rows() if r["true_success"] is not None and r["predicted_success"] is not None]
    if len(rows) < 2:
        return None
    names = [r["factor"] for r in rows]
    pr, tr = predicted_ranks(rows), true_ranks(truth, names)
    fig = _figure(PANEL_IN, 6.6)
    a1, a2 = fig.subplots(2, 1)  # one above the other: each the panel's width
    m = len(names)
    a1.plot([0.5, m + 0.5], [0.5, m + 0.5], color="0.7", lw=1)
    for nm in names:
        a1.scatter(tr[nm], pr[nm], color=factor_color(list(th.data.factors), nm) / 255.0, s=28, zorder=3)
        a1.annotate(label(nm), (tr[nm], pr[nm]), fontsize=7, xytext=(3, 2), textcoords="offset points")
    a1.set_xlabel("true rank (1 = most adverse)", fontsize=8)
    a1.set_ylabel("predicted rank", fontsize=8)
    a1.set_title("rank vs rank", fontsize=8.5)
    a2.plot([0, 1], [0, 1], color="0.7", lw=1)
    for r in rows:
        c = factor_color(list(th.data.factors), r["factor"]) / 255.0
        a2.errorbar(r["true_success"], r["predicted_success"],
                    yerr=[[r["predicted_success"] - r["ci_low"]], [r["ci_high"] - r["predicted_success"]]],
                    fmt="o", color=c, ms=4, lw=1, capsize=2)
        a2.annotate(label(r["factor"]), (r["true_success"], r["predicted_success"]), fontsize=7, xytext=(3, 2),
                    textcoords="offset points")
    a2.set_xlim(-0.02, 1.02)
    a2.set_ylim(-0.02, 1.02)
    a2.set_xlabel("true success rate", fontsize=8)
    a2.set_ylabel("predicted success (1 − α)", fontsize=8)
    a2.set_title("predicted vs true", fontsize=8.5)
    for ax in (a1, a2):
        ax.tick_params(labelsize=7)
    met = th.metrics or {}
    rho, mae = met.get("spearman"), met.get("mean_abs_error")
    rho_s = "n/a" if rho is None or not np.isfinite(rho) else f"{rho:.2f}"
    mae_s = "n/a" if mae is None else f"{mae:.3f}"
    fig.suptitle(f"{label(th.data.name)}: Spearman ρ = {rho_s}, mean abs error = {mae_s}", fontsize=9)
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.07, top=0.91, hspace=0.35)
    return _render(fig)


def compare(thresholds: Sequence[ThresholdState]) -> np.ndarray:
    """Predicted success per factor for several policies side by side (bars with intervals)."""
    names: list[str] = []
    for th in thresholds:
        names += [f for f in th.data.factors if f not in names]
    fig = _figure(PANEL_IN, 3.4)
    ax = fig.subplots()
    width = 0.8 / max(len(thresholds), 1)
    x = np.arange(len(names))
    for j, th in enumerate(thresholds):
        ys, lo, hi = [], [], []
        for nm in names:
            fp = th.predictions.factors.get(nm)
            y = fp.predicted_success if fp is not None and fp.predicted_success is not None else np.nan
            ys.append(y)
            lo.append(0 if np.isnan(y) else y - fp.ci_low)
            hi.append(0 if np.isnan(y) else fp.ci_high - y)
        ax.bar(x + (j - (len(thresholds) - 1) / 2) * width, ys, width, yerr=[lo, hi], capsize=2,
               label=f"{label(th.data.name)} (R_nom {th.r_nom:.2f})")
    ax.set_xticks(x, [label(n) for n in names], rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("predicted success", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    fig.subplots_adjust(left=0.14, right=0.98, bottom=0.36, top=0.97)
    return _render(fig)

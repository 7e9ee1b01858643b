"""A short Markdown report of a run: per policy, the predicted success per factor and the ranking.

``render_report(store)`` reads only the run store (the latest predictions of each policy), so the
CLI, the dashboard and ``roboart rescore`` all produce the same report for the same records.
"""
from __future__ import annotations

from typing import Any, Mapping

from .runstore import RunStore


def _pct(v: Any) -> str:
    return "–" if v is None else f"{100 * float(v):.0f}%"


def _num(v: Any, fmt: str = ".4f") -> str:
    return "–" if v is None else format(float(v), fmt)


def render_policy(name: str, pred: Mapping[str, Any], truth: Mapping[str, Any] | None = None) -> list[str]:
    tau = "+inf (nothing flagged: n_val too small for R_nom)" if pred.get("tau_infinite") else _num(pred.get("tau"))
    lines = [f"## Policy `{name}`", "",
             f"- R_nom = {pred.get('r_nom')} ({pred.get('r_nom_source', 'given')}), score `{pred.get('score')}`, "
             f"k = {pred.get('k')}, |S_nom| used = {pred.get('n_nom')} of {pred.get('n_nominal_set')}, "
             f"n_val = {pred.get('n_val')}",
             f"- threshold ({pred.get('threshold', 'conformal')}): tau = {tau}; "
             f"S_val anomaly rate {_pct(pred.get('val_anomaly_rate'))}", ""]
    tf = (truth or {}).get("factors") or {}
    head = "| rank | factor | predicted success | interval | kept | discarded | critic failures |"
    sep = "|---:|---|---:|---|---:|---:|---:|"
    if tf:
        head += " true success |"
        sep += "---:|"
    lines += [head, sep]
    factors = pred.get("factors") or {}
    order = list(pred.get("ranking") or []) + list(pred.get("unranked") or [])
    order += [f for f in factors if f not in order]
    for rank, fname in enumerate(order, 1):
        v = factors.get(fname, {})
        row = (f"| {rank if not v.get('empty') else '–'} | {fname} | {_pct(v.get('predicted_success'))} | "
               f"{_pct(v.get('ci_low'))} – {_pct(v.get('ci_high'))} | {v.get('n_kept', v.get('n', 0))} | "
               f"{v.get('n_discarded', 0)} | {v.get('n_critic_failures', 0)} |")
        if tf:
            row += f" {_pct((tf.get(fname) or {}).get('success_rate'))} |"
        lines.append(row)
    lines.append("")
    ev = pred.get("evaluation")
    if isinstance(ev, Mapping):
        if "error" in ev:
            lines.append(f"Evaluation against the truth file failed: {ev['error']}")
        else:
            lines.append(f"Against the truth file: Spearman ρ = {_num(ev.get('spearman'), '.3f')}, "
                         f"mean absolute error = {_num(ev.get('mean_abs_error'), '.3f')}.")
        lines.append("")
    if pred.get("ranking"):
        lines.append("Most adverse first: " + " > ".join(pred["ranking"]) + ".")
        lines.append("")
    return lines


def render_report(store: RunStore, stats: Mapping[str, int] | None = None,
                  truths: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The Markdown text of report.md."""
    import json
    from pathlib import Path

    cfg = store.config
    lines = ["# roboart run report", "",
             f"Run directory: `{store.root}`", ""]
    if cfg:
        obs = cfg.get("observations", {})
        ed = cfg.get("edit", {})
        lines += [f"- S_nom `{obs.get('nominal')}`, S_val `{obs.get('val')}`, edited `{obs.get('edit') or obs.get('val')}`",
                  f"- editor `{cfg.get('editor', {}).get('name')}`, critic `{cfg.get('critic', {}).get('name')}`, "
                  f"{ed.get('n_candidates')} candidates per image, up to {ed.get('n_per_factor')} observations "
                  f"per factor, seed {ed.get('seed')}", ""]
    counts = store.counts()
    lines += [f"Records: {counts['edits']} edits ({counts['candidates']} candidates), {counts['decisions']} critic "
              f"decisions, {counts['overrides']} human overrides, {counts['embeddings']} embedding sets.", ""]
    from .fates import edit_fates, fates_markdown

    lines += fates_markdown(edit_fates(store))
    if stats:
        shown = {k: v for k, v in sorted(stats.items()) if v}
        if shown:
            lines += ["This invocation: " + ", ".join(f"{k} {v}" for k, v in shown.items()) + ".", ""]
    truths = dict(truths or {})
    for name, path in (cfg.get("truth") or {}).items():
        if name not in truths:
            try:
                truths[name] = json.loads(Path(path).read_text())
            except (OSError, ValueError):
                pass
    for name in store.policies():
        pred = store.latest_predictions(name)
        if pred is not None:
            lines += render_policy(name, pred, truths.get(name))
    return "\n".join(lines).rstrip() + "\n"

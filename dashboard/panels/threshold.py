"""Threshold panel: the R_nom slider (and the quantile it implies) live-updates tau, anomaly rates,
predicted success with intervals and the ranking; per-factor score histograms with tau; with a
truth file, Spearman rho, mean absolute error and the paper's figure 6 (rank vs rank, predicted
vs true)."""
from __future__ import annotations

from roboart.core.conformal import THRESHOLDS

from .. import plots
from ..text import plain
from .base import Panel, blank, fmt, pct


ALPHA_NOTE = ("_α: the factor's anomaly rate, the share of its scored observations whose score is above τ; "
              "predicted success = 1 − α. kept / not kept: observations whose edits the decisions keep, and "
              "those they do not (the table below says why, per camera)._")


class ThresholdPanel(Panel):
    key = "threshold"

    def build(self) -> None:
        g = self.gui
        self.gui_summary = g.add_markdown("")
        self.gui_r_nom = g.add_slider("R_nom", min=0.01, max=0.99, step=0.01, initial_value=0.65,
                                      hint="nominal success rate; tau is its conformal quantile of S_val scores")
        self.gui_threshold = g.add_dropdown("Threshold", THRESHOLDS, initial_value="conformal")
        self.gui_metrics = g.add_markdown("")
        self.gui_table = g.add_markdown("")
        self.gui_alpha = g.add_markdown(ALPHA_NOTE)
        self.gui_fates = g.add_markdown("")
        with g.add_folder("Score histograms"):
            self.gui_hist = g.add_image(blank(), label="scores per factor; red line = tau", format="png")
        self.gui_fig6_folder = g.add_folder("Predicted vs true (figure 6)")
        with self.gui_fig6_folder:
            self.gui_fig6 = g.add_image(blank(), label="rank vs rank, predicted vs true", format="png")

        # The threshold state the slider was last set from. render() pushes the model's R_nom to the
        # slider only for a new one (another policy, a reload): pushing on every render would undo
        # keystrokes that arrive while a render of the previous value is under way.
        self._slider_source: object | None = None

        @self.gui_r_nom.on_update
        def _(event) -> None:
            if event.client is not None:  # a user moved it (server-side syncs have client None)
                self.model.set_r_nom(round(float(self.gui_r_nom.value), 4))

        @self.gui_threshold.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.set_threshold(self.gui_threshold.value)

    def render(self) -> None:
        th = self.model.threshold
        if th is None:
            self.gui_summary.content = "**No scored policy in this run yet.** Predictions appear here as the run fills in."
            self.gui_table.content = ""
            self.gui_metrics.content = ""
            self.gui_r_nom.disabled = True
            return
        self.gui_r_nom.disabled = False
        if th.r_nom is not None and th is not self._slider_source:
            self._slider_source = th
            if abs(self.gui_r_nom.value - th.r_nom) > 1e-9:
                self.gui_r_nom.value = th.r_nom
        if self.gui_threshold.value != th.threshold:
            self.gui_threshold.value = th.threshold
        d = th.data
        if th.r_nom is None:  # no usable configuration: nothing invented, the user chooses
            self.gui_summary.content = (f"**Policy {plain(d.name)}** · **R_nom is not known** ({plain(th.r_nom_source)}). "
                                        f"Move the slider to the policy's nominal success rate; nothing is "
                                        f"predicted until then.")
            self.gui_table.content = self.gui_metrics.content = ""
            return
        warn = f"\n\n⚠ {plain(th.warning)}" if th.warning else ""
        self.gui_summary.content = (
            f"**Policy {plain(d.name)}** · R_nom = **{th.r_nom:.2f}** (from {plain(th.r_nom_source)}) · quantile level "
            f"⌈(n_val+1)·R_nom⌉/n_val = **{th.quantile_level:.3f}** · "
            f"τ = **{fmt(th.tau, 4)}**  \n"
            f"n_val = {len(d.val_scores)}, k = {plain(d.k)}, |S_nom| = {plain(d.n_nom_used)}, "
            f"score = {plain(d.score_name)}, threshold = {plain(th.threshold)}; "
            f"S_val flagged: {pct(th.detector.val_anomaly_rate_)}{warn}")
        lines = ["| # | factor | α | predicted success | 95% interval | kept / not kept | true |",
                 "|---|---|---|---|---|---|---|"]
        for r in th.rows():
            true = ("–" if r["true_success"] is None else
                    f"{r['true_success']:.2f} (n={plain(r['trials'], one_line=True)})")
            lines.append(f"| {r['rank'] or '–'} | {plain(r['factor'], limit=24, one_line=True)} | {pct(r['anomaly_rate'])} | "
                         f"**{fmt(r['predicted_success'], 2)}** | [{fmt(r['ci_low'], 2)}, {fmt(r['ci_high'], 2)}] | "
                         f"{plain(r['n_kept'])} / {plain(r['n_discarded'])} | {true} |")
        self.gui_table.content = "\n".join(lines) if th.rows() else "_No factor scored yet._"
        self.gui_fates.content = fates_table(self.model.edit_fates())
        met = th.metrics
        if met:
            self.gui_metrics.content = (f"Against the truth file: **Spearman ρ = {fmt(met.get('spearman'), 2)}**, "
                                        f"**mean abs error = {fmt(met.get('mean_abs_error'), 3)}** "
                                        f"over {met.get('n_factors', len(met.get('per_factor', {})))} factors "
                                        f"(paper: ρ 0.8 / 0.10 hybrid, 0.7 / 0.19 diffusion)")
            pub = (getattr(self.model, "published", None) or {}).get(d.name)
            if pub:
                self.gui_metrics.content += "  \n" + published_comparison(th, met, pub)
        else:
            self.gui_metrics.content = "_No truth file for this policy: Spearman ρ and error need real trials._"

    def render_slow(self) -> None:
        """The figures (matplotlib, ~0.3 s each): drawn after the numbers, skipped while the slider moves."""
        th = self.model.threshold
        if th is None or th.predictions is None:
            return
        if th.data.factors:
            self.gui_hist.image = plots.histograms(th)
        fig6 = plots.figure6(th)
        self.gui_fig6.visible = fig6 is not None
        self.gui_fig6_folder.visible = fig6 is not None
        if fig6 is not None:
            self.gui_fig6.image = fig6



def fates_table(fates: dict) -> str:
    """Every edit's fate per factor and camera: kept, rejected by the critic, edit failed (why, grouped)."""
    if not fates:
        return ""
    lines = ["**Every edit's fate** (per camera; an observation is kept when all its cameras' edits are):", "",
             "| factor | camera | kept | critic ✗ | human ✗ | failed | why edits failed |", "|---|---|---|---|---|---|---|"]
    for factor in sorted(fates):
        for cam in sorted(fates[factor]):
            f = fates[factor][cam]
            failed = f["edit_failed"] + f["critic_failed"]
            why = f.reason_text() + ("; " if f.reasons and f["critic_failed"] else "") + (
                f"critic failed ×{f['critic_failed']}" if f["critic_failed"] else "")
            lines.append(f"| {plain(factor, one_line=True)} | {plain(cam, one_line=True)} | {f['kept']} | "
                         f"{f['rejected_critic']} | {f['rejected_human']} | {failed} | {plain(why, one_line=True) or '–'} |")
    return "\n".join(lines)


def published_comparison(th, met: dict, pub: dict) -> str:
    """One line: the published experiment's ρ / error (the README's) and why the page's may differ."""
    det = pub.get("detector") or {}
    n_pub = len(pub.get("factors") or {})
    n_here = met.get("n_factors", len(met.get("per_factor", {})))
    d = th.data
    n_nom_here = d.n_nom_used
    why = []
    if n_here != n_pub:
        why.append(f"{n_here} of its {n_pub} factors scored here")
    if det.get("k") is not None and int(det["k"]) != int(d.k):
        why.append(f"k {plain(d.k)} here, {plain(det['k'])} there")
    if det.get("n_nom") is not None and int(det["n_nom"]) != n_nom_here:
        why.append(f"|S_nom| {n_nom_here} here, {plain(det['n_nom'])} there")
    if det.get("r_nom") is not None and th.r_nom is not None and abs(float(det["r_nom"]) - th.r_nom) > 1e-9:
        why.append(f"R_nom {th.r_nom:.2f} here, {float(det['r_nom']):.2f} there")
    if det.get("threshold") and det["threshold"] != th.threshold:
        why.append(f"{plain(th.threshold)} threshold here, {plain(det['threshold'])} there")
    head = (f"Published experiment (README, sample_data/experiment): ρ {fmt(pub.get('spearman'), 2)} / "
            f"error {fmt(pub.get('mean_abs_error'), 3)} over {n_pub} factors")
    return head + (f"; differs because {', '.join(why)}." if why else "; same settings as here.")

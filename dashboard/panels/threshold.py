"""Threshold panel: the R_nom slider (and the quantile it implies) live-updates tau, anomaly rates,
predicted success with intervals and the ranking; per-factor score histograms with tau; with a
truth file, Spearman rho, mean absolute error and the paper's figure 6 (rank vs rank, predicted
vs true)."""
from __future__ import annotations

import threading

from roboart.core.conformal import THRESHOLDS

from .. import plots
from ..text import Markdown, cell, md
from .base import Panel, blank, fmt, pct


ALPHA_NOTE = Markdown("_α: the factor's anomaly rate, the share of its scored observations whose score is above τ; "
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

        # Slider moves coalesce: viser runs callbacks in a thread pool, and with many reviewers moving
        # sliders the moves queue up behind each other's recomputation; only the latest matters, so
        # one callback at a time applies whatever value is newest and the others just leave theirs.
        self._r_nom_wanted: float | None = None
        self._r_nom_busy = False
        self._r_nom_lock = threading.Lock()

        @self.gui_r_nom.on_update
        def _(event) -> None:
            if event.client is not None:  # a user moved it (server-side syncs have client None)
                self.apply_r_nom(round(float(self.gui_r_nom.value), 4))

        @self.gui_threshold.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.set_threshold(self.gui_threshold.value)

    def apply_r_nom(self, r_nom: float) -> None:
        """Set R_nom from the slider; a move that arrives while one is applied supersedes it."""
        with self._r_nom_lock:
            self._r_nom_wanted = r_nom
            if self._r_nom_busy:
                return  # the callback applying one picks this value up next
            self._r_nom_busy = True
        try:
            while True:
                with self._r_nom_lock:
                    r_nom, self._r_nom_wanted = self._r_nom_wanted, None
                    if r_nom is None:
                        self._r_nom_busy = False
                        return
                self.model.set_r_nom(r_nom)
        except BaseException:
            with self._r_nom_lock:
                self._r_nom_busy = False
            raise

    def render(self) -> None:
        th = self.model.threshold
        if th is None:
            self.gui_summary.content = Markdown("**No scored policy in this run yet.** Predictions appear here as "
                                                "the run fills in.")
            self.gui_table.content = Markdown("")
            self.gui_metrics.content = Markdown("")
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
            self.gui_summary.content = md("**Policy {}** · **R_nom is not known** ({}). Move the slider to the "
                                          "policy's nominal success rate; nothing is predicted until then.",
                                          d.name, th.r_nom_source)
            self.gui_table.content = self.gui_metrics.content = Markdown("")
            return
        warn = md("\n\n⚠ {}", th.warning) if th.warning else Markdown("")
        self.gui_summary.content = md(
            "**Policy {}** · R_nom = **{:.2f}** (from {}) · quantile level ⌈(n_val+1)·R_nom⌉/n_val = **{:.3f}** · "
            "τ = **{}**  \nn_val = {}, k = {}, |S_nom| = {}, score = {}, threshold = {}; S_val flagged: {}{}",
            d.name, th.r_nom, th.r_nom_source, th.quantile_level, fmt(th.tau, 4), len(d.val_scores), d.k,
            d.n_nom_used, d.score_name, th.threshold, pct(th.detector.val_anomaly_rate_), warn)
        lines = [Markdown("| # | factor | α | predicted success | 95% interval | kept / not kept | true |"),
                 Markdown("|---|---|---|---|---|---|---|")]
        for r in th.rows():
            true = (Markdown("–") if r["true_success"] is None else
                    md("{} (n={})", fmt(r["true_success"], 2), cell(r["trials"])))
            lines.append(md("| {} | {} | {} | **{}** | [{}, {}] | {} / {} | {} |", r["rank"] or "–", cell(r["factor"]),
                            pct(r["anomaly_rate"]), fmt(r["predicted_success"], 2), fmt(r["ci_low"], 2),
                            fmt(r["ci_high"], 2), cell(r["n_kept"]), cell(r["n_discarded"]), cell(true)))
        self.gui_table.content = Markdown("\n").join(lines) if th.rows() else Markdown("_No factor scored yet._")
        self.gui_fates.content = fates_table(self.model.edit_fates())
        met = th.metrics
        if met:
            metrics = md("Against the truth file: **Spearman ρ = {}**, **mean abs error = {}** over {} factors "
                         "(paper: ρ 0.8 / 0.10 hybrid, 0.7 / 0.19 diffusion)", fmt(met.get("spearman"), 2),
                         fmt(met.get("mean_abs_error"), 3), met.get("n_factors", len(met.get("per_factor", {}))))
            pub = (getattr(self.model, "published", None) or {}).get(d.name)
            if pub:
                metrics += md("  \n{}", published_comparison(th, met, pub))
            self.gui_metrics.content = metrics
        else:
            self.gui_metrics.content = Markdown("_No truth file for this policy: Spearman ρ and error need real trials._")

    def render_slow(self) -> None:
        """The figures (matplotlib, ~0.3 s each): drawn after the numbers, skipped while the slider moves."""
        th = self.model.threshold
        if th is None or th.predictions is None:
            return
        if th.data.factors:
            self.gui_hist.image = plots.draw("histograms", th)
        fig6 = plots.draw("figure6", th)
        self.gui_fig6.visible = fig6 is not None
        self.gui_fig6_folder.visible = fig6 is not None
        if fig6 is not None:
            self.gui_fig6.image = fig6



def fates_table(fates: dict) -> Markdown:
    """Every edit's fate per factor and camera: kept, rejected by the critic, edit failed (why, grouped)."""
    if not fates:
        return Markdown("")
    lines = [Markdown("**Every edit's fate** (per camera; an observation is kept when all its cameras' edits are):"),
             Markdown(""), Markdown("| factor | camera | kept | critic ✗ | human ✗ | failed | why edits failed |"),
             Markdown("|---|---|---|---|---|---|---|")]
    for factor in sorted(fates):
        for cam in sorted(fates[factor]):
            f = fates[factor][cam]
            failed = f["edit_failed"] + f["critic_failed"]
            why = f.reason_text() + ("; " if f.reasons and f["critic_failed"] else "") + (
                f"critic failed ×{f['critic_failed']}" if f["critic_failed"] else "")
            lines.append(md("| {} | {} | {} | {} | {} | {} | {} |", cell(factor), cell(cam), f["kept"],
                            f["rejected_critic"], f["rejected_human"], failed, cell(why) if why else Markdown("–")))
    return Markdown("\n").join(lines)


def published_comparison(th, met: dict, pub: dict) -> Markdown:
    """One line: the published experiment's ρ / error (the README's) and why the page's may differ."""
    det = pub.get("detector") or {}
    n_pub = len(pub.get("factors") or {})
    n_here = met.get("n_factors", len(met.get("per_factor", {})))
    d = th.data
    n_nom_here = d.n_nom_used
    why = []
    if n_here != n_pub:
        why.append(md("{} of its {} factors scored here", n_here, n_pub))
    if det.get("k") is not None and det["k"] != d.k:
        why.append(md("k {} here, {} there", d.k, det["k"]))
    if det.get("n_nom") is not None and det["n_nom"] != n_nom_here:
        why.append(md("|S_nom| {} here, {} there", n_nom_here, det["n_nom"]))
    r_pub = det.get("r_nom")
    if isinstance(r_pub, (int, float)) and th.r_nom is not None and abs(float(r_pub) - th.r_nom) > 1e-9:
        why.append(md("R_nom {:.2f} here, {:.2f} there", th.r_nom, float(r_pub)))
    if det.get("threshold") and det["threshold"] != th.threshold:
        why.append(md("{} threshold here, {} there", th.threshold, det["threshold"]))
    head = md("Published experiment (README, sample_data/experiment): ρ {} / error {} over {} factors",
              fmt(pub.get("spearman"), 2), fmt(pub.get("mean_abs_error"), 3), n_pub)
    return head + (md("; differs because {}.", Markdown(", ").join(why)) if why else Markdown("; same settings as here."))

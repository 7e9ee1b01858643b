"""Policies panel: switch between the run's policies, or compare them side by side."""
from __future__ import annotations

from .. import plots
from ..text import Markdown, cell, md
from .base import Panel, blank, fmt


class PoliciesPanel(Panel):
    key = "policies"

    def build(self) -> None:
        g = self.gui
        names = tuple(self.model.policies) or ("(none)",)
        self.gui_policy = g.add_dropdown("Policy", names, initial_value=names[0])
        self.gui_compare = g.add_checkbox("Compare side by side", False)
        self.gui_table = g.add_markdown("")
        self.gui_plot = g.add_image(blank(), label="predicted success per policy", format="png", visible=False)

        @self.gui_policy.on_update
        def _(event) -> None:
            if event.client is not None and self.gui_policy.value in self.model.policies:
                self.model.set_policy(self.gui_policy.value)

        @self.gui_compare.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.set_compare(self.gui_compare.value)

    def render(self) -> None:
        m = self.model
        names = tuple(m.policies) or ("(none)",)
        if tuple(self.gui_policy.options) != names:
            self.gui_policy.options = names
        if m.current_policy and self.gui_policy.value != m.current_policy:
            self.gui_policy.value = m.current_policy
        if self.gui_compare.value != m.compare:
            self.gui_compare.value = m.compare
        ths = [m.thresholds[p] for p in m.policies]
        if not ths:
            self.gui_table.content = Markdown("_No policy scored yet._")
            return
        shown = ths if m.compare else [m.thresholds[m.current_policy]]
        names = [cell(t.data.name) for t in shown]
        head = Markdown("| factor | ") + Markdown(" | ").join(md("{} pred. | {} true", n, n) for n in names) + Markdown(" |")
        sep = Markdown("|---|" + "---|---|" * len(shown))
        factors: list[str] = []
        for t in shown:
            factors += [f for f in t.data.factors if f not in factors]
        lines = [head, sep]
        for f in factors:
            cells = []
            for t in shown:
                fp = None if t.predictions is None else t.predictions.factors.get(f)
                tr = ((t.data.truth or {}).get("factors") or {}).get(f, {}).get("success_rate")
                cells += [fmt(None if fp is None else fp.predicted_success, 2), cell(fmt(tr, 2))]
            lines.append(md("| {} | ", cell(f)) + Markdown(" | ").join(cells) + Markdown(" |"))
        summary = []
        for t in shown:
            met = t.metrics or {}
            summary.append(md("**{}**: R_nom {}, τ {}, most adverse {}; ρ {}, error {}", t.data.name, fmt(t.r_nom, 2),
                              fmt(t.tau, 4), ", ".join(t.ranking[:3]) or "–", fmt(met.get("spearman"), 2),
                              fmt(met.get("mean_abs_error"), 3)))
        self.gui_table.content = Markdown("  \n").join(summary) + Markdown("\n\n") + Markdown("\n").join(lines)

    def render_slow(self) -> None:
        m = self.model
        if not m.thresholds or m.current_policy not in m.thresholds:
            return
        shown = [m.thresholds[p] for p in m.policies] if m.compare else [m.thresholds[m.current_policy]]
        shown = [t for t in shown if t.predictions is not None]  # an unknown R_nom predicts nothing
        self.gui_plot.visible = bool(shown)
        if not shown:
            return
        self.gui_plot.image = plots.draw("compare", shown)

"""Factors panel: the run's factors (and the library's), their per-camera prompts and edit program
(both editable), a typed prompt that becomes a new factor shown as editable program rows before it
runs, and "Run" in the background with a progress bar."""
from __future__ import annotations

from typing import Any

from ..programs import factor_from_rows, resolve_edit, rows_text
from ..text import Markdown, md
from .base import Panel, fmt


class FactorsPanel(Panel):
    key = "factors"

    def build(self) -> None:
        g = self.gui
        self._pending: Any = None  # the factor a typed prompt was interpreted as
        self.gui_factor = g.add_dropdown("Factor", ("(none)",), initial_value="(none)")
        self.gui_info = g.add_markdown("")
        self.gui_prompts = {cam: g.add_text(f"Prompt: {cam}", "", multiline=True) for cam in self.model.cameras}
        self.gui_rows = g.add_text("Program (one op per row)", "", multiline=True,
                                   hint="what the offline editor runs; edit a row, then Run")
        self.gui_run = g.add_button("Run this factor", icon=None, hint="edit, critique, embed and score it")
        self.gui_run_info = g.add_markdown("")
        with g.add_folder("New factor from a prompt"):
            self.gui_new_text = g.add_text("Prompt", "", hint='e.g. "yellow light" or "a purple mat"')
            self.gui_new_name = g.add_text("Name (optional)", "")
            self.gui_interpret = g.add_button("Interpret")
            self.gui_new_info = g.add_markdown(Markdown("_Type a prompt and press Interpret._"))
            self.gui_new_rows = g.add_text("Understood as (one op per row)", "", multiline=True,
                                           hint="edit the rows before running; they are what runs")
            self.gui_new_run = g.add_button("Add and run", disabled=True)
        self.gui_progress = g.add_progress_bar(0.0, animated=False)
        self.gui_job = g.add_markdown("")
        self.gui_list = g.add_markdown("")

        @self.gui_factor.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.dirty.mark("factors")

        @self.gui_run.on_click
        def _(_event) -> None:
            f = self.model.library_factor(self.gui_factor.value)
            if f is None:
                return
            self._run_selected(f)

        @self.gui_interpret.on_click
        def _(_event) -> None:
            self._interpret()

        @self.gui_new_run.on_click
        def _(_event) -> None:
            if self._pending is not None:
                try:  # the rows as edited are what runs
                    self._pending = factor_from_rows(self.gui_new_rows.value, self._pending, list(self.model.cameras))
                except Exception as exc:  # ProgramError: names the row and field
                    self.gui_new_info.content = md("**Rows not valid:** {}", exc)
                    return
                self.model.run_factor(self._pending)
                self.gui_new_info.content = md("Running **{}** in the background.", self._pending.name)
                self._launched = self._pending.name
                self._pending = None
                self.gui_new_run.disabled = True

    def _interpret(self) -> None:
        text = self.gui_new_text.value.strip()
        if not text:
            self.gui_new_info.content = Markdown("_Type a prompt first._")
            return
        try:
            factor, explanation = self.model.interpret(text, self.gui_new_name.value.strip() or None)
        except Exception as exc:  # RoboartError: the message says what was not understood
            self._pending = None
            self.gui_new_run.disabled = True
            self.gui_new_info.content = md("**Not understood:** {}", exc)
            return
        self._pending = factor
        self.gui_new_run.disabled = False
        self.gui_new_rows.value = rows_text(factor.program)
        self.gui_new_info.content = (md("**{}** ({}: {}): {}  \n", factor.name, factor.kind, factor.program.describe(),
                                        explanation)
                                     + Markdown("  \n").join(md("{}: _{}_", cam, p) for cam, p in factor.prompts.items()))

    def _run_selected(self, f) -> None:
        """Run the selected factor as edited: its program rows, and its prompts (which the offline
        editor reads as a program, saying when an edit changes nothing)."""
        cams = list(self.model.cameras)
        prompts = {cam: h.value for cam, h in self.gui_prompts.items()}
        editor = getattr(getattr(self.model.config, "editor", None), "name", "procedural") or "procedural"
        try:
            rows_factor = factor_from_rows(self.gui_rows.value, f, cams) if self.gui_rows.value.strip() else f
        except Exception as exc:  # ProgramError naming the row
            self.gui_run_info.content = md("**Rows not valid:** {}", exc)
            return
        if rows_factor.program.to_json() != f.program.to_json():
            run, msg = rows_factor, f"running the edited rows: {rows_factor.program.describe()}"
        else:
            out = resolve_edit(f, prompts, editor, cams)
            run, msg = out.factor, out.message
        self.gui_run_info.content = md("{}", msg) if msg else Markdown("")
        self.model.run_factor(run)

    def render(self) -> None:
        m = self.model
        names = m.library_names()
        options = tuple(names) if names else ("(none)",)
        if tuple(self.gui_factor.options) != options:
            self.gui_factor.options = options
        f = m.library_factor(self.gui_factor.value)
        th = m.threshold
        if f is not None:
            fp = th.predictions.factors.get(f.name) if th is not None and th.predictions is not None else None
            state = Markdown("not run yet") if fp is None else md(
                "predicted success **{}** for {} ({} kept, {} not kept)", fmt(fp.predicted_success, 2),
                th.data.name, fp.n_kept, fp.n_discarded)
            fates = m.edit_fates().get(f.name) or {}
            edits = Markdown("").join(md("  \n{} edits: {}", cam, fates[cam].line()) for cam in sorted(fates))
            self.gui_info.content = md("**{}** · {} · {}  \ncritic instruction: _{}_  \n{}{}", f.name, f.kind,
                                       f.program.describe(), f.instruction, state, edits)
            if getattr(self, "_shown", None) != f.name:  # load the prompts when the selection changes
                for cam, h in self.gui_prompts.items():
                    h.value = f.prompts.get(cam, "")
                self.gui_rows.value = rows_text(f.program)
                self.gui_run_info.content = Markdown("")
                self._shown = f.name
        jobs = list(m.jobs.jobs.values())
        launched = getattr(self, "_launched", None)
        st = m.jobs.jobs.get(launched) if launched else None
        if st is not None and st.state in ("done", "failed"):
            self.gui_new_info.content = (md("**{}** is scored: see Threshold and Review.", launched)
                                         if st.state == "done" else md("**{}** FAILED: {}", launched, st.message))
            self._launched = None
        running = [j for j in jobs if j.state in ("queued", "running")]
        if running:
            j = running[0]
            self.gui_progress.value = 100.0 * j.progress
            self.gui_progress.animated = True
            self.gui_job.content = md("**{}**: {} {}", j.name, j.state, j.message) + (
                md(" (+{} queued)", len(running) - 1) if len(running) > 1 else "")
        else:
            self.gui_progress.animated = False
            self.gui_progress.value = 100.0 if jobs else 0.0
            last = max(jobs, key=lambda j: j.finished or 0) if jobs else None
            self.gui_job.content = Markdown("") if last is None else (
                md("**{}** done", last.name) if last.state == "done" else
                md("**{}** FAILED: {}", last.name, last.message))
        done = set(th.data.factors) if th is not None else set()
        self.gui_list.content = (Markdown("Factors: ")
                                 + Markdown(", ").join(md("**{}**", n) if n in done else md("{}", n) for n in names)
                                 + Markdown("  \n_(bold = scored for the current policy)_"))

"""Neighbours panel: for the selected observation, its k nearest nominal observations (images and
cosine distances) and its anomaly score against tau."""
from __future__ import annotations

from .base import Panel, blank, fit_image, fmt

MAX_NEIGHBOURS = 10


class NeighboursPanel(Panel):
    key = "neighbours"

    def build(self) -> None:
        g = self.gui
        self.gui_camera = g.add_dropdown("Camera", tuple(self.model.cameras), initial_value=self.model.cameras[0])
        self.gui_summary = g.add_markdown("_Select an observation in Review or click a point in the Map._")
        self.gui_query = g.add_image(blank(), label="selected", format="png", visible=False)
        self.gui_images = [g.add_image(blank(), label="", format="png", visible=False) for _ in range(MAX_NEIGHBOURS)]

        @self.gui_camera.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.dirty.mark("neighbours")

    def render(self) -> None:
        m = self.model
        nb = m.neighbours()
        if nb is None:
            return
        cam = self.gui_camera.value
        if nb.get("missing"):
            self.gui_summary.content = (f"**{nb['obs_id']}** ({nb['factor']}) has no embedding for "
                                        f"{m.current_policy}: the critic discarded it, or it is not embedded yet.")
            self.gui_query.visible = False
            for h in self.gui_images:
                h.visible = False
            return
        verdict = "ANOMALOUS" if nb["flagged"] else "nominal"
        self.gui_summary.content = (
            f"**{nb['obs_id']}** ({nb['factor']}, policy {m.current_policy}): score **{fmt(nb['score'], 4)}** "
            f"vs τ **{fmt(nb['tau'], 4)}** → **{verdict}**  \n"
            f"mean of the k = {len(nb['ids'])} nearest cosine distances to S_nom")
        img = self._query_image(nb["factor"], nb["obs_id"], cam)
        self.gui_query.visible = img is not None
        if img is not None:
            self.gui_query.image = fit_image(img)
            self.gui_query.label = f"selected ({nb['factor']}, {cam})"
        for i, h in enumerate(self.gui_images):
            if i < len(nb["ids"]):
                nimg = m.original(nb["ids"][i], cam, set_name="nominal")
                h.visible = True
                h.image = fit_image(nimg) if nimg is not None else blank()
                h.label = f"#{i + 1} {nb['ids'][i]} · d = {nb['distances'][i]:.4f}"
            else:
                h.visible = False

    def _query_image(self, factor: str, obs_id: str, cam: str):
        m = self.model
        if factor == "nominal":
            return m.original(obs_id, cam, set_name="nominal")
        dec = m.store.effective_decision(obs_id, factor, cam)
        cands = m.store.candidates(obs_id, factor, cam)
        if dec is not None and dec.accepted and dec.best is not None and dec.best < len(cands):
            return m.store.load_image(cands[dec.best][1])
        return m.original(obs_id, cam)

"""Neighbours panel: for the selected observation, its k nearest nominal observations (images and
cosine distances) and its anomaly score against tau."""
from __future__ import annotations

from ..text import Markdown, md
from .base import Panel, blank, fmt, montage

MAX_NEIGHBOURS = 10
NO_SELECTION = Markdown("_Select an observation in Review or click a point in the Map._")


class NeighboursPanel(Panel):
    key = "neighbours"

    def build(self) -> None:
        g = self.gui
        self.gui_camera = g.add_dropdown("Camera", tuple(self.model.cameras), initial_value=self.model.cameras[0])
        self.gui_summary = g.add_markdown(NO_SELECTION)
        self.gui_images = g.add_image(blank(), label="selected (framed) and its nearest S_nom observations",
                                      format="png", visible=False)
        self.gui_ids = g.add_markdown("")

        @self.gui_camera.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.dirty.mark("neighbours")

    def render(self) -> None:
        pass  # the kNN search (torch) runs in render_slow, after the page is served

    def render_slow(self) -> None:
        m = self.model
        nb = m.neighbours()
        if nb is None or nb.get("missing"):  # every text below follows the state: no stale neighbours
            self.gui_images.visible = False
            self.gui_ids.content = Markdown("")
            self.gui_summary.content = (NO_SELECTION if nb is None else
                                        md("**{}** ({}) has no embedding for {}: {}.", nb["obs_id"], nb["factor"],
                                           m.current_policy, m.why_no_embedding(nb["factor"], nb["obs_id"])))
            return
        cam = self.gui_camera.value
        verdict = "ANOMALOUS" if nb["flagged"] else "nominal"
        self.gui_summary.content = md(
            "**{}** ({}, policy {}): score **{}** vs τ **{}** → **{}**  \n"
            "mean of the k = {} nearest cosine distances to S_nom", nb["obs_id"], nb["factor"], m.current_policy,
            fmt(nb["score"], 4), fmt(nb["tau"], 4), verdict, len(nb["ids"]))
        img = self._query_image(nb["factor"], nb["obs_id"], cam)
        imgs, labels = [img if img is not None else blank()], ["selected"]
        for i, (oid, d) in enumerate(zip(nb["ids"][:MAX_NEIGHBOURS], nb["distances"])):
            nimg = m.original(oid, cam, set_name="nominal")
            imgs.append(nimg if nimg is not None else blank())
            labels.append(f"#{i + 1} d={d:.3f}")
        self.gui_images.visible = True
        self.gui_images.image = montage(imgs, labels, 0, color=(200, 40, 60), tile=96)
        self.gui_ids.content = Markdown("  \n").join(md("#{} **{}** · cosine distance {:.4f}", i + 1, oid, d)
                                                     for i, (oid, d) in enumerate(zip(nb["ids"], nb["distances"])))

    def _query_image(self, factor: str, obs_id: str, cam: str):
        m = self.model
        if factor == "nominal":
            return m.original(obs_id, cam, set_name="nominal")
        dec = m.store.effective_decision(obs_id, factor, cam)
        cands = m.store.candidates(obs_id, factor, cam)
        if dec is not None and dec.accepted and dec.best is not None and dec.best < len(cands):
            return m.store.load_image(cands[dec.best][1])
        return m.original(obs_id, cam)

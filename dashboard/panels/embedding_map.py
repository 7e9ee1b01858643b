"""Embedding map panel: a 3-D PCA projection of nominal and edited embeddings in viser's scene,
coloured by factor or by anomaly flag; clicking a point selects that observation."""
from __future__ import annotations

import numpy as np

from ..embedding_map import FLAG_COLOR, NOMINAL_COLOR, OK_COLOR, factor_color
from ..policydata import NOMINAL
from ..text import Html, Markdown, html, md
from .base import Panel


CLICK_HINT = Markdown("Click a point in the 3-D view to select its observation.")
NO_EMBEDDINGS = Markdown("_No embeddings in this run yet._")


AXIS_LENGTH = 0.6  # the points lie in a unit-ish box


class EmbeddingMapPanel(Panel):
    key = "embedding_map"

    def build(self) -> None:
        g = self.gui
        self.gui_mode = g.add_dropdown("Colour by", ("factor", "anomaly flag"), initial_value="factor")
        self.gui_nominal = g.add_checkbox("Show nominal (S_nom)", True)
        self.gui_size = g.add_slider("Point size", min=0.005, max=0.08, step=0.005, initial_value=0.02)
        self.gui_legend = g.add_html(Html(""))
        self.gui_info = g.add_markdown(CLICK_HINT)
        self._clouds: dict[str, object] = {}
        self._marker = None
        self._shown_policy = None

        for h in (self.gui_mode, self.gui_nominal, self.gui_size):
            h.on_update(lambda event: self.model.dirty.mark("embedding_map"))

        @self.server.scene.on_click()
        def _(event) -> None:
            client = getattr(event, "client", None)  # the clicking tab's review session goes to the point
            session = None if client is None else self.model.sessions.get(f"tab-{client.client_id}")
            hit = self.model.pick(event.ray_origin, event.ray_direction, max_distance=max(0.04, self.gui_size.value),
                                  session=session)
            if hit is None:
                return
            self.gui_info.content = _selected(hit[0], hit[1])

    def render(self) -> None:
        pass  # everything here is drawn by render_slow, after the numbers of the other panels

    def render_slow(self) -> None:
        m = self.model
        emap = m.embedding_map()
        scene = self.server.scene
        if emap is None:
            for h in list(self._clouds.values()) + ([self._marker] if self._marker is not None else []):
                h.remove()
            self._clouds, self._marker = {}, None
            self.gui_legend.content = Html("")
            self.gui_info.content = NO_EMBEDDINGS
            return
        th = m.threshold
        flags = {f: th.flags(f) for f in th.data.factors} if th is not None else None
        mode = "flag" if self.gui_mode.value == "anomaly flag" else "factor"
        colors = emap.colors(flags, mode)
        groups: dict[str, list[int]] = {}
        for i, (f, _o) in enumerate(emap.labels):
            groups.setdefault(f, []).append(i)
        if self._shown_policy != m.current_policy:
            for h in self._clouds.values():
                h.remove()
            self._clouds = {}
            self._shown_policy = m.current_policy
        fresh: dict[str, object] = {}
        size = self.gui_size.value
        for f, rows in groups.items():
            if f == NOMINAL and not self.gui_nominal.value:
                continue
            idx = np.asarray(rows)
            if f == NOMINAL or flags is None or f not in flags:
                parts = {f"/map/{f}": (idx, size * (0.7 if f == NOMINAL else 1.0))}
            else:  # both at once: colour = factor (or flag), size = flag (anomalous points are larger)
                row_of = {o: i for i, o in enumerate(th.data.factors[f].obs_ids)}
                flagged = np.array([bool(flags[f][row_of[emap.labels[i][1]]]) for i in idx])
                parts = {f"/map/{f}-anomalous": (idx[flagged], size * 1.6), f"/map/{f}-ok": (idx[~flagged], size)}
            for name, (sub, sz) in parts.items():
                if len(sub):
                    fresh[name] = scene.add_point_cloud(name, points=emap.points[sub], colors=colors[sub],
                                                        point_size=sz, point_shape="circle")
        for name, h in self._clouds.items():
            if name not in fresh:
                h.remove()
        self._clouds = fresh
        if getattr(self, "_axes", None) is None:  # the map's axes: S_nom's first three principal components
            self._axes = [scene.add_frame("/map/axes", axes_length=AXIS_LENGTH, axes_radius=0.004)]
            for i, name in enumerate(("PC1", "PC2", "PC3")):
                pos = [0.0, 0.0, 0.0]
                pos[i] = AXIS_LENGTH * 1.1
                self._axes.append(scene.add_label(f"/map/axis-{name}", name, position=tuple(pos)))
        sel = m.selection
        pos = None
        if sel.obs_id is not None:
            try:
                pos = emap.points[emap.labels.index((sel.factor, sel.obs_id))]
            except ValueError:
                pos = None
        # the text follows the state: a cold fill's first map replaces "no embeddings", a selection
        # made in Review (or gone) shows here too
        self.gui_info.content = _selected(sel.factor, sel.obs_id) if sel.obs_id is not None else CLICK_HINT
        if pos is not None:
            self._marker = scene.add_icosphere("/map/selected", radius=self.gui_size.value * 0.9,
                                               color=(255, 215, 0), position=tuple(float(v) for v in pos))
        elif self._marker is not None:
            self._marker.remove()
            self._marker = None
        names = list(th.data.factors) if th is not None else []
        if mode == "flag":
            items = [("S_nom", NOMINAL_COLOR), ("anomalous (score > τ)", FLAG_COLOR), ("nominal-looking", OK_COLOR)]
        else:
            items = [("S_nom", NOMINAL_COLOR)] + [(n, factor_color(names, n)) for n in names]
        self.gui_legend.content = html("<div style='font-size:0.8em'>{}<br>large points: anomalous (score &gt; τ). "
                                       "Axes: the first three principal components of S_nom's embeddings "
                                       "(PC1 red, PC2 green, PC3 blue)</div>",
                                       Html(" ").join(html("<span style='white-space:nowrap'><span style='color:rgb("
                                                           "{:d},{:d},{:d})'>●</span> {}</span>", int(c[0]), int(c[1]),
                                                           int(c[2]), n) for n, c in items))


def _selected(factor: str, obs_id: str) -> Markdown:
    return md("Selected **{}** ({}) — see Review and Neighbours.", obs_id, factor)

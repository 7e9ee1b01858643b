"""The dashboard's panel arrangement: which tabs exist, in which order, and the viser theme.

Pure data and one pure function, so that the app, the tests and the docs agree on one layout.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PanelSpec:
    key: str  # module name in roboart.dashboard.panels
    title: str  # tab label
    icon: str | None = None  # optional viser Icon name (each costs ~0.1 s at start-up: none by default)


# Order of the tabs in the control panel: the workflow of section 4 (factors -> edits -> scores).
PANELS: tuple[PanelSpec, ...] = (
    PanelSpec("threshold", "Threshold"),
    PanelSpec("factors", "Factors"),
    PanelSpec("review", "Queue"),
    PanelSpec("neighbours", "Neighbours"),
    PanelSpec("embedding_map", "Map"),
    PanelSpec("policies", "Policies"),
)

# The control panel is wide and docked on the right (DOCK): tables and histograms need the room.
# The observation under review fills the rest of the page: the workbench, a panel docked on the
# left WORKBENCH_WIDTH px wide (1600 px page = 384 px control panel + 1096 px workbench + viser's
# 120 px minimum of 3-D canvas). The embedding map is the other view: the workbench minimized,
# the 3-D canvas takes the page.
DOCK = "right"
WORKBENCH_WIDTH = 1096
WORKBENCH_TITLE = "Review"
THEME: dict[str, Any] = {
    "control_width": "large",
    "dark_mode": False,
    "show_logo": False,
    "brand_color": (200, 40, 60),
}


def dashboard_layout() -> dict[str, Any]:
    """The layout as data: ``{"panels": [(key, title, icon), ...], "theme": {...}}``."""
    return {"panels": [(p.key, p.title, p.icon) for p in PANELS], "theme": dict(THEME), "dock": DOCK,
            "workbench": {"title": WORKBENCH_TITLE, "width": WORKBENCH_WIDTH}}

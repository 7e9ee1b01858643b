"""The panel base class and small helpers shared by the panels.

A panel's GUI is a :class:`~roboart.dashboard.text.SafeGui`: its Markdown and HTML elements show
only :class:`~roboart.dashboard.text.Markdown` / :class:`~roboart.dashboard.text.Html`, built with
``md(...)`` / ``html(...)`` templates whose arguments are escaped (see ``dashboard/text.py``).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..text import Markdown, SafeGui, num


class Panel:
    """A group of viser GUI handles showing one part of a :class:`DashboardModel`."""

    key = "panel"

    def __init__(self, server: Any, model: Any) -> None:
        self.server = server
        self.model = model
        self.gui = SafeGui(server.gui)  # Markdown / HTML elements take only escaped markup

    def build(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def render(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


def fmt(v: Any, digits: int = 3) -> Markdown:
    """A number for the page (``digits`` decimals); anything that is not a number, escaped as text."""
    return num(v, digits)


def pct(v: Any) -> Markdown:
    if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) and np.isfinite(v):
        return Markdown(f"{100 * float(v):.0f}%")
    return num(v)


def blank(h: int = 8, w: int = 8) -> np.ndarray:
    return np.full((h, w, 3), 235, np.uint8)


def montage(images: list[np.ndarray], labels: list[str], highlight: int | None = None,
            color: tuple[int, int, int] = (40, 170, 60), tile: int = 128) -> np.ndarray:
    """Images side by side with a caption under each; ``highlight`` gets a coloured frame."""
    from PIL import Image, ImageDraw, ImageFont

    try:
        font = ImageFont.load_default(size=14)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    pad, cap = 4, 18
    W = len(images) * (tile + pad) + pad
    canvas = Image.new("RGB", (max(W, 1), tile + cap + 2 * pad), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for i, (img, label) in enumerate(zip(images, labels)):
        im = Image.fromarray(np.asarray(img, np.uint8))
        scale = tile / max(im.size)
        im = im.resize((max(1, round(im.size[0] * scale)), max(1, round(im.size[1] * scale))), Image.NEAREST)
        x = pad + i * (tile + pad)
        canvas.paste(im, (x, pad))
        if i == highlight:
            draw.rectangle([x - 2, pad - 2, x + im.size[0] + 1, pad + im.size[1] + 1], outline=color, width=4)
        draw.text((x, pad + tile + 1), label, fill=(0, 0, 0) if i != highlight else color, font=font)
    return np.asarray(canvas)

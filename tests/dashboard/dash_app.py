"""A real viser server under a dashboard model, without a browser: the panel-text tests' helpers."""
from __future__ import annotations

import contextlib
from typing import Iterator


def render(app) -> None:
    """One full render of every dirty panel, figures and kNN searches too."""
    names = app.model.dirty.take() | set(app.panels) | {"status"}
    app.render(names)
    app.render_slow()
    assert not app.render_errors, app.render_errors


@contextlib.contextmanager
def app_factory() -> Iterator:
    """A started-and-rendered DashboardApp factory (port 0); every server is stopped afterwards."""
    from roboart.dashboard.app import DashboardApp

    apps = []

    def make(model):
        app = DashboardApp(model, host="127.0.0.1", port=0)
        apps.append(app)
        render(app)
        return app

    try:
        yield make
    finally:
        for app in apps:
            app.server.stop()

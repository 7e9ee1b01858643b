"""The viser app: wires the panels to a :class:`~roboart.dashboard.model.DashboardModel`.

Following viser's own examples: handles are named ``gui_*`` and grouped in folders and tabs;
callbacks only call model methods (which set state and mark panels dirty); one render thread
applies dirty panels inside ``server.atomic()`` (all changes since the last render in one: a later
state supersedes a pending one) and does the debounced work (persisting threshold changes,
re-writing the audit recording). The heavy work (figures, the kNN neighbours, the 3-D map) runs in
a second thread once changes rest for ``SLOW_SETTLE_S``, outside ``server.atomic()`` (viser sends
no message at all while an atomic block is open, so a figure drawn inside one held back every
client's updates), and it gives up as soon as a newer state arrives: with many reviewers at once,
their numbers keep coming while figures wait. GUI state lives on the server and is shared:
several tabs see the same threshold, factors and map, and a tab that reconnects gets the current
state; but each tab reviews on its own (viser's per-client handles): its Queue panel and workbench
are built for that client on a review session of its own (queue position, filters, reviewer name,
keyboard shortcuts), and the decisions, stored in the run, show in every tab.

Binds 127.0.0.1 by default (viser's own default is 0.0.0.0): exposing the machine is an opt-in.
Only the dashboard's own page may drive it (origin.py: other Origins are refused, ``allow_origins``
adds some), no other page may frame it (every response says so; ``allow_frame_from`` names pages
that may), and it serves on the port asked for or fails in one line (port.py).
"""
from __future__ import annotations

import threading
import time
import traceback
from typing import Any, Callable, Iterable

from roboart.layouts.dashboard import DOCK, PANELS, THEME, WORKBENCH_TITLE, WORKBENCH_WIDTH

from .model import DashboardModel
from .origin import FramePolicy, OriginCheck, allowed_origins, check_origins, guard, is_loopback
from .port import PortInUse, check_free, in_use_message
from .text import Markdown, SafeGui, md
from .panels.embedding_map import EmbeddingMapPanel
from .panels.factors import FactorsPanel
from .panels.neighbours import NeighboursPanel
from .panels.policies import PoliciesPanel
from .panels.review import ReviewPanel
from .panels.search import SearchPanel
from .panels.threshold import ThresholdPanel
from .panels.workbench import WorkbenchPanel

PANEL_CLASSES = {c.key: c for c in (ThresholdPanel, FactorsPanel, ReviewPanel, NeighboursPanel,
                                    EmbeddingMapPanel, PoliciesPanel)}

PER_TAB = ("review", "workbench")  # each browser tab has its own of these (its own review session)
THRESHOLD_SETTLE_S = 0.5  # a threshold is recorded once the slider rests this long
AUDIT_SETTLE_S = 2.0  # the audit recording is re-written once changes rest this long
# Figures (matplotlib) hold the GIL for a while: they wait this long after start-up and after a
# browser connects, so that the page (viser's client bundle and the numbers) is served first.
QUIET_AFTER_CONNECT_S = 2.5
SLOW_SETTLE_S = 1.0  # heavy work waits until changes rest this long (a later state would supersede it)


def short_path(path: Any, most: int = 40) -> str:
    """A run directory for the header: the home directory as ~, a long one as …/its last two parts."""
    from pathlib import Path

    p = Path(path)
    try:
        text = "~/" + str(p.relative_to(Path.home()))
    except ValueError:
        text = str(p)
    return text if len(text) <= most else "…/" + "/".join(p.parts[-2:])


class DashboardApp:
    """A running dashboard: ``DashboardApp(model).start()``; ``url``; ``stop()``.

    ``DashboardApp(None, ...)`` serves the page at once (it says the run is loading) and
    :meth:`attach` builds the panels on a model made meanwhile: the browser loads viser's client
    while the run is read (the sample's first start is then not their sum)."""

    def __init__(self, model: DashboardModel | None, host: str = "127.0.0.1", port: int = 8080,
                 title: str = "roboart", allow_origins: Iterable[str] = (),
                 allow_frame_from: Iterable[str] = ()) -> None:
        import viser

        self.model = model
        extra = check_origins(allow_origins)  # a malformed one: one line, before anything starts
        self.frame_policy = FramePolicy(allow_frame_from)  # default: no page may frame the dashboard
        check_free(host, port)
        self.origin_check = OriginCheck()  # refuses every page until the port is known
        self.server = None
        try:
            with guard(self.origin_check, self.frame_policy):
                self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
            if port and self.server.get_port() != port:  # taken since check_free; viser moved on
                raise PortInUse(in_use_message(host, port))
        except BaseException:
            if self.server is not None:
                self.server.stop()
            raise
        self.origin_check.allowed = frozenset(allowed_origins(host, self.server.get_port(), extra))
        self.server.gui.configure_theme(**THEME)
        main = getattr(self.server.gui, "main_panel", None)
        if main is not None and hasattr(main, f"dock_{DOCK}"):
            getattr(main, f"dock_{DOCK}")()
        self.renders = 0
        self.render_errors: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._quiet_until = time.time() + QUIET_AFTER_CONNECT_S
        self._connected = False  # a browser has connected since the start
        self.client_panels: dict[int, dict[str, Any]] = {}  # client id -> its review and workbench panels
        self._clients_lock = threading.Lock()
        self._slow: set[str] = set()  # panels whose heavy part is still to be drawn for the latest state
        self._slow_lock = threading.Lock()
        self._slow_wanted = threading.Event()
        self._changed_at = 0.0
        self._slow_thread: threading.Thread | None = None
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._loading = None
        if model is None:
            self._loading = SafeGui(self.server.gui).add_markdown(Markdown("**roboart** · loading the run…"))
        else:
            self._build()

    def attach(self, model: DashboardModel) -> "DashboardApp":
        """Build the panels on ``model`` (for an app started with ``DashboardApp(None, ...)``)."""
        self.model = model
        if self._loading is not None:
            self._loading.remove()
            self._loading = None
        self._build()
        return self

    def _on_connect(self, client: Any) -> None:
        self._quiet_until = time.time() + QUIET_AFTER_CONNECT_S
        self._connected = True
        if self.model is not None and getattr(self, "panels", None):
            self._build_client(client)

    def _build_client(self, client: Any) -> None:
        """This browser tab's own Queue panel and workbench, on a review session of its own."""
        m = self.model
        with self._clients_lock:
            if client.client_id in self.client_panels:
                return
            session = m.new_session(f"tab-{client.client_id}")
            panels: dict[str, Any] = {}
            for key, cls, where in (("review", ReviewPanel, self._review_tab), ("workbench", WorkbenchPanel,
                                                                                 self._workbench_tab)):
                panel = cls(self.server, m)
                panel.gui, panel.session, panel.client = SafeGui(client.gui), session, client
                with where:
                    panel.build()
                panels[key] = panel
            self.client_panels[client.client_id] = panels
        with client.atomic():
            for panel in panels.values():
                self._guard(panel.render)
        with self._slow_lock:
            self._slow.add("workbench")
        self._slow_wanted.set()

    def _on_disconnect(self, client: Any) -> None:
        with self._clients_lock:
            panels = self.client_panels.pop(client.client_id, None)
        if panels is not None and self.model is not None:
            self.model.drop_session(panels["review"].session.key)

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def _build(self) -> None:
        gui, m = SafeGui(self.server.gui), self.model  # Markdown / HTML elements take only escaped markup
        self.gui_header = gui.add_markdown("")
        self.gui_view = gui.add_button_group("View", ("Review", "Map"))
        self.gui_audit = gui.add_button("Write audit recording now", hint="audit.rrd in the run directory")
        self.server.initial_camera.position = (2.2, -2.2, 1.6)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.panels = {}
        tabs = gui.add_tab_group()
        import viser

        for spec in PANELS:
            with tabs.add_tab(spec.title, getattr(viser.Icon, spec.icon) if spec.icon else None) as tab:
                panel = PANEL_CLASSES[spec.key](self.server, m)
                if spec.key == "review":  # the default session's, hidden: each tab gets its own (_build_client)
                    self._review_tab = tab
                    with gui.add_folder(None, visible=False):
                        panel.build()
                else:
                    panel.build()
                self.panels[spec.key] = panel
        with tabs.add_tab(SearchPanel.title):  # the rounds of a `roboart search` (RUN/search.json)
            panel = SearchPanel(self.server, m)
            panel.build()
            self.panels[panel.key] = panel
        # the observation under review fills the page: a panel docked on the left of the 3-D canvas
        self.workbench = gui.add_panel()
        with self.workbench.add_tab(WORKBENCH_TITLE) as tab:
            self._workbench_tab = tab
            panel = WorkbenchPanel(self.server, m)
            with gui.add_folder(None, visible=False):  # the default session's; each tab gets its own
                panel.build()
            self.panels[panel.key] = panel
        self.workbench.dock_left()
        self.workbench.set_width(WORKBENCH_WIDTH)
        self._shown_view = "review"

        @self.gui_view.on_click
        def _(event) -> None:
            m.set_view("map" if event.target.value == "Map" else "review")

        @self.gui_audit.on_click
        def _(_event) -> None:
            m.request_audit()  # written by the render loop, which reports the outcome on the page

        self.render(set(self.panels) | {"status"})  # the numbers are there before anyone connects
        for client in list(self.server.get_clients().values()):  # tabs that connected while the run loaded
            self._build_client(client)

    def render(self, names: set[str]) -> None:
        """Fast part of each dirty panel (text, tables, images of the run) in one atomic update."""
        with self.server.atomic():
            if "status" in names or "factors" in names:
                self._render_header()
                self._render_view()
            for key, panel in self._all_panels():
                if key in names:
                    self._guard(panel.render)
                    if hasattr(panel, "render_slow"):
                        with self._slow_lock:
                            self._slow.add(key)
        self.renders += 1
        self._changed_at = time.time()
        self._slow_wanted.set()

    def _all_panels(self) -> list[tuple[str, Any]]:
        """The shared panels, then each browser tab's own (Queue and workbench); the hidden shared
        Queue and workbench (the default session's) only while no tab has its own: nobody sees them."""
        with self._clients_lock:
            own = [(k, p) for panels in self.client_panels.values() for k, p in panels.items()]
        shared = [(k, p) for k, p in self.panels.items() if not own or k not in PER_TAB]
        return shared + own

    def render_slow(self) -> None:
        """The heavy part of the panels rendered since (figures, neighbours, map), one by one, outside
        ``server.atomic()``; stops as soon as a newer state waits (it is drawn for that one then)."""
        while True:
            if self.model.dirty.event.is_set():
                return  # newer state first: the slider is still moving
            with self._slow_lock:
                key = next((k for k, _ in self._all_panels() if k in self._slow), None)
                if key is None:
                    return
                self._slow.discard(key)
            for k, panel in self._all_panels():
                if k == key:
                    self._guard(panel.render_slow)

    def _guard(self, fn) -> None:
        try:
            fn()
        except Exception:  # a panel must not take the page down
            self.render_errors.append(traceback.format_exc(limit=3))
            traceback.print_exc()

    def _render_header(self) -> None:
        m = self.model
        running = [j for j in m.jobs.jobs.values() if j.state in ("queued", "running")]
        job = md(" · running {} ({:.0f}%)", running[0].name, 100 * running[0].progress) if running else Markdown("")
        msg = md("\n\n{}", m.message) if m.message else Markdown("")
        audit = md("\n\n**Audit recording could not be written:** {}", m.audit_error) if m.audit_error else Markdown("")
        names = m.factor_names()
        scored = Markdown(" · ").join(md("{}: {} of {} factors scored", p, len(d.factors), len(names))
                                      for p, d in list(m.policies.items()))
        self.gui_header.content = md("**roboart** · run {} · policy **{}** · {}{}  \n{}{}{}", short_path(m.store.root),
                                     m.current_policy or "–", Markdown(m.audit_status()), job,  # code's own text
                                     scored or Markdown("no policy scored yet"), audit, msg)

    def _render_view(self) -> None:
        """The review view: the workbench fills the page; the map view: it folds away for the 3-D map."""
        view = self.model.view
        if view == self._shown_view:
            return
        self._shown_view = view
        (self.workbench.minimize if view == "map" else self.workbench.expand)()

    def _loop(self) -> None:
        m = self.model
        while not self._stop.is_set():
            m.dirty.event.wait(0.25)
            names = m.dirty.take()
            if names:
                self.render(names)
            if self._connected and not self._slow and not m.page_served.is_set():
                m.page_served.set()  # a browser has the page, figures drawn: background fills may start
            m.tick(THRESHOLD_SETTLE_S, AUDIT_SETTLE_S)  # thresholds recorded, audit re-written

    def _slow_loop(self) -> None:
        """Heavy work once changes rest (and the page is served first); a newer state supersedes it."""
        while not self._stop.is_set():
            self._slow_wanted.wait(0.25)
            if not self._slow:
                self._slow_wanted.clear()
                continue
            now = time.time()
            wait = max(self._quiet_until - now, self._changed_at + SLOW_SETTLE_S - now)
            if wait > 0:
                self._stop.wait(min(wait, 0.25))
                continue
            self._slow_wanted.clear()
            self.render_slow()

    def start(self) -> "DashboardApp":
        from . import plots

        plots.start_worker()  # figures drawn in a process of their own: the GIL stays with the clients
        self._thread = threading.Thread(target=self._loop, name="roboart-render", daemon=True)
        self._thread.start()
        self._slow_thread = threading.Thread(target=self._slow_loop, name="roboart-figures", daemon=True)
        self._slow_thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in (self._thread, self._slow_thread):
            if t is not None:
                t.join(timeout=5)
        from . import plots

        plots.stop_worker()
        try:
            self.model.finish()  # pending thresholds recorded, a complete audit left behind
        finally:
            self.server.stop()

    def wait(self) -> None:
        """Block until Ctrl+C, then stop (threshold changes still pending are recorded)."""
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def serve_forever(self) -> None:
        self.start()
        self.wait()


def serve(model: DashboardModel | Callable[[], DashboardModel], host: str = "127.0.0.1", port: int = 8080,
          block: bool = True, allow_origins: Iterable[str] = (), allow_frame_from: Iterable[str] = ()) -> DashboardApp:
    """Serve ``model``; given a function that makes one, the page is served first and the model made
    while the browser loads it (a failure stops the server and is raised)."""
    make = model if callable(model) else None
    app = DashboardApp(None if make else model, host=host, port=port, allow_origins=allow_origins,
                       allow_frame_from=allow_frame_from)
    print(f"roboart dashboard: {app.url}  (Ctrl+C to stop)", flush=True)
    if not is_loopback(host):
        print(f"roboart dashboard: note: bound to {host}, so other machines can reach this page; pages at "
              f"{', '.join(sorted(app.origin_check.allowed))} may drive it (add one with --allow-origin)", flush=True)
    if make is not None:
        try:
            app.attach(make())
        except BaseException:
            app.server.stop()
            raise
    if block:
        app.serve_forever()
    else:
        app.start()
    return app

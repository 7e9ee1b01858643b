"""Only the dashboard's own page may drive it: websocket handshakes from any other Origin get 403.

A browser lets every page it shows open a websocket to ``127.0.0.1:8080``, and viser accepts any
Origin, so without this any web site open in the same browser could move R_nom, write overrides
or start paid editor runs (and read the run). A page cannot forge the ``Origin`` header a browser
sends with a websocket handshake, so the handshake is accepted only when it names the dashboard's
own address:

- bound to loopback (the default): ``http://127.0.0.1:PORT``, ``http://localhost:PORT`` and
  ``http://[::1]:PORT``;
- bound to one address (``--host 192.168.1.5``): ``http://192.168.1.5:PORT``;
- bound to all interfaces (``--host 0.0.0.0``): the loopback ones, ``http://0.0.0.0:PORT`` and
  this machine's host names and their addresses;
- plus every ``--allow-origin ORIGIN`` (``roboart dashboard --host 0.0.0.0 --allow-origin
  https://dash.example.org`` behind a proxy, or a name the list above misses). A refused page is
  reported on the terminal once, with the option that would allow it.

The ``Host`` header is not trusted (a DNS-rebinding page at ``http://evil.example.com:8080``
sends Host and Origin both naming evil.example.com). A handshake without ``Origin`` comes from a
program, not a page, and is let in, as Jupyter does: the check protects browsers. There is no
per-start token: viser's page builds its websocket address without the URL's query, so a token
would need a rewrite of viser's page serving; binding beyond loopback trusts that network.

viser 1.1 has no hook for the handshake, so :func:`guard` installs one while viser starts its
server (``ViserServer()`` returns once bound): websockets' ``serve`` is wrapped so that the check
runs before viser's own ``process_request`` (which serves the page; other servers started
meanwhile are left alone). Should viser start its server some other way, :func:`guard` raises
(and the app stops that server) rather than serve an unguarded dashboard.

No other page may frame the dashboard either (clickjacking: a framed dashboard's websocket carries
the dashboard's own Origin, so an invisible frame over a decoy button could write an override).
:func:`guard` also installs websockets' ``process_response`` hook, which sees every HTTP response
of viser's server (its page and files, a 404, the 101 of a websocket, this module's 403) and adds
``X-Frame-Options: DENY`` and ``Content-Security-Policy: frame-ancestors 'none'``
(:class:`FramePolicy`). ``roboart dashboard --allow-frame-from ORIGIN`` embeds it on purpose:
``frame-ancestors ORIGIN`` then, and no ``X-Frame-Options`` (which cannot name an origin).
"""
from __future__ import annotations

import contextlib
import http
import ipaddress
import socket
import sys
import threading
from collections.abc import Iterable, Iterator
from typing import Any
from urllib.parse import urlsplit

from roboart.core.errors import RoboartError

LOOPBACK = ("127.0.0.1", "localhost", "::1")
WILDCARD = ("0.0.0.0", "::", "")


def normalize(origin: str) -> str | None:
    """``scheme://host[:port]`` in lower case without a default port; None if not an http(s) origin."""
    try:
        u = urlsplit(str(origin).strip())
        port = u.port
    except ValueError:
        return None
    if u.scheme.lower() not in ("http", "https") or not u.hostname or u.username or u.password:
        return None
    if (u.path or "/") != "/" or u.query or u.fragment:
        return None
    scheme, host = u.scheme.lower(), u.hostname.lower()
    if ":" in host:
        host = f"[{host}]"
    return f"{scheme}://{host}" + ("" if port in (None, {"http": 80, "https": 443}[scheme]) else f":{port}")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _machine_names() -> set[str]:
    names = {socket.gethostname(), socket.getfqdn()}
    for name in list(names):
        with contextlib.suppress(OSError):
            names |= {info[4][0] for info in socket.getaddrinfo(name, None)}
    return {n for n in names if n}


def allowed_origins(host: str, port: int, extra: Iterable[str] = ()) -> set[str]:
    """The Origins whose pages may connect to a dashboard bound to ``host:port`` (see the module doc)."""
    hosts = {host}
    if is_loopback(host) or host in WILDCARD:
        hosts |= set(LOOPBACK)
    if host in WILDCARD:
        hosts = (hosts - {""}) | _machine_names()
    out = {normalize(f"http://{f'[{h}]' if ':' in h else h}:{port}") for h in hosts}
    out.discard(None)
    return out | set(check_origins(extra))


def check_origins(origins: Iterable[str], option: str = "--allow-origin") -> list[str]:
    """``--allow-origin`` values, normalized; a RoboartError (one line) for one that is no origin."""
    out = []
    for o in origins:
        n = normalize(o)
        if n is None:
            raise RoboartError(f"{option} {o!r}: not an origin; expected SCHEME://HOST[:PORT], "
                               f"e.g. http://192.168.1.5:8080 or https://dash.example.org")
        out.append(n)
    return out


class FramePolicy:
    """websockets' ``process_response`` hook: which pages may frame the dashboard, on every response."""

    def __init__(self, allow_from: Iterable[str] = ()) -> None:
        self.allow_from = tuple(check_origins(allow_from, option="--allow-frame-from"))

    def headers(self) -> dict[str, str]:
        if not self.allow_from:
            return {"X-Frame-Options": "DENY", "Content-Security-Policy": "frame-ancestors 'none'"}
        return {"Content-Security-Policy": "frame-ancestors " + " ".join(self.allow_from)}

    def __call__(self, connection: Any, request: Any, response: Any) -> Any:
        for name, value in self.headers().items():
            if name in response.headers:
                del response.headers[name]  # one value each, whatever the handler set
            response.headers[name] = value
        return None


class OriginCheck:
    """websockets' ``process_request`` hook: 403 for a websocket handshake from another page."""

    def __init__(self, allowed: Iterable[str] = ()) -> None:
        self.allowed = frozenset(allowed)  # empty until the port is known: every page refused
        self.refused: list[str] = []  # Origins refused so far (tests read it)

    def __call__(self, connection: Any, request: Any) -> Any:
        if request.headers.get("Upgrade", "").lower() != "websocket":
            return None  # the page and its files: nothing to drive there
        origin = request.headers.get("Origin")
        if origin is None or normalize(origin) in self.allowed:
            return None
        if origin not in self.refused:
            shown = repr(origin[:200])
            print(f"roboart dashboard: refused a websocket from another page (Origin {shown}); if that page "
                  f"is yours, restart with --allow-origin {shown}", file=sys.stderr, flush=True)
        self.refused.append(origin)
        return connection.respond(http.HTTPStatus.FORBIDDEN, "This page may not drive the dashboard (Origin).\n")


_lock = threading.Lock()


def _chain(first: Any, then: Any) -> Any:
    def process_request(connection: Any, request: Any) -> Any:
        response = first(connection, request)
        if response is not None or then is None:
            return response
        return then(connection, request)

    return process_request


@contextlib.contextmanager
def guard(check: OriginCheck, frames: FramePolicy | None = None) -> Iterator[None]:
    """Create the ``ViserServer`` inside this block: its websocket handshakes then go through ``check``
    and every response it sends gets ``frames``' headers (default: no page may frame it)."""
    frames = FramePolicy() if frames is None else frames
    import websockets.asyncio.server as ws_server

    started: list[bool] = []
    with _lock:
        original = ws_server.serve

        def serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
            if not getattr(process_request, "__module__", "").startswith("viser."):
                return original(*args, process_request=process_request, **kwargs)  # not viser's server
            if kwargs.get("process_response") is not None:
                raise RuntimeError("viser now sets its own process_response: the dashboard's frame headers "
                                   "could not be installed (see roboart/dashboard/origin.py)")
            started.append(True)
            kwargs["process_response"] = frames
            return original(*args, process_request=_chain(check, process_request), **kwargs)

        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original
    if not started:
        raise RuntimeError("viser did not start its server through websockets.asyncio.server.serve, so the "
                           "dashboard's Origin check could not be installed (see roboart/dashboard/origin.py)")

"""The dashboard serves on the port it was asked for, or says in one line why it cannot.

viser quietly moves to the next free port when the one asked for is taken (and loops forever on an
address this machine does not have), so a second dashboard would answer on 8081 while the page
bookmarked at 8080 still shows the first one. :func:`check_free` binds the address the way
asyncio's server will (SO_REUSEADDR, every address ``host`` resolves to) before viser starts; the
app also compares the port viser bound with the one asked for, in case another program took it
between the two.
"""
from __future__ import annotations

import errno
import socket

from roboart.core.errors import RoboartError


class PortInUse(RoboartError):
    """The port asked for is taken (the message is one line naming it)."""


def in_use_message(host: str, port: int) -> str:
    return (f"port {port} on {host} is already in use (another dashboard?); choose another with --port, "
            f"or --port 0 for any free one")


def check_free(host: str, port: int) -> None:
    """Raise :class:`PortInUse` if ``host:port`` is taken, RoboartError if ``host`` cannot be bound."""
    if not port:
        return  # 0: the system picks a free port
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise RoboartError(f"cannot serve on {host}: {exc.strerror or exc}") from None
    bound, missing = False, None
    for family, kind, proto, _name, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                s.bind(addr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise PortInUse(in_use_message(host, port)) from None
                if exc.errno != errno.EADDRNOTAVAIL:  # that one: asyncio skips the family, as here
                    raise RoboartError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None
                missing = exc
            else:
                bound = True
    if not bound and missing is not None:
        raise RoboartError(f"cannot serve on {host}: not an address of this machine ({missing.strerror})")

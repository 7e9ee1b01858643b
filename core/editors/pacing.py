"""When a remote request may start: requests in flight, requests per minute, Retry-After, backoff.

One :class:`Pacing` per client, shared by every thread that sends through it:

* at most ``max_in_flight`` requests at once (a semaphore held for the request only, never while
  backing off);
* at most ``requests_per_minute`` request starts, spaced evenly (``60 / rpm`` seconds apart, no
  burst): the provider's per-minute quota is never exceeded, so no paid quota goes to 429s;
* a server's ``Retry-After`` pauses *every* thread of the client until then (:meth:`pause`), not
  only the request that got it: the other requests in flight would get the same 429;
* the wait before retry ``attempt`` (0, 1, ...) is ``backoff * 2**attempt`` capped at
  ``max_backoff``, times a random factor in [0.5, 1) so that threads that failed together do not
  retry together; a ``Retry-After`` longer than that wins (:func:`retry_delay`).

``Retry-After`` is either seconds or an HTTP-date (RFC 9110 10.2.3); :func:`parse_retry_after`
reads both and anything else as absent.
"""
from __future__ import annotations

import contextlib
import email.utils
import random
import threading
import time
from typing import Callable, Iterator


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or an HTTP-date); None if unreadable."""
    if value is None:
        return None
    text = str(value).strip()
    if not text:
        return None
    try:
        seconds = float(text)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(text)
        except (TypeError, ValueError, IndexError):
            return None
        if when is None or when.tzinfo is None:  # RFC 9110 dates are GMT; a local time is unreadable
            return None
        seconds = when.timestamp() - (time.time() if now is None else now)
    if seconds != seconds or seconds in (float("inf"), float("-inf")):
        return None
    return max(0.0, seconds)


def retry_delay(attempt: int, backoff: float, max_backoff: float, retry_after: float | None = None,
                rng: Callable[[], float] = random.random) -> float:
    """Seconds before retry ``attempt``: jittered exponential backoff, or the server's longer Retry-After."""
    base = min(float(max_backoff), float(backoff) * (2 ** int(attempt)))
    delay = base * (0.5 + 0.5 * rng())
    if retry_after is not None:
        delay = max(delay, float(retry_after))
    return delay


class Pacing:
    """Start permits for one client's requests (see the module docstring). Thread-safe."""

    def __init__(self, max_in_flight: int = 4, requests_per_minute: float | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        self.max_in_flight = max(1, int(max_in_flight))
        self.requests_per_minute = None if not requests_per_minute else float(requests_per_minute)
        self._interval = 0.0 if self.requests_per_minute is None else 60.0 / self.requests_per_minute
        self._slots = threading.BoundedSemaphore(self.max_in_flight)
        self._lock = threading.Lock()
        self._next_start = float("-inf")  # the earliest time the next request may start
        self._paused_until = float("-inf")
        self._clock, self._sleep = clock, sleep

    def __repr__(self) -> str:
        return f"Pacing(max_in_flight={self.max_in_flight}, requests_per_minute={self.requests_per_minute})"

    @contextlib.contextmanager
    def request(self) -> Iterator[None]:
        """Hold a slot for one request, started no earlier than the pace and any pause allow."""
        with self._slots:
            self._wait_for_start()
            yield

    @contextlib.contextmanager
    def slot(self) -> Iterator[None]:
        """A slot only (a download from a file host: no API quota to pace)."""
        with self._slots:
            yield

    def _wait_for_start(self) -> None:
        while True:
            with self._lock:
                now = self._clock()
                start = max(now, self._next_start, self._paused_until)
                if start <= now:
                    self._next_start = now + self._interval
                    return
            self._sleep(start - now)  # then look again: a pause may have come in meanwhile

    def pause(self, seconds: float) -> None:
        """No request of this client starts for ``seconds`` (a server's Retry-After)."""
        with self._lock:
            self._paused_until = max(self._paused_until, self._clock() + max(0.0, float(seconds)))

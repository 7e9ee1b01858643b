"""HTTP plumbing shared by the cloud editors and critics: keys, retries, concurrency, redaction.

* Keys come from the environment only (:func:`api_key`) and live in an :class:`ApiKey` whose
  ``repr``/``str`` are ``***``; each key is registered with ``core/secrets.py``, whose ``redact``
  every error message, log line and run-store write goes through. Backends' ``config()`` names the
  environment variable, never the key.
* Credentials go only to the configured server: :class:`RemoteClient` sends its headers on requests
  to ``base_url``'s origin (scheme, host, port) and on no other (an image URL a reply names, a
  redirect's target); it follows no redirect automatically (downloads follow at most
  ``MAX_REDIRECTS`` by hand, each hop judged by its own origin) and refuses a ``base_url`` with
  ``user:pass@`` in it.
* :class:`RemoteClient` (httpx) retries 429, 5xx, timeouts and connection errors up to
  ``max_retries`` times, then raises :class:`RemoteError`; other 4xx raise :class:`RemoteRefused`
  (a ``BackendError``: a wrong key or model is the user's to fix) at once. When a request starts
  and how long a retry waits is ``core/editors/pacing.py``: at most ``max_concurrency`` requests in
  flight and ``requests_per_minute`` starts per client, jittered exponential backoff, and a
  ``Retry-After`` (seconds or an HTTP-date) that pauses every thread of the client; one longer
  than ``max_retry_after`` fails the call at once (a quota reset hours away is no retry).
* :class:`RemoteBackend` marks a backend whose calls wait on a server: the pipeline runs up to
  ``max_concurrency`` of them at once on threads of its own process (``[editor] concurrency``).
"""
from __future__ import annotations

import base64
import json
import logging
import os
import time
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from .. import png
from ..errors import RoboartError
from ..registry import BackendError, require_package
from ..secrets import contains_secret, has_query_secret, has_userinfo, redact, register
from .pacing import Pacing, parse_retry_after, retry_delay

log = logging.getLogger("roboart.remote")
RETRY_STATUS = {429, 500, 502, 503, 504}
MAX_REDIRECTS = 5  # hops a download follows (e.g. a file URL that redirects to a CDN)
DEFAULT_PORTS = {"http": 80, "https": 443}
# the longest Retry-After a call waits out; a longer one (a daily quota) fails it, retried next run
MAX_RETRY_AFTER = 120.0


class RemoteError(RoboartError):
    """A remote call that failed after its retries or whose reply is unreadable (message redacted).

    Transient by nature (timeouts, 429/5xx that outlived the retries, malformed replies): a pipeline
    counts it as one failed edit and retries next run; a critic records a critic failure.
    """

    transient = True

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


class RemoteRefused(RemoteError, BackendError):
    """The server refused the request (bad key, unknown model, bad payload): the user's to fix."""

    transient = False


class ApiKey:
    """A secret that never prints: ``repr(key) == str(key) == '***'``; ``key.value`` is the secret."""

    __slots__ = ("_value", "env")

    def __init__(self, value: str, env: str) -> None:
        self._value, self.env = value, env
        register(value)  # from now on redacted wherever it would be stored or printed

    @property
    def value(self) -> str:
        return self._value

    def __repr__(self) -> str:
        return "***"

    __str__ = __repr__

    def __reduce__(self):  # refuse to be pickled into a run store
        raise TypeError("ApiKey is not serialisable")


def api_key(env: str, backend: str, required: bool = True) -> ApiKey | None:
    """The key in environment variable ``env``; missing and required -> one clear BackendError."""
    value = os.environ.get(env, "").strip()
    if not value:
        if required:
            raise BackendError(f"{backend}: set the environment variable {env} to your API key "
                               "(keys are read from the environment only, never from files or flags)")
        return None
    if not (value.isascii() and value.isprintable()):  # an HTTP header cannot carry it; never shown
        raise BackendError(f"{backend}: the environment variable {env} holds characters an API key cannot "
                           "have (non-ASCII, control characters or line breaks); set it to the key alone")
    return ApiKey(value, env)


def origin(url: str) -> tuple[str, str, int | None]:
    """(scheme, host, port) of a URL, default port filled in: what "the same server" means here."""
    try:
        u = urlsplit(url)
        scheme = u.scheme.lower()
        return scheme, (u.hostname or "").lower(), u.port or DEFAULT_PORTS.get(scheme)
    except ValueError:  # a bad port: the same as no server at all
        return "", "", None


class RemoteBackend:
    """Mixin of the HTTP editors and critics: their calls wait on a server, so the pipeline runs
    ``max_concurrency`` of them at once on threads of its own process (where the API key and the
    one ``requests_per_minute`` pace of the client are), whatever the executor of local models."""

    remote = True
    max_concurrency: int = 4
    requests_per_minute: float | None = None

    def _remote_limits(self, max_concurrency: int, requests_per_minute: float | None) -> None:
        self.max_concurrency = int(max_concurrency)  # requests in flight (and calls the pipeline runs at once)
        # None: no pace of our own (the server's 429 + Retry-After pace us); set your tier's limit
        self.requests_per_minute = None if requests_per_minute is None else float(requests_per_minute)


def client_for(backend, kind: str, headers: dict[str, str], key: ApiKey | None) -> "RemoteClient":
    """The RemoteClient of a remote editor or critic from the settings it stores (``base_url``,
    ``timeout``, ``max_retries``, ``backoff``, ``max_concurrency``, ``requests_per_minute``,
    ``name``); ``kind`` is "editor" or "critic" and names the backend in errors."""
    return RemoteClient(backend.base_url, headers, timeout=backend.timeout, max_retries=backend.max_retries,
                        backoff=backend.backoff, max_concurrency=backend.max_concurrency,
                        requests_per_minute=getattr(backend, "requests_per_minute", None),
                        backend=f"{kind} {backend.name}", secrets=(key,))


class RemoteClient:
    """JSON/multipart POSTs with retries and pacing (``self.pacing``); ``secrets`` are redacted from errors.

    ``headers`` (the credentials) go only to ``base_url``'s origin; see :meth:`_headers_for`.
    """

    def __init__(self, base_url: str, headers: dict[str, str] | None = None, timeout: float = 60.0,
                 max_retries: int = 4, backoff: float = 1.0, max_backoff: float = 30.0, max_concurrency: int = 4,
                 backend: str = "remote", secrets: tuple[ApiKey | None, ...] = (),
                 requests_per_minute: float | None = None, max_retry_after: float = MAX_RETRY_AFTER) -> None:
        self.httpx = require_package("httpx", "api")
        if has_userinfo(base_url) or has_query_secret(base_url):  # not shown: the URL holds the secret
            raise BackendError(f"{backend}: base_url must not carry credentials (user:pass@host or ?key=...); "
                               "the key goes in the environment variable the backend reads")
        from ..schema import decode
        from ..schema.run import RemoteClientSettings
        decode({"base_url": base_url, "timeout": timeout, "max_retries": max_retries, "backoff": backoff,
                "max_backoff": max_backoff, "max_concurrency": max_concurrency,
                "requests_per_minute": requests_per_minute, "max_retry_after": max_retry_after},
               RemoteClientSettings, BackendError, f"{backend}: setting")  # bounds: core/schema/run.py
        self.base_url = base_url.rstrip("/")
        self._origin = origin(self.base_url)
        self._headers = dict(headers or {})
        self.timeout = float(timeout)
        self.max_retries = int(max_retries)
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.max_retry_after = float(max_retry_after)
        self.backend = backend
        for s in secrets:
            register(s.value if isinstance(s, ApiKey) else s)
        self.pacing = Pacing(max_concurrency, requests_per_minute)
        # no client-wide headers and no automatic redirects: each request gets its origin's headers
        self._client = self.httpx.Client(timeout=self.timeout, follow_redirects=False)

    def __repr__(self) -> str:
        return f"RemoteClient({self.base_url!r}, backend={self.backend!r})"

    def close(self) -> None:
        self._client.close()

    def _headers_for(self, url: str) -> dict[str, str]:
        """The credentials for a request to ``url``: all of them on base_url's origin, none elsewhere."""
        if origin(url) == self._origin:
            return self._headers
        if contains_secret(url):  # a URL naming a key is bound for another server: send nothing
            raise RemoteError(self._clean(f"{self.backend}: refusing to send a credential in the URL {url}"))
        return {}

    def post(self, path: str, json_body: Any = None, data: dict | None = None,
             files: dict | None = None) -> dict[str, Any]:
        """POST and decode the JSON reply; raises RemoteError (redacted) when it cannot."""
        url = path if path.startswith("http") else f"{self.base_url}/{path.lstrip('/')}"
        attempt = 0
        while True:
            try:
                with self.pacing.request():
                    resp = self._client.post(url, json=json_body, data=data, files=files,
                                             headers=self._headers_for(url))
            except (self.httpx.TimeoutException, self.httpx.TransportError) as exc:
                kind = "timed out" if isinstance(exc, self.httpx.TimeoutException) else "connection failed"
                if attempt < self.max_retries:
                    self._wait(attempt, None, f"{kind}")
                    attempt += 1
                    continue
                raise RemoteError(self._clean(f"{self.backend}: POST {url} {kind} after {attempt + 1} attempts "
                                              f"(timeout {self.timeout:g}s)")) from None
            if resp.status_code in RETRY_STATUS and attempt < self.max_retries:
                self._wait(attempt, resp.headers.get("retry-after"), f"HTTP {resp.status_code}")
                attempt += 1
                continue
            if resp.is_redirect:  # never followed: the body (and the key) would go where it points
                raise RemoteRefused(self._clean(f"{self.backend}: POST {url} was redirected (HTTP "
                                                f"{resp.status_code}); set base_url to the server's own address"),
                                    status=resp.status_code)
            if resp.status_code >= 400:
                snippet = " ".join(resp.text[:300].split())
                cls = RemoteError if resp.status_code in RETRY_STATUS else RemoteRefused
                raise cls(self._clean(f"{self.backend}: POST {url} returned HTTP {resp.status_code}"
                                      f"{' after ' + str(attempt + 1) + ' attempts' if attempt else ''}: {snippet}"),
                          status=resp.status_code)
            try:
                return resp.json()
            except (json.JSONDecodeError, ValueError, RecursionError):
                snippet = " ".join(resp.text[:120].split())
                raise RemoteError(self._clean(f"{self.backend}: POST {url} returned invalid JSON: {snippet!r}"),
                                  status=resp.status_code) from None

    def get_bytes(self, url: str) -> bytes:
        """GET a download (e.g. an image URL a reply names); redirects are followed by hand, at most
        MAX_REDIRECTS, and each hop carries the headers of its own origin (none off base_url's)."""
        for _ in range(MAX_REDIRECTS + 1):
            resp = self._get(url)
            if not resp.is_redirect:
                break
            url = str(resp.url.join(resp.headers["location"]))
        else:
            raise RemoteError(self._clean(f"{self.backend}: GET {url}: more than {MAX_REDIRECTS} redirects"))
        if resp.status_code >= 400:
            raise RemoteError(self._clean(f"{self.backend}: GET {url} returned HTTP {resp.status_code}"), status=resp.status_code)
        return resp.content

    def _get(self, url: str) -> Any:
        if urlsplit(url).scheme.lower() not in DEFAULT_PORTS:
            raise RemoteError(self._clean(f"{self.backend}: GET {url}: not an http(s) URL"))
        try:
            with self.pacing.slot():
                return self._client.get(url, headers=self._headers_for(url))
        except (self.httpx.TimeoutException, self.httpx.TransportError) as exc:
            raise RemoteError(self._clean(f"{self.backend}: GET {url} failed ({type(exc).__name__})")) from None

    def _wait(self, attempt: int, retry_after: str | None, why: str) -> None:
        """Sleep before retry ``attempt`` (pacing.retry_delay); a Retry-After pauses the whole client,
        and one longer than ``max_retry_after`` fails the call now (RemoteError: retried next run)."""
        after = parse_retry_after(retry_after)
        if after is not None and after > self.max_retry_after:
            raise RemoteError(self._clean(f"{self.backend}: {why} with Retry-After {after:.0f}s, longer than the "
                                          f"{self.max_retry_after:g}s a call waits; retried on the next run"))
        if after is not None:
            self.pacing.pause(after)
        delay = retry_delay(attempt, self.backoff, self.max_backoff, after)
        log.warning("%s: %s, retry %d/%d in %.2fs", self.backend, why, attempt + 1, self.max_retries, delay)
        time.sleep(delay)

    def _clean(self, text: str) -> str:
        return redact(text)


def png_bytes(image: np.ndarray) -> bytes:
    return png.encode_png(image, compress_level=png.WIRE_LEVEL)


def png_b64(image: np.ndarray) -> str:
    return base64.b64encode(png_bytes(image)).decode("ascii")


def decode_image(data: bytes | str, size: tuple[int, int] | None, where: str) -> np.ndarray:
    """Base64 text or raw bytes of an image -> (H, W, 3) uint8, resized to ``size`` (w, h) if given."""
    try:
        raw = base64.b64decode(data, validate=False) if isinstance(data, str) else data
        return png.decode_image(raw, size=size)
    except (ValueError, TypeError) as exc:  # base64's binascii.Error is a ValueError, as is ImageDecodeError
        kind = exc.kind if isinstance(exc, png.ImageDecodeError) else type(exc).__name__
        raise RemoteError(f"{where}: the reply's image cannot be decoded ({kind})") from None

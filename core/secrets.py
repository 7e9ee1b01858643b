"""The secret values this process knows, and the one redaction every stored or printed text passes.

Shape: a process-wide set of secret strings. A secret is registered where it is read (the remote
backends' API keys: ``core/editors/remote.py:api_key``); from then on :func:`redact` replaces it,
and its JSON-escaped spelling, with :data:`MASK` in any text. The run store redacts every value it
writes (rows: ``core/rundb.py``; config.json, report.md, predictions.json: ``core/runstore.py``)
and the CLI redacts its error line, so an API that echoes the key cannot carry it into a run or
onto a terminal.

Values shorter than :data:`MIN_LEN` are not registered: "x" or "EMPTY" (placeholder keys of local
servers) are no credentials, and masking them would mangle every text they occur in.

:func:`has_userinfo` spots ``scheme://user:pass@host`` URLs and :func:`has_query_secret` ``?key=...``
ones; the config refuses them (a URL is
stored verbatim in the run) and so does the HTTP client.
"""
from __future__ import annotations

import json
import re
import threading
from typing import Any
from urllib.parse import parse_qsl, urlsplit

MASK = "***"  # what a secret reads as (also ApiKey's repr)
MIN_LEN = 8

_lock = threading.Lock()
_values: tuple[str, ...] = ()  # longest first, so a secret containing another is masked whole


def register(value: str | None) -> None:
    """Remember ``value`` as a secret (and its JSON-escaped spelling) for :func:`redact`."""
    global _values
    if not value or len(value) < MIN_LEN:
        return
    forms = {value, json.dumps(value)[1:-1]}  # ensure_ascii: how it reads inside stored JSON
    with _lock:
        _values = tuple(sorted(set(_values) | forms, key=len, reverse=True))


def redact(text: str) -> str:
    """``text`` with every registered secret replaced by MASK."""
    for v in _values:
        if v in text:
            text = text.replace(v, MASK)
    return text


def redact_obj(obj: Any) -> Any:
    """A copy of nested dicts / lists / tuples with every string (keys included) redacted."""
    if isinstance(obj, str):
        return redact(obj)
    if isinstance(obj, dict):
        return {redact_obj(k): redact_obj(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [redact_obj(v) for v in obj]
    return obj


def contains_secret(text: str) -> bool:
    return any(v in text for v in _values)


def has_userinfo(url: Any) -> bool:
    """Whether ``url`` is a ``scheme://user[:pass]@host...`` URL (credentials in its authority)."""
    if not isinstance(url, str) or "://" not in url:
        return False
    try:
        return "@" in urlsplit(url.strip()).netloc
    except ValueError:
        return False


# query parameters that carry a credential (``?key=...``, ``&access_token=...``, a signed URL's ``sig``)
_QUERY_SECRET = re.compile(r"(^|[_-])(key|apikey|token|secret|password|passwd|pwd|sig|signature|auth|"
                           r"credential|credentials|session)$", re.I)


def has_query_secret(url: Any) -> bool:
    """Whether ``url`` is a URL whose query string carries a credential (``?key=...``, ``?api_key=...``)."""
    if not isinstance(url, str) or "://" not in url:
        return False
    try:
        query = urlsplit(url.strip()).query
    except ValueError:
        return False
    return any(_QUERY_SECRET.search(name) for name, _ in parse_qsl(query, keep_blank_values=True))

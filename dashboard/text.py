"""Text from outside the project's own code, made safe for viser's Markdown.

viser renders Markdown with raw HTML enabled, so a critic's reply, a typed prompt, a file name or an
error message put into it as-is can inject elements and script into every connected tab. Every such
string goes through :func:`plain` before it reaches a page; panels never format outside text into
Markdown themselves.
"""
from __future__ import annotations

import html
import re

# Markdown's punctuation that changes rendering (emphasis, code, links, headings, tables, lists).
_MD_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|~>])")


def plain(text: object, limit: int | None = None) -> str:
    """``text`` shown literally in Markdown: HTML-escaped and Markdown punctuation backslash-escaped,
    newlines kept as line breaks. ``limit`` cuts it to that many characters first (with "…")."""
    s = "" if text is None else str(text)
    if limit is not None and len(s) > limit:
        s = s[: max(limit - 1, 0)] + "…"
    s = html.escape(s, quote=True)
    s = _MD_SPECIAL.sub(r"\\\1", s)
    return s.replace("\r\n", "\n").replace("\n", "  \n")

"""Text from outside the project's own code, made safe for viser's Markdown.

viser renders Markdown with raw HTML enabled, so a critic's reply, a typed prompt, a file name or an
error message put into it as-is can inject elements and script into every connected tab. Every such
string goes through :func:`plain` (Markdown) or :func:`html_text` (``gui.add_html``) before it
reaches a page; panels never put outside text into Markdown or HTML themselves. "Outside" is
anything not written in this project's code: run-store contents (critic reasoning, factor names
and prompts, observation, camera and policy names), typed text, paths, exception and job messages.
Both also mask the secret values this process knows (``core/secrets.py``). Images go into HTML only as
:func:`html_image` writes them: a ``data:`` URI of PNG bytes this process encoded.
"""
from __future__ import annotations

import html
import re

from roboart.core.secrets import redact

# Characters that change how Markdown or HTML renders: HTML's own become entities (a `<` can then
# never open a tag), Markdown's punctuation (emphasis, code, links, headings, setext underlines,
# tables, lists, quotes, autolinks) is backslash-escaped. One pass, so that no escape is escaped again.
_ENTITY = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}
_SPECIAL = re.compile(r"[&<>\"\\`*_{}\[\]()#+\-.!|~=:@]")
# GFM turns bare URLs and e-mail addresses into links after escapes are resolved, so no escape
# stops it: an invisible word joiner (U+2060) inside "://", "www." and after "@" does.
_AUTOLINK = re.compile(r"(?i)(?<=[a-z])(?=://)|(?<=\bwww)(?=\.)|(?<=@)")
WORD_JOINER = "\u2060"


def _escape(m: re.Match) -> str:
    c = m.group(0)
    return _ENTITY.get(c) or "\\" + c


def plain(text: object, limit: int | None = None, one_line: bool = False) -> str:
    """``text`` shown literally in Markdown: HTML-escaped and Markdown punctuation backslash-escaped,
    newlines kept as line breaks (``one_line``: as spaces, for a table cell), URLs not made links.
    ``limit`` cuts it to that many characters first (with "…"). Safe inside ``**…**``, ``_…_`` and
    table cells."""
    s = redact("" if text is None else str(text))  # a key an API echoed never reaches a page
    if limit is not None and len(s) > limit:
        s = s[: max(limit - 1, 0)] + "…"
    s = _AUTOLINK.sub(WORD_JOINER, s.replace("\r\n", "\n").replace("\r", "\n"))
    s = _SPECIAL.sub(_escape, s)
    if one_line:
        return " ".join(s.split())
    return "  \n".join(line.strip() for line in s.split("\n"))


def html_text(text: object) -> str:
    """``text`` shown literally inside an HTML element (or a quoted attribute) of ``gui.add_html``."""
    return html.escape(redact("" if text is None else str(text)), quote=True)


def png_data_uri(png: bytes) -> str:
    """A PNG as a ``data:`` URI (base64: letters, digits, ``+/=`` only, so it cannot leave an attribute)."""
    import base64

    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def html_image(png: bytes, css_class: str = "rbw-img") -> str:
    """An ``<img>`` of this process's own PNG bytes for ``gui.add_html``: the only attributes are a
    class named in code and the data URI; nothing from outside goes into the tag."""
    if not css_class.replace("-", "").isalnum():
        raise ValueError(f"css class {css_class!r}: letters, digits and '-' only")
    return f'<img class="{css_class}" src="{png_data_uri(png)}">'

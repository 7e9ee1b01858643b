"""The one rendering path of every text that reaches the page: safe Markdown and HTML by type.

viser renders Markdown with raw HTML enabled, so a critic's reply, a typed prompt, a file name, a
field of ``search.json`` or an error message put into it as-is can inject elements and script into
every connected tab. "Outside" is anything not written in this project's code: run-store contents
(critic reasoning, factor names and prompts, observation, camera and policy names), files of the
run (search.json, truth files, the snapshot), typed text, paths, exception and job messages.

So a page element shows only :class:`Markdown` or :class:`Html`: strings of these two types are
built by :func:`md` / :func:`html` from a template written in code, every argument escaped
(:func:`plain` for Markdown, :func:`html_text` for HTML) unless it is of that type already, and
joined or concatenated only with values escaped the same way. Panels get their GUI through
:class:`SafeGui` (``Panel.gui``, and the app's header): its Markdown and HTML elements take only
these types, and a plain ``str`` given to them is escaped as a whole (shown literally, never
rendered) and counted in :data:`RAW_WRITES`, which the tests require to stay empty. A new panel
thus cannot put outside text on the page unescaped, whether it forgets or not.

Every outside text is cut to :data:`MAX_TEXT` characters with a visible "…(truncated, N chars)"
(a 10 MB critic reasoning was 21 MB of HTML on every render). Both escapes also mask the secret
values this process knows (``core/secrets.py``). Images go into HTML only as :func:`html_image`
writes them: a ``data:`` URI of PNG bytes this process encoded.
"""
from __future__ import annotations

import html as _html
import math
import re
import string
from typing import Any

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
MAX_TEXT = 20_000  # characters of one outside text on a page; a longer one ends in a visible marker


def _escape(m: re.Match) -> str:
    c = m.group(0)
    return _ENTITY.get(c) or "\\" + c


def clip(text: str, limit: int | None = MAX_TEXT) -> str:
    """``text`` cut to ``limit`` characters, the cut shown: "…(truncated, N chars)" (N: its length)."""
    if limit is None or len(text) <= limit:
        return text
    return text[: max(limit, 0)] + f"…(truncated, {len(text)} chars)"


def plain(text: object, limit: int | None = MAX_TEXT, one_line: bool = False) -> "Markdown":
    """``text`` shown literally in Markdown: HTML-escaped and Markdown punctuation backslash-escaped,
    newlines kept as line breaks (``one_line``: as spaces, for a table cell), URLs not made links.
    ``limit`` cuts it to that many characters first (with "…(truncated, N chars)"). Safe inside
    ``**…**``, ``_…_`` and table cells."""
    s = clip(redact("" if text is None else str(text)), limit)  # a key an API echoed never reaches a page
    s = _AUTOLINK.sub(WORD_JOINER, s.replace("\r\n", "\n").replace("\r", "\n"))
    s = _SPECIAL.sub(_escape, s)
    if one_line:
        return Markdown(" ".join(s.split()))
    return Markdown("  \n".join(line.strip() for line in s.split("\n")))


def html_text(text: object, limit: int | None = MAX_TEXT) -> "Html":
    """``text`` shown literally inside an HTML element (or a quoted attribute) of ``gui.add_html``."""
    return Html(_html.escape(clip(redact("" if text is None else str(text)), limit), quote=True))


# --- safe markup by type ------------------------------------------------------------------------
class _Safe(str):
    """A string safe to show as this markup; ``+``, ``join`` and templates escape whatever is not."""

    __slots__ = ()

    @classmethod
    def escape(cls, value: Any) -> "_Safe":  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def of(cls, value: Any) -> "_Safe":
        return value if isinstance(value, cls) else cls.escape(value)

    def __add__(self, other: Any) -> "_Safe":
        return type(self)(str.__add__(self, type(self).of(other)))

    def __radd__(self, other: Any) -> "_Safe":
        return type(self)(str.__add__(type(self).of(other), self))

    def join(self, parts: Any) -> "_Safe":
        return type(self)(str.join(self, [type(self).of(p) for p in parts]))

    def format(self, *args: Any, **kwargs: Any) -> "_Safe":
        return type(self)(_Formatter(type(self)).vformat(str(self), args, kwargs))

    def __mod__(self, _other: Any) -> "_Safe":
        raise TypeError("%-formatting of markup is not escaped: use md()/html() templates")


class Markdown(_Safe):
    """Markdown written in this project's code, every outside value in it escaped by :func:`plain`."""

    __slots__ = ()

    @classmethod
    def escape(cls, value: Any) -> "Markdown":
        return plain(value)


class Html(_Safe):
    """HTML written in this project's code, every outside value in it escaped by :func:`html_text`."""

    __slots__ = ()

    @classmethod
    def escape(cls, value: Any) -> "Html":
        return html_text(value)


_NUMBER = re.compile(r"[-+]?[0-9][0-9.,_]*(e[-+]?[0-9]+)?%?", re.I)


class _Formatter(string.Formatter):
    """``str.format`` whose fields are escaped for ``kind`` (a number formatted first, by its spec;
    digits, sign and point need no escape)."""

    def __init__(self, kind: type[_Safe]) -> None:
        self.kind = kind

    def format_field(self, value: Any, spec: str) -> str:
        if isinstance(value, self.kind):
            return str(value)
        try:
            text = format(value, spec)
        except (TypeError, ValueError):  # a spec for a number given something else: shown as text
            text = str(value)
        if _is_number(value) and len(text) < 64 and _NUMBER.fullmatch(text):
            return text
        return self.kind.escape(text)


def _is_number(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return type(v).__module__ == "numpy" and hasattr(v, "dtype") and v.dtype.kind in "iuf"


def md(template: str, *args: Any, **kwargs: Any) -> Markdown:
    """Markdown from a template written in code: ``md("**{}** · τ {:.3f}", name, tau)``; every
    argument escaped by :func:`plain` unless it is :class:`Markdown` already."""
    return Markdown(template).format(*args, **kwargs)


def html(template: str, *args: Any, **kwargs: Any) -> Html:
    """HTML from a template written in code, every argument escaped by :func:`html_text` unless it
    is :class:`Html` already."""
    return Html(template).format(*args, **kwargs)


def cell(value: Any) -> Markdown:
    """A value for a Markdown table cell: escaped, on one line."""
    return value if isinstance(value, Markdown) and "\n" not in value else plain(value, one_line=True)


def num(v: Any, digits: int = 3) -> Markdown:
    """A number as the page shows it (None "–", inf "+∞", nan "n/a"); anything else escaped as text."""
    if v is None:
        return Markdown("–")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        try:
            import numpy as np

            if isinstance(v, np.floating):
                v = float(v)
            elif isinstance(v, np.integer):
                v = int(v)
        except ImportError:  # pragma: no cover
            pass
    if isinstance(v, float):
        if math.isinf(v):
            return Markdown("+∞" if v > 0 else "−∞")
        if math.isnan(v):
            return Markdown("n/a")
        return Markdown(f"{v:.{digits}f}")
    if isinstance(v, int) and not isinstance(v, bool):
        return Markdown(str(v)) if abs(v) < 10 ** 30 else plain(v, limit=40)
    return plain(v, limit=200)


# --- the GUI panels write through -----------------------------------------------------------------
RAW_WRITES: list[str] = []  # where a plain str reached a Markdown / HTML element (escaped): tests keep it empty


class SafeElement:
    """A viser Markdown or HTML handle whose ``content`` takes only :class:`Markdown` / :class:`Html`."""

    def __init__(self, handle: Any, kind: type[_Safe], where: str) -> None:
        object.__setattr__(self, "_handle", handle)
        object.__setattr__(self, "_kind", kind)
        object.__setattr__(self, "_where", where)

    @property
    def handle(self) -> Any:
        return self._handle

    def __getattr__(self, name: str) -> Any:
        return getattr(self._handle, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "content":
            value = safe(value, self._kind, self._where)
            if value == self._handle.content:  # unchanged: nothing is sent (every tab's panels re-render often)
                return
        setattr(self._handle, name, value)


def safe(value: Any, kind: type[_Safe], where: str = "an element") -> str:
    """``value`` as ``kind``: as it is when of that type, else escaped whole (and counted)."""
    if isinstance(value, kind):
        return str(value)
    if value:
        RAW_WRITES.append(f"{where}: {str(value)[:120]!r}")
    return str(kind.escape(value))


class SafeGui:
    """``server.gui`` for the panels: everything as viser's, but ``add_markdown`` and ``add_html``
    return :class:`SafeElement` handles (their content: only :class:`Markdown` / :class:`Html`)."""

    def __init__(self, gui: Any) -> None:
        object.__setattr__(self, "_gui", gui)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._gui, name)

    def add_markdown(self, content: Any = "", *args: Any, **kwargs: Any) -> SafeElement:
        return SafeElement(self._gui.add_markdown(safe(content, Markdown, "add_markdown"), *args, **kwargs),
                           Markdown, "markdown")

    def add_html(self, content: Any = "", *args: Any, **kwargs: Any) -> SafeElement:
        return SafeElement(self._gui.add_html(safe(content, Html, "add_html"), *args, **kwargs), Html, "html")


def png_data_uri(png: bytes) -> str:
    """A PNG as a ``data:`` URI (base64: letters, digits, ``+/=`` only, so it cannot leave an attribute)."""
    import base64

    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def html_image(png: bytes, css_class: str = "rbw-img") -> Html:
    """An ``<img>`` of this process's own PNG bytes for ``gui.add_html``: the only attributes are a
    class named in code and the data URI; nothing from outside goes into the tag."""
    if not css_class.replace("-", "").isalnum():
        raise ValueError(f"css class {css_class!r}: letters, digits and '-' only")
    return Html(f'<img class="{css_class}" src="{png_data_uri(png)}">')

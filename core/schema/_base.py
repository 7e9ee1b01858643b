"""The pieces every file schema is built from: bounded types, one decoder, one error line.

A schema is a tree of ``msgspec.Struct`` classes (``forbid_unknown_fields``): msgspec checks
unknown fields, types and the bounds declared with ``Meta`` in one pass and names the path of what
failed (``Expected `int` >= 1 - at `$.scoring.k```). :func:`decode` turns that into the project's
one line, naming the file and field: ``run.toml: config field 'scoring.k' must be an integer >= 1,
got 0``.

A field whose default lives with the loaded object (the run config's dataclasses, which say why
each default is what it is) is declared ``Opt[...]``: absent = ``UNSET``, and the loader keeps the
object's own default. Values the schema cannot type (a backend's free ``params``) are checked by
:func:`check_tree` for depth, size and finite numbers.
"""
import math
import re
import typing
from typing import Annotated, Any, Literal, TypeVar, Union

import msgspec
from msgspec import UNSET, Meta, UnsetType

T = TypeVar("T")

# -- bounds shared by every file ------------------------------------------------------------------
MAX_FLOAT = 1e300  # finite: NaN and +-inf fail the range check
MAX_NAME = 128  # a factor, policy, camera or op name
MAX_TEXT = 20_000  # a prompt, an instruction, a description
MAX_PATH = 4096  # a path string (PATH_MAX)
MAX_ITEMS = 10_000  # a list or table of a user file (factors, objects, names)
MAX_DEPTH = 16  # nesting of free-form values (a backend's params)
MAX_TREE = 100_000  # values in one free-form tree
MAX_OPS = 16  # ops of one edit program (a search combines at most 6)
MAX_PROGRAM_OBJECTS = 24  # objects and people all the ops of one program add (each op: count <= 8)
MAX_TEXT_BYTES = 1 << 20  # a model's reply or a JSON program read at most this much

Finite = Annotated[float, Meta(ge=-MAX_FLOAT, le=MAX_FLOAT)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
NonNeg = Annotated[float, Meta(ge=0.0, le=MAX_FLOAT)]
Positive = Annotated[float, Meta(gt=0.0, le=MAX_FLOAT)]
Count = Annotated[int, Meta(ge=1, le=1_000_000)]
Seed = Annotated[int, Meta(ge=0, le=2**63 - 1)]
Name = Annotated[str, Meta(min_length=1, max_length=MAX_NAME)]
Ident = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_\-]+$", min_length=1, max_length=MAX_NAME)]
Text = Annotated[str, Meta(max_length=MAX_TEXT)]
PathStr = Annotated[str, Meta(min_length=1, max_length=MAX_PATH)]


def Opt(t: Any) -> Any:  # noqa: N802 (a type constructor)
    """``t`` or absent (``UNSET``): the loaded object's own default applies."""
    return Union[t, UnsetType]


def Lst(t: Any, lo: int = 0, hi: int = MAX_ITEMS) -> Any:  # noqa: N802
    return Annotated[list[t], Meta(min_length=lo, max_length=hi)]


def Vec(t: Any, n: int) -> Any:  # noqa: N802
    """A list of exactly ``n`` values of ``t``."""
    return Annotated[list[t], Meta(min_length=n, max_length=n)]


def Range(lo: float, hi: float) -> Any:  # noqa: N802
    return Annotated[float, Meta(ge=lo, le=hi)]


def IntRange(lo: int, hi: int) -> Any:  # noqa: N802
    return Annotated[int, Meta(ge=lo, le=hi)]


class Table(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, omit_defaults=True):
    """A TOML table: unknown fields are refused."""


def given(struct: msgspec.Struct) -> dict[str, Any]:
    """The fields of ``struct`` the file set (not ``UNSET``)."""
    return {f: getattr(struct, f) for f in struct.__struct_fields__ if getattr(struct, f) is not UNSET}


# -- decoding -------------------------------------------------------------------------------------
_TYPES = {"int": "an integer", "float": "a number", "str": "a string", "array": "a list", "object": "a table",
          "bool": "true or false", "null": "absent"}
_AT = re.compile(r"^(?P<msg>.*?)(?: - at `(?P<key>key` in `)?\$(?P<path>[^`]*)`)?$", re.S)


def _words(t: str) -> str:
    return " or ".join(_TYPES.get(x.strip(" `"), x.strip(" `")) for x in t.split("|"))


def _lookup(data: Any, path: str) -> tuple[bool, Any]:
    """The value at a msgspec path (``.a[0].b``) of the decoded data, if there is one."""
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path):
        try:
            data = data[name] if name else data[int(index)]
        except (KeyError, IndexError, TypeError, ValueError):
            return False, None
    return True, data


def _field_type(root: Any, path: str) -> Any:
    """The declared type at a path of a schema (best effort: None if it cannot be followed)."""
    t = root
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path):
        t = _strip(t)
        if name:
            hints = typing.get_type_hints(t, include_extras=True) if isinstance(t, type) else {}
            if name not in hints:
                return None
            t = hints[name]
        else:
            args = typing.get_args(t)
            t = args[0] if args else None
    return _strip(t)


def _meta(root: Any, path: str) -> list[Any]:
    """The ``Meta`` constraints of the declared type at a path (outermost first)."""
    parts = re.findall(r"\.([^.\[]+)|\[(\d+)\]", path)
    parent = _field_type(root, "".join(f".{n}" if n else f"[{i}]" for n, i in parts[:-1])) if parts else root
    name, index = parts[-1] if parts else ("", "")
    if name:
        hints = typing.get_type_hints(parent, include_extras=True) if isinstance(parent, type) else {}
        t = hints.get(name)
    else:
        args = typing.get_args(parent)
        t = args[0] if args else None
    metas: list[Any] = []
    stack = [t]
    while stack:
        t = stack.pop()
        origin = typing.get_origin(t)
        if origin is Annotated:
            base, *extra = typing.get_args(t)
            metas += [m for m in extra if isinstance(m, Meta)]
            stack.append(base)
        elif origin is Union:
            stack.extend(typing.get_args(t))
    return metas


def _interval(metas: list[Any]) -> tuple[str, str]:
    """("[0", "1)") of a number's bounds, or empty strings for a side without one."""
    lo = hi = ""
    for m in metas:
        if m.ge is not None or m.gt is not None:
            lo = f"[{m.ge!r}" if m.ge is not None else f"({m.gt!r}"
        if m.le is not None or m.lt is not None:
            hi = f"{m.le!r}]" if m.le is not None else f"{m.lt!r})"
    return lo, hi


def _strip(t: Any) -> Any:
    while True:
        origin = typing.get_origin(t)
        if origin is Annotated:
            t = typing.get_args(t)[0]
        elif origin is Union:
            args = [a for a in typing.get_args(t) if a is not UnsetType and a is not type(None)]
            if len(args) != 1:
                return t
            t = args[0]
        else:
            return t


def short(v: Any, limit: int = 60) -> str:
    """``repr(v)``, cut to ``limit`` characters (a 1 MB value never fills an error line)."""
    try:
        r = repr(v)
    except (RecursionError, ValueError):
        r = f"<{type(v).__name__}>"
    return r if len(r) <= limit else r[: limit - 3] + "..."


def why(exc: msgspec.ValidationError, data: Any, schema: Any) -> tuple[str, str]:
    """(the field path as the project writes it, what is wrong) of a msgspec validation error."""
    m = _AT.match(str(exc))
    msg, raw_path = (m.group("msg"), m.group("path") or "") if m else (str(exc), "")
    path = raw_path.lstrip(".")
    if m and m.group("key"):  # a table's key: the value is the table, so no "got" (it may be huge)
        _, kind = why(msgspec.ValidationError(m.group("msg")), None, None)
        return path, "has a key that " + kind.split(", got ")[0].replace("must be", "is not", 1)
    unknown = re.match(r"Object contains unknown field `(.*)`", msg)
    if unknown:
        name = f"{path}.{unknown.group(1)}" if path else unknown.group(1)
        fields = _field_type(schema, raw_path)
        known = ", ".join(getattr(fields, "__struct_fields__", ()))
        return name, "is not a known field" + (f" (known: {known})" if known else "")
    missing = re.match(r"Object missing required field `(.*)`", msg)
    if missing:
        return (f"{path}.{missing.group(1)}" if path else missing.group(1)), "is required"
    found, value = _lookup(data, raw_path)
    got = f", got {short(value)}" if found else ""
    if msg.startswith("Invalid enum value"):
        t = _field_type(schema, raw_path)
        choices = typing.get_args(t) if typing.get_origin(t) is Literal else ()
        return path, (f"must be one of {', '.join(map(str, choices))}" if choices else "is not a known value") + got
    typed = re.match(r"Expected `([^`]*(?:` \| `[^`]*)*)`(?:, got `([^`]*)`)?(.*)$", msg)
    if typed:
        kind, bound = _words(typed.group(1)), typed.group(3).strip()
        if bound == "of length >= 1":
            return path, f"must be {kind.replace('a ', 'a non-empty ', 1)}{got}"
        if bound.startswith("of length"):
            if isinstance(value, (list, dict, str)) and len(value) > 60:
                got = f", got {len(value)} {'characters' if isinstance(value, str) else 'items'}"
            return path, f"must be {kind} {bound.replace('of length', 'with length')}{got}"
        if bound.startswith("matching regex"):
            return path, f"must be {kind} of letters, digits, '_' and '-'{got}" if "A-Za-z0-9_" in bound \
                else f"must be {kind} {bound}{got}"
        if bound:
            lo, hi = _interval(_meta(schema, raw_path))
            if typed.group(1) == "float" and lo and hi:
                return path, f"must be a number in {lo}, {hi}{got}"
            return path, f"must be {bound}{got}"
        return path, f"must be {kind}{got}"
    return path, f"{msg[:1].lower()}{msg[1:]}{got}"


def decode(data: Any, schema: type[T], error: type[Exception], prefix: str = "field",
           source: str | None = None, root: str = "") -> T:
    """``data`` (plain TOML/JSON values) as ``schema``, or ``error`` in one line naming the path.

    ``prefix`` words the field (``"config field"``); ``source`` (a file) starts the line; ``root``
    is prepended to every path (``"policies[0]"`` for a table checked on its own)."""
    try:
        return msgspec.convert(data, schema, strict=True)
    except msgspec.ValidationError as exc:
        path, what = why(exc, data, schema)
        full = ".".join(p for p in (root, path) if p).replace(".[", "[")
        line = f"{prefix} '{full}' {what}" if full else f"{prefix.removesuffix(' field')} {what}"
        raise error(f"{source}: {line}" if source else line) from None


def known_fields(raw: Any, names: Any, fail: Any, prefix: str = "field") -> None:
    """The one unknown-field check of a table whose fields are a class's own (an op registered by a
    plugin): worded as :func:`decode` words it."""
    unknown = sorted(str(k) for k in raw if k not in names)
    if unknown:
        raise fail(f"{prefix} {short(unknown[0])} is not a known field (known: {', '.join(sorted(names))})")


# -- free-form values -----------------------------------------------------------------------------
def check_tree(value: Any, fail: Any, prefix: str = "field", path: str = "") -> None:
    """A free-form value (a backend's params, an op's fields): at most MAX_DEPTH deep and MAX_TREE
    values, numbers finite, strings at most MAX_TEXT characters. ``fail(line)`` builds the caller's
    error; the line is ``<prefix> '<path>' <why>`` (``config field 'editor.params.x' must be ...``)."""
    def line(at: str, what: str) -> Exception:
        return fail(f"{prefix} '{at}' {what}" if at else f"{prefix.removesuffix(' field')} {what}")

    seen = 0
    stack = [(value, path, 0)]
    while stack:
        v, at, depth = stack.pop()
        seen += 1
        if seen > MAX_TREE:
            raise line(path, f"holds more than {MAX_TREE} values")
        if depth > MAX_DEPTH:
            raise line(at, f"is nested more than {MAX_DEPTH} deep")
        if isinstance(v, float) and not math.isfinite(v):
            raise line(at, f"must be a finite number, got {v!r}")
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 2**63:
            raise line(at, "is too large an integer")
        if isinstance(v, str) and len(v) > MAX_TEXT:
            raise line(at, f"is longer than {MAX_TEXT} characters")
        if isinstance(v, dict):
            stack.extend((x, f"{at}.{k}" if at else str(k), depth + 1) for k, x in v.items())
        elif isinstance(v, (list, tuple)):
            stack.extend((x, f"{at}[{i}]", depth + 1) for i, x in enumerate(v))


__all__ = ["UNSET", "UnsetType", "Meta", "Table", "Opt", "Lst", "Vec", "Range", "IntRange", "given", "decode",
           "check_tree", "known_fields", "short", "why", "Finite", "Unit", "NonNeg", "Positive", "Count", "Seed", "Name", "Ident",
           "Text", "PathStr", "MAX_FLOAT", "MAX_NAME", "MAX_TEXT", "MAX_PATH", "MAX_ITEMS", "MAX_DEPTH",
           "MAX_TREE", "MAX_OPS", "MAX_PROGRAM_OBJECTS", "MAX_TEXT_BYTES"]

"""Name -> backend registries with lazy imports, and the optional-dependency guard.

Backends register a *dotted path* (``"roboart.core.editors.procedural:ProceduralEditor"``) so that
listing or choosing a backend never imports heavy packages; ``require_package`` turns a missing
optional dependency into one clear line naming the extra to install.
"""
from __future__ import annotations

import importlib
import inspect
from typing import Any, Generic, Mapping, TypeVar

from .errors import RoboartError

T = TypeVar("T")


class BackendError(RoboartError, RuntimeError):
    """A backend that cannot be used here (unknown name, missing extra, missing weights, ...)."""


class BackendParamError(BackendError):
    """Parameters a backend's constructor does not take (``param`` names the first offender)."""

    def __init__(self, message: str, param: str) -> None:
        super().__init__(message)
        self.param = param


def require_package(module: str, extra: str, pip_name: str | None = None) -> Any:
    """Import ``module`` or raise BackendError telling the user which roboart extra provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise BackendError(f"this backend needs the package {pip_name or module!r}: "
                           f"install it with pip install 'roboart[{extra}]'") from None


def version_at_least(module: Any, major_minor: tuple[int, int]) -> bool:
    """Whether an imported package's ``__version__`` is at least ``(major, minor)`` (for the few
    places where a backend's API was renamed inside our tested range)."""
    parts = []
    for piece in str(getattr(module, "__version__", "0")).split(".")[:2]:
        digits = "".join(c for c in piece if c.isdigit()) or "0"
        parts.append(int(digits))
    return tuple(parts + [0] * (2 - len(parts))) >= major_minor


def load_object(target: str) -> Any:
    """The object a ``"package.module:attr.sub"`` path names (ImportError / AttributeError if none)."""
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in filter(None, attr.split(".")):
        obj = getattr(obj, part)
    return obj


class Registry(Generic[T]):
    """Backends of one kind (editors, critics, embedders, scorers), registered by name.

    Two ways in: ``register(name, "module:attr")`` from Python, and, for a separately installed
    package, an entry point in the group ``roboart.<kind>s`` (``[project.entry-points."roboart.editors"]
    mine = "my_pkg.editor:MyEditor"`` in its pyproject.toml), found the first time a name is looked
    up; a TOML config then names it like a built-in. Entry points are read, not imported, until used.
    """

    def __init__(self, kind: str, group: str | None = None) -> None:
        self.kind = kind
        self.group = group or f"roboart.{kind}s"
        self._entries: dict[str, str | type] = {}
        self._discovered = False

    def register(self, name: str, target: str | type) -> None:
        self._entries[name] = target

    def _discover(self) -> None:
        """Add the installed packages' entry points of ``group`` (once; a Python registration wins)."""
        if self._discovered:
            return
        self._discovered = True
        from importlib.metadata import entry_points

        for ep in entry_points(group=self.group):
            self._entries.setdefault(ep.name, ep.value)

    def names(self) -> list[str]:
        self._discover()
        return sorted(self._entries)

    def get(self, name: str) -> type:
        self._discover()
        try:
            target = self._entries[name]
        except KeyError:
            raise BackendError(f"unknown {self.kind} {name!r}; available: {', '.join(self.names())}") from None
        if isinstance(target, str):
            try:
                target = load_object(target)
            except (ImportError, AttributeError) as exc:
                raise BackendError(f"the {self.kind} {name!r} cannot be loaded ({exc})") from None
            self._entries[name] = target
        return target  # type: ignore[return-value]

    def check(self, name: str, params: Mapping[str, Any]) -> None:
        """Raise BackendError unless ``name`` is registered and its constructor takes ``params``
        (no unknown parameter, no required one missing); checks names only, creates nothing."""
        try:
            sig = inspect.signature(self.get(name))
        except (TypeError, ValueError):  # no introspectable signature: the constructor will tell
            return
        accepted = {p.name: p for p in sig.parameters.values()
                    if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        takes_any = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
        unknown = sorted(k for k in params if k not in accepted and not takes_any)
        if unknown:
            raise BackendParamError(f"the {self.kind} {name!r} has no parameter {unknown[0]!r}; it takes: "
                                    f"{', '.join(accepted) or 'no parameters'}", unknown[0])
        missing = [p.name for p in accepted.values() if p.default is p.empty and p.name not in params]
        if missing:
            raise BackendParamError(f"the {self.kind} {name!r} needs the parameter {missing[0]!r}", missing[0])

    def create(self, name: str, **params: Any) -> T:
        self.check(name, params)
        return self.get(name)(**params)

"""Name -> backend registries with lazy imports, and the optional-dependency guard.

Backends register a *dotted path* (``"roboart.core.editors.procedural:ProceduralEditor"``) so that
listing or choosing a backend never imports heavy packages; ``require_package`` turns a missing
optional dependency into one clear line naming the extra to install.
"""
from __future__ import annotations

import importlib
from typing import Any, Generic, TypeVar

from .errors import RoboartError

T = TypeVar("T")


class BackendError(RoboartError, RuntimeError):
    """A backend that cannot be used here (unknown name, missing extra, missing weights, ...)."""


def require_package(module: str, extra: str, pip_name: str | None = None) -> Any:
    """Import ``module`` or raise BackendError telling the user which roboart extra provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise BackendError(f"this backend needs the package {pip_name or module!r}: "
                           f"install it with  pip install 'roboart[{extra}]'") from None


class Registry(Generic[T]):
    """Backends of one kind (editors, critics, embedders), registered by name."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, str | type] = {}

    def register(self, name: str, target: str | type) -> None:
        self._entries[name] = target

    def names(self) -> list[str]:
        return sorted(self._entries)

    def get(self, name: str) -> type:
        try:
            target = self._entries[name]
        except KeyError:
            raise BackendError(f"unknown {self.kind} {name!r}; available: {', '.join(self.names())}") from None
        if isinstance(target, str):
            module, _, attr = target.partition(":")
            target = getattr(importlib.import_module(module), attr)
            self._entries[name] = target
        return target  # type: ignore[return-value]

    def create(self, name: str, **params: Any) -> T:
        return self.get(name)(**params)

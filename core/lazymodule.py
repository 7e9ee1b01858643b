"""A module imported on first use: ``ndimage = lazy("scipy.ndimage")`` at the top of a module that
only needs it in some calls. Importing scipy.ndimage costs about 0.4 s, and the editors' modules are
imported by every run's preflight check, a cached one included, that never edits an image."""
from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any


class LazyModule:
    """Stands for the module ``name``: the first attribute read imports it."""

    def __init__(self, name: str) -> None:
        self._name = name
        self._module: ModuleType | None = None

    def __getattr__(self, attr: str) -> Any:
        if self._module is None:
            self._module = importlib.import_module(self._name)
        return getattr(self._module, attr)

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r}{' (imported)' if self._module is not None else ''}>"


def lazy(name: str) -> Any:
    """``name``'s module, imported on first use (typed ``Any``: attribute reads are the module's)."""
    return LazyModule(name)

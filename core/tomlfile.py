"""Reading the project's TOML files (factor library, run configs, sim realisations) with one-line errors."""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .errors import RoboartError


def parse_toml(text: str, source: str, error: type[RoboartError]) -> dict[str, Any]:
    """Parse TOML text; a syntax error raises ``error`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: invalid TOML ({exc})") from None


def read_toml(path: str | Path, what: str, error: type[RoboartError], source: str | None = None) -> dict[str, Any]:
    """Read a TOML file; a missing file raises ``error("<path>: <what> not found")``."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: {what} not found")
    return parse_toml(p.read_text(), source or str(p), error)

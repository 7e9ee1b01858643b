"""Reading the project's TOML files (factor library, run configs, sim realisations) with one-line errors."""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .errors import RoboartError

MAX_BYTES = 16 << 20  # a config, library or space file: far beyond any written by hand


def parse_toml(text: str, source: str, error: type[RoboartError]) -> dict[str, Any]:
    """Parse TOML text; a syntax error raises ``error`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: invalid TOML ({exc})") from None
    except RecursionError:
        raise error(f"{source}: invalid TOML (nested too deep)") from None


def read_toml(path: str | Path, what: str, error: type[RoboartError], source: str | None = None) -> dict[str, Any]:
    """Read a TOML file; a missing file raises ``error("<path>: <what> not found")``."""
    p = Path(path)
    if not p.is_file():  # a FIFO or a device is no file either: reading it could block
        raise error(f"{p}: {what} not found")
    try:
        if p.stat().st_size > MAX_BYTES:
            raise error(f"{p}: the {what} is larger than {MAX_BYTES >> 20} MB")
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: {what} is not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    return parse_toml(text, source or str(p), error)

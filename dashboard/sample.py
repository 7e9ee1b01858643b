"""Where the bundled sample lives: ``sample_data/`` and ``core/data/example_run.toml``, beside the code.

The wheel ships the sample as package data with the checkout's layout (``roboart/sample_data/`` beside
``roboart/core/``, setup.py), so the example config's ``../../sample_data`` paths resolve the same in a
checkout, an editable install and an installed wheel, and ``package_root()`` is the one place that
knows where that is. Environment overrides: ``ROBOART_SAMPLE_DATA``, ``ROBOART_SAMPLE_CONFIG``,
``ROBOART_SAMPLE_RUN``.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path


def package_root() -> Path:
    """The folder holding ``core/`` and ``sample_data/``: the checkout, or ``site-packages/roboart``."""
    import roboart.core

    return Path(roboart.core.__file__).resolve().parent.parent


def sample_data_dir() -> Path:
    return Path(os.environ.get("ROBOART_SAMPLE_DATA") or package_root() / "sample_data")


def example_config_path() -> Path:
    return Path(os.environ.get("ROBOART_SAMPLE_CONFIG") or package_root() / "core" / "data" / "example_run.toml")


def sample_run_dir() -> Path:
    """``~/.cache/roboart/sample-run-<key>``: one run per install and example configuration, so that
    two checkouts never write into each other's run and a changed example config starts a fresh run
    (instead of being refused by the run directory's same-configuration check)."""
    if os.environ.get("ROBOART_SAMPLE_RUN"):
        return Path(os.environ["ROBOART_SAMPLE_RUN"])
    config = example_config_path()
    text = config.read_bytes() if config.is_file() else b""
    key = hashlib.sha256(str(sample_data_dir().resolve()).encode() + b"\0" + text).hexdigest()[:12]
    return Path.home() / ".cache" / "roboart" / f"sample-run-{key}"

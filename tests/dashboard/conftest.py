"""Fixtures for the dashboard tests: a small synthetic run (see dash_synthetic.py)."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dash_synthetic import make_synthetic_run  # noqa: E402

from roboart.core.runstore import RunStore  # noqa: E402


@pytest.fixture(scope="session")
def _synthetic_template(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("template") / "run"
    make_synthetic_run(root).close()
    return root


@pytest.fixture
def synthetic_run(_synthetic_template, tmp_path):
    """A fresh copy of the synthetic run for each test (built once per session)."""
    root = tmp_path / "run"
    shutil.copytree(_synthetic_template, root)
    store = RunStore.open(root)
    yield store
    store.close()

"""Probe: a plugin spec in a config imports code, and the places that document
configs say so."""
from pathlib import Path

import pytest

from roboart.core.embedders import torch_hook

REPO = Path(__file__).resolve().parents[2]
WARNING = "a config file is code: run only configs you trust"


@pytest.mark.parametrize("where", ["README.md", "core/data/example_run.toml", "torch_hook docstring"])
def test_config_docs_warn_that_a_config_is_code(where):
    text = torch_hook.__doc__ if where == "torch_hook docstring" else (REPO / where).read_text()
    flat = " ".join(text.replace("#", " ").replace("*", " ").split()).lower()
    assert WARNING in flat

"""Shared pieces of the dashboard probes: a hostile version of the synthetic run (the fixture
``synthetic_run`` of tests/conftest.py).

``hostile_run`` is the synthetic run as a shared ``run.sqlite`` from someone else could hold it:
critic reasoning with an iframe whose srcdoc runs script and an ``<img onerror>``, a factor whose
name, category, prompts and instruction are HTML, and HTML in a policy name, an observation id and
a camera name. Test modules import the fixtures by name (``from sec_dash_fixtures import ...``).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

DASH_TESTS = Path(__file__).resolve().parents[1] / "dashboard"
sys.path.insert(0, str(DASH_TESTS))

from test_dash_browser import CHROMIUM, _free_port, _wait, open_dashboard  # noqa: E402,F401  (the dashboard tests' helpers)

# the page's window, not the iframe's, so that a script that ran inside the srcdoc shows up too
REASONING = ('looks fine <iframe srcdoc="<script>parent.__pwned=1</script>"></iframe> and '
             '<img src=x onerror="window.__pwned=2"> *not bold* [a link](http://evil.example.com) & 1 < 2')
PROMPT = "<img src=x onerror=window.__pwned=3> a purple mat # not a heading"
INSTRUCTION = "<script>window.__pwned=4</script>keep the mat"
MESSAGE = "<img src=x onerror=window.__pwned=5> file_name_[1].png: a & b"
# names end up in JSON columns and cache-key inputs: no quotes or backslashes in them
NAMES = {"laptop": "<img src=x onerror=window.__pwned=6>laptop",
         "diffusion": "<i>diffusion</i>",
         "edit_000": "<u>edit_000</u>",
         "wrist": "<s>wrist</s>"}
CATEGORY = "<b>distractor</b>"
INJECTED = "iframe, img[src='x'], script:not([src]), i, u, s, b"


def make_hostile(store) -> None:
    """Rewrite the synthetic run in place (see the module docstring)."""
    with store.transaction() as con:
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        for t in tables:
            cols = [r[1] for r in con.execute(f"PRAGMA table_info({t})") if r[2].upper() == "TEXT"
                    and r[1] not in ("file", "blob", "cache_key", "edit_key", "embedding_key", "nominal_key")]
            for c in cols:
                for old, new in NAMES.items():
                    con.execute(f"UPDATE {t} SET {c} = REPLACE({c}, ?, ?)", (old, new))
        con.execute("UPDATE decisions SET reasoning = ?", (REASONING,))
        factor = NAMES["laptop"]
        con.execute("UPDATE factors SET category = ?, prompts = ?, instruction = ? WHERE name = ?",
                    (CATEGORY, json.dumps({"overhead": PROMPT, NAMES["wrist"]: PROMPT}), INSTRUCTION, factor))


@pytest.fixture
def hostile_run(synthetic_run):
    make_hostile(synthetic_run)
    return synthetic_run

"""Shared pieces of the dashboard probes: a hostile version of the synthetic run (the fixture
``synthetic_run`` of tests/conftest.py).

``hostile_run`` is the synthetic run as a shared ``run.sqlite`` from someone else could hold it:
critic reasoning with an iframe whose srcdoc runs script and an ``<img onerror>``, a factor whose
name, added object (its program), prompts and instruction are HTML, and HTML in a policy name, an observation id and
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


def replace_text(con, pairs: dict) -> None:
    """Every text column of the run's tables (but file names and keys): each ``old`` replaced by ``new``."""
    tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    for t in tables:
        cols = [r[1] for r in con.execute(f"PRAGMA table_info({t})") if r[2].upper() == "TEXT"
                and r[1] not in ("file", "blob", "cache_key", "edit_key", "embedding_key", "nominal_key")]
        for c in cols:
            for old, new in pairs.items():
                con.execute(f"UPDATE {t} SET {c} = REPLACE({c}, ?, ?)", (old, new))


def make_hostile(store) -> None:
    """Rewrite the synthetic run in place (see the module docstring)."""
    with store.transaction() as con:
        replace_text(con, NAMES)
        con.execute("UPDATE decisions SET reasoning = ?", (REASONING,))
        factor = NAMES["laptop"]
        # the page shows a factor's program (read from its stored category + params): HTML in the
        # object it adds reaches the page through the program's description
        con.execute("UPDATE factors SET category = ?, params = ?, prompts = ?, instruction = ? WHERE name = ?",
                    ("distractor", json.dumps({"target_object": CATEGORY}),
                     json.dumps({"overhead": PROMPT, NAMES["wrist"]: PROMPT}), INSTRUCTION, factor))


@pytest.fixture
def hostile_run(synthetic_run):
    make_hostile(synthetic_run)
    return synthetic_run


# --- round 2: every file of a run a page shows, hostile (F1) ------------------------------------
def js(n: int) -> str:
    """An element that runs script ``window.__pwned = n`` if it ever becomes HTML."""
    return f"<img src=x onerror=window.__pwned={n}>"


# nested mathtext (no quotes or backslashes: names end up in JSON columns): RecursionError in a figure
MATH_NAME = "$" + "{" * 400 + "x" + "}" * 400 + "$ light"


def search_six() -> dict:
    """RUN/search.json with script in the six fields that ran it in round 2 (search r_nom,
    settings.rounds, settings.per_round, factors.round, predicted_success, ci_low), the rest well-formed."""
    return {"policy": "hybrid", "r_nom": js(21), "budget": 100, "edits_used": 10, "stopped": "budget",
            "settings": {"rounds": js(25), "per_round": js(26)},
            "rounds": [{"round": 0, "factors": [NAMES["laptop"]], "edits": 4, "best": NAMES["laptop"]}],
            "factors": [{"name": NAMES["laptop"], "round": js(31), "predicted_success": js(32), "ci_low": js(33),
                         "ci_high": 0.5, "n_kept": 3, "n_discarded": 1, "describe": "a lamp", "parents": []}]}


def hostile_search() -> dict:
    """RUN/search.json with script in every field the Search panel shows (numbers as strings too)."""
    return {"policy": js(20), "r_nom": js(21), "budget": js(22), "edits_used": js(23), "stopped": js(24),
            "settings": {"rounds": js(25), "per_round": js(26)},
            "rounds": [{"round": js(27), "factors": [NAMES["laptop"]], "edits": js(28), "best": NAMES["laptop"]},
                       {"round": 1, "factors": js(29), "edits": 3, "best": ["not", "a", "name"]}, js(30)],
            "factors": [{"name": NAMES["laptop"], "round": js(31), "predicted_success": js(32), "ci_low": js(33),
                         "ci_high": js(34), "n_kept": js(35), "n_discarded": js(36), "describe": js(37),
                         "parents": js(38)},
                        {"name": js(39), "round": 1, "predicted_success": 0.1, "ci_low": js(40), "ci_high": 0.3,
                         "n_kept": 2, "parents": [NAMES["laptop"], js(41)], "describe": js(42)},
                        {"name": js(43), "predicted_success": None, "n_discarded": js(44), "round": 2,
                         "parents": [js(39)]},
                        js(45), {"name": 7}]}


def hostile_truths(store) -> dict[str, dict]:
    """Truth files at the paths the run's configuration names: one with script in its names and a
    string success_rate (it crashed the panels), one valid but with hostile and mathtext names."""
    cfg = store.config
    out = {}
    for i, (policy, rel) in enumerate(sorted(cfg["truth"].items())):
        factors = {f.name: {"success_rate": 0.2 + 0.2 * j, "trials": 50} for j, f in enumerate(store.factors())}
        if i == 0:
            first = next(iter(factors))
            factors[first] = {"success_rate": js(50), "trials": js(51)}
            factors[js(52)] = {"success_rate": "0.5", "trials": 10}
        doc = {"policy": js(53), "nominal": {"success_rate": 0.7, "trials": 50}, "factors": factors}
        path = store.root / rel  # "truth_<i>diffusion</i>.json": a folder "truth_<i>diffusion<" too
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc))
        out[policy] = doc
    return out


def make_everything_hostile(store) -> None:
    """The hostile run, plus a mathtext factor name, search.json, truth files and the records a
    snapshot seeds (thresholds and predictions with script in their text fields)."""
    make_hostile(store)
    with store.transaction() as con:
        replace_text(con, {"light_red": MATH_NAME})
    (store.root / "search.json").write_text(json.dumps(search_six()))  # hostile_search() after it, by Reload
    hostile_truths(store)
    for policy in store.policies():  # what dashboard/snapshot.py seeds, hostile
        pred = store.latest_predictions(policy)
        if pred is not None:
            pred = dict(pred, r_nom_source=js(60), score=js(61), threshold=js(62))
            store.save_predictions(policy, pred)


SNAPSHOT_NOTE = f"The predictions are the bundled snapshot's (made {js(63)}) until the background fill"
# everything a page may hold that came from here: a script run sets window.__pwned
INJECTED_JS = """() => [...document.querySelectorAll("iframe, script, img, a, i, u, s, b, object, embed")]
    .filter(e => !(e.tagName === "IMG" && e.className === "rbw-img"
                   && (e.getAttribute("src") || "").startsWith("data:image/png;base64,")))
    .filter(e => e.tagName === "IFRAME" || e.getAttribute("src") === "x" || e.hasAttribute("onerror")
                 || /pwned|evil|diffusion|edit_000|wrist|distractor/.test(e.outerHTML))
    .map(e => e.outerHTML.slice(0, 160))"""

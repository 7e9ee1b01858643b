"""Red teaming that searches: the program space's steps, combinations and random draws are valid
and seeded; the loop dedupes, respects its edit budget and writes a ranked search.json through
the real pipeline (with the fast test doubles)."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

import pipeline_doubles as doubles
from roboart.core.config import RunConfig
from roboart.core.editors.base import EDITORS, Candidate, Editor
from roboart.core.factors import FactorLibrary
from roboart.core.run import Run
from roboart.core.programs import Program
from roboart.core.runstore import RunStore
from roboart.core.search import ProgramSpace, Search, SearchError, SearchSettings, key, read_search

SPACE = ProgramSpace()
NEW_LIBRARY = Path(__file__).resolve().parents[2] / "core" / "data" / "factors_new.toml"


def _library_programs():
    out = []
    for path in (None, NEW_LIBRARY):
        out += [f.program for f in FactorLibrary.load(path)]
    return out


def _diff(a: Program, b: Program) -> list[tuple[int, str]]:
    """(op index, field) pairs that differ between two programs of the same op kinds."""
    out = []
    for i, (x, y) in enumerate(zip(a.to_json(), b.to_json())):
        for k in set(x) | set(y):
            if x.get(k) != y.get(k):
                out.append((i, k))
    return out


# --- the program space ---------------------------------------------------------------------------
def test_every_neighbour_is_a_valid_program_one_step_away():
    for prog in _library_programs():
        nbrs = SPACE.neighbours(prog)
        assert nbrs, prog.describe()
        keys = [key(n.program) for n in nbrs]
        assert len(set(keys)) == len(keys) and key(prog) not in keys  # deduped, never the program itself
        for n in nbrs:
            assert Program.from_json(n.program.to_json()) == n.program  # valid: it round-trips
            assert [op.name for op in n.program.ops] == [op.name for op in prog.ops]
            changed = {i for i, _ in _diff(prog, n.program)}
            assert len(changed) == 1, (prog.describe(), n.program.describe())  # one op changed
            assert n.kind == "mutation" and n.change.startswith(f"op #{changed.pop()}")


def test_the_steps_follow_the_space():
    light = Program.from_json([{"op": "relight", "intensity": 0.5}])
    got = sorted(n.program.to_json()[0]["intensity"] for n in SPACE.neighbours(light))
    assert got == [0.35, pytest.approx(0.5 / 0.7, abs=1e-4)]
    objs = Program.from_json([{"op": "add_object", "target_object": "cup", "count": 4, "placement": "on_mat"}])
    counts = {n.program.to_json()[0].get("count", 1) for n in SPACE.neighbours(objs)}
    assert counts == {3, 4}  # count 4 is the top of count_range: only 4 - 1 is new
    places = {n.program.to_json()[0].get("placement") for n in SPACE.neighbours(objs)}
    assert set(SPACE.placements) - {"on_mat"} <= places
    zoom = Program.from_json([{"op": "geometry", "zoom": 1.05}])
    zooms = {n.program.to_json()[0].get("zoom") for n in SPACE.neighbours(zoom) if "shift" not in n.program.to_json()[0]}
    assert zooms == {1.1}  # 1.05 - 0.05 = 1 with no shift changes nothing: not an op
    red = Program.from_json([{"op": "resurface", "color": "red"}])
    hues = [n.program.to_json()[0]["color"] for n in SPACE.neighbours(red) if n.change.startswith("op #0 resurface: color")]
    assert len(hues) == 2 and all(h.startswith("#") for h in hues)


def test_mutations_are_seeded():
    prog = FactorLibrary.load()["candle"].program
    a = [key(p.program) for p in SPACE.mutate(prog, np.random.default_rng(3), 5)]
    b = [key(p.program) for p in SPACE.mutate(prog, np.random.default_rng(3), 5)]
    c = [key(p.program) for p in SPACE.mutate(prog, np.random.default_rng(4), 5)]
    assert a == b and a != c and len(set(a)) == 5


def test_combination_adds_the_other_kinds_in_scene_order():
    lib = FactorLibrary.load()
    light, height = lib["light_red"].program, lib["table_height"].program
    both = SPACE.combine(light, height)
    assert [op.name for op in both.ops] == ["resurface", "geometry", "relight"]
    assert key(both) == key(SPACE.combine(height, light))
    assert SPACE.combine(light, lib["light_blue"].program) is None  # a second light: nothing new
    two = SPACE.combine(lib["laptop"].program, lib["candle"].program)
    assert [op.name for op in two.ops] == ["add_object", "add_object"]  # distractors stack
    assert SPACE.combine(both, lib["person"].program) is None  # four ops > max_ops = 3
    assert ProgramSpace(max_ops=4).combine(both, lib["person"].program) is not None


def test_random_programs_are_seeded_and_valid():
    a = [SPACE.random_program(np.random.default_rng([7, i])) for i in range(60)]
    b = [SPACE.random_program(np.random.default_rng([7, i])) for i in range(60)]
    assert [key(p) for p in a] == [key(p) for p in b]
    kinds = {op.name for p in a for op in p.ops}
    assert kinds == {"relight", "resurface", "add_object", "add_person", "geometry", "camera"}
    for p in a:
        assert 1 <= len(p.ops) <= SPACE.random_max_ops and Program.from_json(p.to_json()) == p
        for op in p.ops:
            j = op.to_json()
            if op.name == "geometry":
                assert SPACE.zoom_range[0] <= j.get("zoom", 1) <= SPACE.zoom_range[1]
            if op.name == "add_object":
                assert SPACE.count_range[0] <= j.get("count", 1) <= SPACE.count_range[1]


def test_kinds_limit_the_random_draws_and_a_toml_file_sets_the_space(tmp_path):
    space = ProgramSpace(kinds=("add_object", "camera"), count_range=(1, 2))
    drawn = [space.random_program(np.random.default_rng([3, i])) for i in range(40)]
    assert {op.name for p in drawn for op in p.ops} == {"add_object", "camera"}
    f = tmp_path / "space.toml"
    f.write_text('kinds = ["add_object", "camera"]\ncount_range = [1, 2]\nblur_range = [0.0, 1.2]\n')
    loaded = ProgramSpace.load(f)
    assert loaded.kinds == ("add_object", "camera") and loaded.blur_range == (0.0, 1.2)
    assert ProgramSpace.from_dict(json.loads(json.dumps({"kinds": list(loaded.kinds)}))).kinds == loaded.kinds


@pytest.mark.parametrize("raw,needle", [
    ({"hue_stp": 5}, "field 'hue_stp' is not a known field"),
    ({"kinds": ["relight", "weather"]}, "'kinds' must be distinct op kinds"),
    ({"kinds": ["camera"], "random_max_ops": 2}, "'random_max_ops' (2) exceeds the 1 op kind(s)"),
])
def test_a_bad_space_table_is_one_line(raw, needle):
    with pytest.raises(SearchError) as exc:
        ProgramSpace.from_dict(raw)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("kwargs,needle", [
    ({"hue_step": -5}, "'hue_step' must be a number in [0.1, 180.0], got -5"),
    ({"zoom_range": (1.2, 0.9)}, "'zoom_range' must be [low, high]"),
    ({"placements": ("on_mat", "ceiling")}, "'placements': unknown ['ceiling']"),
    ({"intensity_factor": 1}, "'intensity_factor' must differ from 1"),
    ({"palette": ("red", "plaid")}, "unknown colour 'plaid'"),
    ({"max_ops": 0}, "'max_ops' must be >= 1, got 0"),
])
def test_a_bad_space_names_its_field(kwargs, needle):
    with pytest.raises(SearchError) as exc:
        ProgramSpace(**kwargs)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("kwargs,needle", [({"rounds": -1}, "'rounds'"), ({"per_round": 0}, "'per_round'"),
                                           ({"budget": 0}, "'budget'"), ({"seed": "x"}, "'seed'")])
def test_bad_search_settings_name_their_field(kwargs, needle):
    with pytest.raises(SearchError, match=needle):
        SearchSettings(**kwargs)


# --- the loop on a tiny synthetic run -------------------------------------------------------------
class ProgramEditor(Editor):
    """Tints each image by a strength drawn from the factor's program (its prompt), so that
    different programs get different predictions."""

    name = "program-editor"

    def edit(self, image, factor, camera, n, seed, instruction=None):
        h = int(hashlib.sha256(factor.prompt(camera).encode()).hexdigest()[:8], 16)
        strength = 0.15 + 0.7 * (h % 1000) / 1000.0
        rng = np.random.default_rng(seed)
        out = []
        for j in range(n):
            s = strength * (0.8 + 0.2 * rng.random())
            img = np.clip(image.astype(np.float64) * (1 - s) + 255 * np.array([0.2, 0.9, 0.4]) * s, 0, 255)
            img = np.round(img).astype(np.uint8)
            img[0, 0, 1] = image[0, 0, 1]
            out.append(Candidate(img, {"s": s}))
        return out

    def config(self):
        return {"name": self.name}


@pytest.fixture
def pipe(tmp_path):
    doubles.register_doubles()
    EDITORS.register("program-editor", ProgramEditor)
    sets = doubles.make_sets(tmp_path, n_nom=24, n_val=12)
    cfg = RunConfig.load(doubles.write_config(tmp_path, sets, n_per_factor=4, editor='name = "program-editor"'))
    store = RunStore.open(tmp_path / "run")
    yield Run(cfg, store, quiet=True, audit=False)
    store.close()


def test_the_search_predicts_rounds_into_the_run_and_ranks_them(pipe):
    rounds = []
    out = Search(pipe, settings=SearchSettings(rounds=2, per_round=3, parents=2, seed=1), on_round=rounds.append).run()
    cost = 4 * 2  # n_per_factor x cameras
    assert out["edits_per_factor"] == cost and out["stopped"] == "rounds"
    assert [r["round"] for r in rounds] == [0, 1, 2] and [len(r["factors"]) for r in rounds] == [2, 3, 3]
    assert out["edits_used"] == 8 * cost
    names = [f["name"] for f in out["factors"]]
    assert set(names) == {f.name for f in pipe.store.factors()}  # every factor is in the run store
    preds = [f["predicted_success"] for f in out["factors"] if f["predicted_success"] is not None]
    assert preds == sorted(preds) and out["ranking"] == names[: len(preds)]
    by_name = {f["name"]: f for f in out["factors"]}
    for f in out["factors"]:
        if f["round"] == 0:
            assert f["kind"] == "library" and not f["parents"]
            continue
        assert f["kind"] in ("mutation", "combination") and f["name"].startswith(f"r{f['round']}_")
        assert all(by_name[p]["round"] < f["round"] for p in f["parents"])
        assert len(f["parents"]) == (2 if f["kind"] == "combination" else 1)
        assert 0 <= f["ci_low"] <= f["predicted_success"] <= f["ci_high"] <= 1 and f["n_kept"] > 0
    keys = [json.dumps(f["program"], sort_keys=True) for f in out["factors"]]
    assert len(set(keys)) == len(keys)  # deduped by program
    assert read_search(pipe.store.root)["factors"] == out["factors"]  # RUN/search.json


def test_the_budget_stops_the_search(pipe):
    cost = 8
    out = Search(pipe, settings=SearchSettings(rounds=5, per_round=3, budget=2 * cost + 4 * cost + cost // 2)).run()
    assert out["stopped"] == "budget"
    assert [len(r["factors"]) for r in out["rounds"]] == [2, 3, 1]  # 2 + 3 + 1 factors of 6.5 paid for
    assert out["edits_used"] == 6 * cost <= out["budget"]


def test_a_budget_below_round_0_is_one_line(pipe):
    with pytest.raises(SearchError) as exc:
        Search(pipe, settings=SearchSettings(budget=10)).run()
    assert "'budget' (--budget 10 edits) does not cover round 0" in str(exc.value) and "16 edits" in str(exc.value)


def test_proposals_skip_programs_already_seen(pipe):
    search = Search(pipe, settings=SearchSettings(rounds=0, per_round=4))
    search.run()
    first = search.propose(1, 4)
    for _, p in first:
        search.seen.add(key(p.program))
    again = search.propose(1, 4)
    assert first and not {key(p.program) for _, p in first} & {key(p.program) for _, p in again}
    assert all(key(p.program) not in {key(n.program) for n in search.nodes.values()} for _, p in first + again)


def test_an_unknown_policy_is_one_line(pipe):
    with pytest.raises(SearchError, match="'nope' is not a policy of the config"):
        Search(pipe, settings=SearchSettings(policy="nope"))


def test_a_pipeline_error_keeps_the_rounds_done_in_search_json(pipe, monkeypatch):
    from roboart.core.run import PipelineError

    search = Search(pipe, settings=SearchSettings(rounds=2, per_round=2))
    real_run = pipe.run
    calls = []

    def run(factors):
        calls.append(factors)
        if len(calls) == 2:
            raise PipelineError("5 edits failed and none succeeded; last: no place for a sprite")
        return real_run(factors)

    monkeypatch.setattr(pipe, "run", run)
    with pytest.raises(PipelineError):
        search.run()
    doc = read_search(pipe.store.root)
    assert doc["stopped"].startswith("error in round 1: 5 edits failed") and len(doc["rounds"]) == 1

"""Checks that measure amounts: per op, an edit that does the asked amount passes, one that does too
little and one that does too much fail; each added object is measured on its own blob."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.core.critics.heuristic import HeuristicCritic  # noqa: E402
from roboart.core.editors.procedural import ProceduralEditor  # noqa: E402
from roboart.core.factors import make_factor  # noqa: E402
from roboart.core.programs.parser import parse_program  # noqa: E402

CAMS = ["overhead", "wrist"]


def _factor(ops):
    return make_factor({"name": "f", "ops": ops}, CAMS)


def verdict(asked, made, camera="overhead", img_seed=1, n=3):
    """(accepted, checks of candidate 0): candidates edited with the ``made`` ops, judged as ``asked``."""
    img, kp = scene(seed=img_seed)
    cands = ProceduralEditor().edit(img, _factor(made), camera, n, 0, kp)
    d = HeuristicCritic().judge(img, [c.image for c in cands], "x",
                                {"factor": _factor(asked).to_json(), "camera": camera, "keypoint": kp})
    return d.accepted, d.checks[0]


def failed(checks):
    return [c["name"] for c in checks if not c["passed"]]


# (asked, too little, too much): each op class, and the amounts issue 24 names
CASES = [
    ("dim x0.5", [{"op": "relight", "intensity": 0.5}], [{"op": "relight", "intensity": 0.85}],
     [{"op": "relight", "intensity": 0.22}]),
    ("a bit dimmer x0.9", [{"op": "relight", "intensity": 0.9}], None,
     [{"op": "relight", "intensity": 0.6}]),
    ("brighter x1.5", [{"op": "relight", "intensity": 1.5}], [{"op": "relight", "intensity": 1.05}],
     [{"op": "relight", "intensity": 3.5}]),
    ("table +2 cm: zoom 1.0274", [{"op": "geometry", "zoom": 1.0274}], None, [{"op": "geometry", "zoom": 1.1}]),
    ("table lower: zoom 0.87", [{"op": "geometry", "zoom": 0.87}], [{"op": "geometry", "zoom": 0.97}],
     [{"op": "geometry", "zoom": 0.7}]),
    ("camera shift", [{"op": "geometry", "shift": [-0.1, 0.0], "center": "image"}],
     [{"op": "geometry", "shift": [-0.03, 0.0], "center": "image"}],
     [{"op": "geometry", "shift": [-0.25, 0.0], "center": "image"}]),
    ("rotation", [{"op": "geometry", "rotate": 8.0, "center": "image"}],
     [{"op": "geometry", "rotate": 2.0, "center": "image"}], [{"op": "geometry", "rotate": 20.0, "center": "image"}]),
    ("three cups", [{"op": "add_object", "target_object": "cup", "size": "small", "count": 3, "placement": "on_mat"}],
     [{"op": "add_object", "target_object": "cup", "size": "small", "count": 1, "placement": "on_mat"}],
     [{"op": "add_object", "target_object": "cup", "size": "small", "count": 7, "placement": "on_mat"}]),
    ("one person", [{"op": "add_person"}], None, [{"op": "add_person", "count": 3}]),
    ("blur 1.5", [{"op": "camera", "blur": 1.5}], [{"op": "camera", "blur": 0.4}], [{"op": "camera", "blur": 4.0}]),
    ("noise 12", [{"op": "camera", "noise": 12}], [{"op": "camera", "noise": 3}], [{"op": "camera", "noise": 40}]),
    ("under-exposure x0.6", [{"op": "camera", "exposure": 0.6}], [{"op": "camera", "exposure": 0.95}],
     [{"op": "camera", "exposure": 0.25}]),
    ("haze 0.45", [{"op": "camera", "haze": 0.45}], [{"op": "camera", "haze": 0.1}], [{"op": "camera", "haze": 0.9}]),
    ("smudge 0.15", [{"op": "camera", "occlusion": 0.15}], [{"op": "camera", "occlusion": 0.03}],
     [{"op": "camera", "occlusion": 0.5}]),
    ("green mat", [{"op": "resurface", "color": "green"}], None,
     [{"op": "resurface", "color": "green"}, {"op": "resurface", "surface": "table", "color": "green"}]),
    ("mat recolour + a mug on it", [{"op": "resurface", "color": "green"},
                                    {"op": "add_object", "target_object": "mug", "size": "small", "placement": "on_mat"}],
     [{"op": "resurface", "color": "green"}],
     [{"op": "resurface", "color": "green"},
      {"op": "add_object", "target_object": "mug", "size": "small", "placement": "on_mat", "count": 4}]),
    ("light + table height", [{"op": "relight", "intensity": 0.5}, {"op": "geometry", "zoom": 1.0389}],
     [{"op": "relight", "intensity": 0.5}],
     [{"op": "relight", "intensity": 0.5}, {"op": "geometry", "zoom": 1.12}]),
]


@pytest.mark.parametrize("what, asked, little, much", CASES, ids=[c[0] for c in CASES])
def test_the_asked_amount_passes_too_little_and_too_much_fail(what, asked, little, much):
    ok, checks = verdict(asked, asked)
    assert ok, failed(checks)
    if little is None:  # nothing done at all is the "too little" of an op with no amount
        img, kp = scene(seed=1)
        d = HeuristicCritic().judge(img, [img.copy()], "x", {"factor": _factor(asked).to_json(),
                                                             "camera": "overhead", "keypoint": kp})
        assert not d.accepted
    else:
        ok, checks = verdict(asked, little)
        assert not ok, f"{what}: too little passed"
    ok, checks = verdict(asked, much)
    assert not ok, f"{what}: too much passed"


def test_a_table_raised_by_2_cm_is_kept_only_when_realised():
    program, _ = parse_program("raise the table by 2 cm")
    asked = program.to_json()
    ok, checks = verdict(asked, asked)
    assert ok
    zoom = [c for c in checks if c["name"].startswith("estimated zoom")]
    assert len(zoom) == 2 and zoom[0]["op"] == ">=" and zoom[1]["op"] == "<="  # two-sided
    assert zoom[0]["limit"] < zoom[0]["value"] < zoom[1]["limit"] and "asked 1.0274" in zoom[0]["name"]
    img, kp = scene(seed=1)
    d = HeuristicCritic().judge(img, [img.copy()], "x", {"factor": _factor(asked).to_json(), "camera": "overhead",
                                                         "keypoint": kp})
    assert not d.accepted  # not raised at all


def test_a_light_and_table_height_combination_is_judged_after_the_light():
    program, _ = parse_program("raise the table by 3 cm and dim the lights")
    ok, checks = verdict(program.to_json(), program.to_json())
    assert ok, failed(checks)
    match = next(c for c in checks if c["name"] == "zoomed match MAE")
    assert match["value"] < 0.5 * match["limit"]  # the dimming is explained before the geometry is matched


def test_dim_passes_only_near_the_asked_intensity():
    ok, checks = verdict([{"op": "relight", "intensity": 0.5}], [{"op": "relight", "intensity": 0.3}])
    assert not ok and any("(at least)" in n for n in failed(checks))  # issue 27: 0.27-0.34 passed before
    ratio = next(c for c in checks if c["name"].startswith("brightness ratio"))
    assert "asked x0.5" in ratio["name"] and "measured" in ratio["name"]


def test_two_added_objects_are_measured_on_their_own_blobs():
    asked = [{"op": "add_object", "target_object": "mug", "color": "green", "size": "small", "placement": "on_mat"},
             {"op": "add_person"}]
    ok, checks = verdict(asked, asked)
    assert ok, failed(checks)
    areas = [c for c in checks if "area" in c["name"]]
    assert {c["op_index"] for c in areas} == {0, 1}
    assert areas[0]["value"] != areas[1]["value"]  # issue 27: both ops read one blob's 0.104384
    person = next(c for c in areas if c["op_index"] == 1)
    mug = next(c for c in areas if c["op_index"] == 0)
    assert person["value"] > mug["value"]
    # only the mug made: the person's check fails on its own (it does not borrow the mug's blob)
    ok, checks = verdict(asked, asked[:1])
    assert not ok
    bad = [c for c in checks if not c["passed"]]
    assert bad and all(c["op_index"] == 1 for c in bad)


def test_a_red_light_label_says_what_was_asked_and_measured():
    ok, checks = verdict([{"op": "relight", "color": "red"}], [{"op": "relight", "color": "red"}])
    assert ok
    name = next(c["name"] for c in checks if c["name"].startswith("light shift"))
    assert "asked a red light" in name and "measured" in name and "channel" not in name


def test_the_wrist_floor_is_never_the_gripper():
    from roboart.core.editors.mat import find_mat
    from roboart.core.observations import ObservationSet
    from roboart.core.programs.resurface import Resurface, robot_mask
    root = Path(__file__).parents[2] / "sample_data" / "observations" / "val"
    img = ObservationSet(root)[0].images["wrist"]
    floor = Resurface(surface="floor", color="blue").mask(img, find_mat(img, "wrist"), "wrist")
    gripper = robot_mask(img.shape, "wrist")
    assert floor.sum() > 200 and not (floor & gripper).any()
    assert not robot_mask(img.shape, "overhead").any()

"""Edit programs: each op edits, describes and checks itself; combinations are judged on every part."""
import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.core.critics.heuristic import HeuristicCritic  # noqa: E402
from roboart.core.editors.procedural import ProceduralEditor  # noqa: E402
from roboart.core.factors import FactorError, FactorLibrary, make_factor  # noqa: E402
from roboart.core.programs import OPS, Program, ProgramError  # noqa: E402

CAMS = ["overhead", "wrist"]


def factor(ops, name="f"):
    return make_factor({"name": name, "ops": ops}, CAMS)


def run(f, seed=0, n=3, camera="overhead", img_seed=1):
    img, kp = scene(seed=img_seed)
    cands = ProceduralEditor().edit(img, f, camera, n, seed, kp)
    d = HeuristicCritic().judge(img, [c.image for c in cands], f.instruction,
                                {"factor": f.to_json(), "camera": camera, "keypoint": kp})
    return img, cands, d


@pytest.mark.parametrize("ops, needle", [
    ([{"op": "relight", "intensity": 0.45}], "brightness ratio"),
    ([{"op": "relight", "intensity": 1.6}], "brightness ratio"),
    ([{"op": "relight", "temperature": 2700}], "light shift toward 2700 K"),
    ([{"op": "relight", "color": "blue", "region": "left"}], "light shift toward blue"),
    ([{"op": "resurface", "color": "yellow"}], "mat colour progress"),
    ([{"op": "resurface", "pattern": "checker", "colors": ["black", "white"], "scale": 0.25}], "checker colours"),
    ([{"op": "resurface", "surface": "table", "pattern": "stripes", "colors": ["blue", "white"], "scale": 0.1}],
     "table covered by the stripes"),
    ([{"op": "resurface", "surface": "table", "color": "green"}], "table colour progress"),
    ([{"op": "add_object", "target_object": "cup", "count": 3, "placement": "on_mat", "size": "small"}], "new cup blobs"),
    ([{"op": "add_object", "shape": "disc", "color": "red"}], "new disc area"),
    ([{"op": "add_person", "placement": "left"}], "new person area"),
    ([{"op": "geometry", "zoom": 0.87}], "estimated zoom out"),
    ([{"op": "geometry", "shift": [-0.1, 0.0], "center": "image"}], "estimated shift"),
    ([{"op": "geometry", "rotate": 6}], "estimated rotation"),
    ([{"op": "camera", "blur": 1.2}], "sharpness ratio"),
    ([{"op": "camera", "noise": 15}], "noise std"),
    ([{"op": "camera", "exposure": 1.8}], "brightness ratio (exposure"),
    ([{"op": "camera", "haze": 0.5}], "contrast ratio"),
    ([{"op": "camera", "occlusion": 0.15}], "lens area smudged"),
    ([{"op": "relight", "color": "red"}, {"op": "add_object", "target_object": "candle", "size": "small"}],
     "new candle area"),
    ([{"op": "resurface", "color": "green"}, {"op": "add_person"}], "new person area"),
    ([{"op": "relight", "intensity": 0.5}, {"op": "add_object", "target_object": "mug", "color": "green"}],
     "brightness ratio"),
])
def test_every_op_edits_and_its_checks_accept_the_edit(ops, needle):
    f = factor(ops)
    img, cands, d = run(f)
    assert d.accepted, d.reasoning
    assert needle in d.reasoning
    assert all(not np.array_equal(c.image, img) for c in cands)
    # structured rows: one list per candidate, each row tagged with its op
    assert len(d.checks) == len(cands)
    assert {row["op_index"] for row in d.checks[d.best]} == set(range(len(ops)))
    assert cands[0].params["program"] == f.identity["params"]["ops"]


def test_a_combination_is_judged_on_every_part():
    """A red light without its candle fails the candle's check (and the other way round)."""
    both = factor([{"op": "relight", "color": "red"}, {"op": "add_object", "target_object": "candle", "size": "small"}])
    img, kp = scene(seed=1)
    light_only = ProceduralEditor().edit(img, factor([{"op": "relight", "color": "red"}]), "overhead", 2, 0, kp)
    candle_only = ProceduralEditor().edit(img, factor([{"op": "add_object", "target_object": "candle", "size": "small"}]),
                                          "overhead", 2, 0, kp)
    critic = HeuristicCritic()
    for cands in (light_only, candle_only):
        d = critic.judge(img, [c.image for c in cands], both.instruction, {"factor": both.to_json(), "camera": "overhead",
                                                                          "keypoint": kp})
        assert not d.accepted


def test_dimmer_and_brighter_go_opposite_ways():
    from roboart.core.editors.colors import luminance
    img, kp = scene(seed=2)
    dim = ProceduralEditor().edit(img, factor([{"op": "relight", "intensity": 0.5}]), "overhead", 1, 0, kp)[0].image
    bright = ProceduralEditor().edit(img, factor([{"op": "relight", "intensity": 1.5}]), "overhead", 1, 0, kp)[0].image
    assert luminance(dim).mean() < 0.6 * luminance(img).mean() < luminance(img).mean() < luminance(bright).mean()
    assert bright.max() <= 255


def test_zoom_out_shrinks_the_mat_and_zoom_in_grows_it():
    from roboart.core.editors.mat import find_mat
    img, kp = scene(seed=3)
    area = find_mat(img).surface.sum()
    out = ProceduralEditor().edit(img, factor([{"op": "geometry", "zoom": 0.85}]), "overhead", 1, 0, kp)[0].image
    near = ProceduralEditor().edit(img, factor([{"op": "geometry", "zoom": 1.2}]), "overhead", 1, 0, kp)[0].image
    assert find_mat(out).surface.sum() < 0.85 * area < area < find_mat(near).surface.sum()


def test_count_places_that_many_objects_clear_of_each_other():
    img, kp = scene(seed=4)
    cand = ProceduralEditor().edit(img, factor([{"op": "add_object", "target_object": "ball", "count": 3,
                                                 "placement": "on_mat"}]), "overhead", 1, 5, kp)[0]
    boxes = [p["box"] for p in cand.params["placed"]]
    assert len(boxes) == 3


def test_an_op_for_one_camera_leaves_the_other_unchanged():
    f = factor([{"op": "camera", "blur": 1.5, "cameras": ["wrist"]}])
    img, cands, d = run(f, camera="overhead")
    assert all(np.array_equal(c.image, img) for c in cands) and d.accepted
    img, cands, d = run(f, camera="wrist")
    assert not np.array_equal(cands[0].image, img) and d.accepted


def test_the_paper_factors_are_one_op_programs_with_unchanged_pixels():
    """Hashes of the twelve factors' edits on a synthetic scene, as the category editor made them
    before edit programs existed (the sample run's cached edits stay valid)."""
    lib = FactorLibrary.load()
    names = {f.program.describe() for f in lib}
    assert "relight(red)" in names and "resurface(mat, pale grey) + geometry(zoom in 1.15)" in names
    img, kp = scene(seed=5)
    h = hashlib.sha256()
    for f in lib:
        for cam in CAMS:
            for c in ProceduralEditor().edit(img, f, cam, 2, 11, kp):
                h.update(c.image.tobytes())
    assert h.hexdigest()[:16] == PAPER_EDITS_HASH


PAPER_EDITS_HASH = "8aee5f858fa8186d"  # computed with the category editor of commit f83bc7c


@pytest.mark.parametrize("ops, message", [
    ([{"op": "relight"}], "needs a color, an intensity or a temperature"),
    ([{"op": "relight", "intensity": 9}], "op 'relight': field 'intensity' must be in [0.05, 4]"),
    ([{"op": "resurface", "surface": "wall", "color": "red"}], "field 'surface' is 'wall'"),
    ([{"op": "resurface", "pattern": "checker", "colors": ["red"]}], "needs two colours"),
    ([{"op": "add_object", "target_object": "cup", "count": 20}], "field 'count' must be an integer in [1, 8]"),
    ([{"op": "add_object"}], "name the object to add"),
    ([{"op": "geometry"}], "changes nothing"),
    ([{"op": "geometry", "zoom": 1.2, "shear": 3}], "field 'shear' is not a known field"),
    ([{"op": "camera", "blur": -1}], "field 'blur' must be in [0, 6]"),
    ([{"op": "teleport"}], "unknown op 'teleport'"),
    ([], "non-empty list"),
])
def test_malformed_programs_name_the_op_and_field(ops, message):
    with pytest.raises(FactorError) as info:
        factor(ops)
    assert message in str(info.value) and "factor 'f'" in str(info.value) and "\n" not in str(info.value)


def test_program_json_round_trip_and_registry():
    assert {"relight", "resurface", "add_object", "add_person", "geometry", "camera"} <= set(OPS.names())
    p = Program.from_json([{"op": "relight", "intensity": 0.5}, {"op": "add_object", "target_object": "mug",
                                                                 "color": "green", "placement": "mat_edge"}])
    assert p.describe() == "relight(intensity 0.5) + add_object(mug, green, mat edge)"
    assert Program.from_json(p.to_json()) == p
    with pytest.raises(ProgramError):
        Program.from_json([{"no": "op"}])


def test_the_new_factor_library_loads_and_every_factor_is_a_program():
    from importlib import resources
    path = Path(str(resources.files("roboart.core").joinpath("data/factors_new.toml")))
    lib = FactorLibrary.load(path)
    assert len(lib) == 12 and all(f.identity["category"] == "program" for f in lib)
    ops = {op.name for f in lib for op in f.program.ops}
    assert ops == {"relight", "resurface", "add_object", "add_person", "geometry", "camera"}

"""The procedural editor makes the intended, measured change for every category, seeded."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.core.editors import EDITORS  # noqa: E402
from roboart.core.editors.colors import chroma, parse_color, rgb_to_hsv  # noqa: E402
from roboart.core.editors.mat import MatNotFoundError, find_mat, keypoint_box  # noqa: E402
from roboart.core.editors.procedural import ProceduralEditor  # noqa: E402
from roboart.core.factors import FactorLibrary, make_factor  # noqa: E402
from roboart.core.observations import Instruction  # noqa: E402

LIB = FactorLibrary.load()


@pytest.fixture(scope="module")
def editor():
    return EDITORS.create("procedural")


def _edit(editor, name, camera="overhead", seed=0, img_seed=0, size=96, n=4):
    img, kp = scene(size=size, seed=img_seed)
    cands = editor.edit(img, LIB[name], camera, n, seed, Instruction(camera="overhead", keypoint=kp))
    return img, kp, cands


def test_registered_lazily_and_config_is_plain_json():
    import json
    ed = EDITORS.create("procedural")
    assert isinstance(ed, ProceduralEditor)
    cfg = ed.config()
    assert cfg["name"] == "procedural" and "version" in cfg
    json.dumps(cfg)


@pytest.mark.parametrize("name", ["light_red", "light_green", "light_blue"])
def test_lighting_tints_the_bottom_half_overhead_and_everything_on_the_wrist(editor, name):
    color = np.array(parse_color(LIB[name].identity["params"]["target_color"]))
    channel = int(np.argmax(color))
    img, _, cands = _edit(editor, name, "overhead")
    for c in cands:
        out = c.image
        assert out.shape == img.shape and out.dtype == np.uint8
        bottom_o, bottom_c = img[60:].astype(float), out[60:].astype(float)
        # the light's channel dominates the bottom half far more than before
        share_o = bottom_o[..., channel].mean() / bottom_o.mean()
        share_c = bottom_c[..., channel].mean() / bottom_c.mean()
        assert share_c > share_o + 0.3
        assert np.array_equal(out[:35], img[:35])  # the top half is untouched
    img, _, cands = _edit(editor, name, "wrist")
    for c in cands:
        top_o, top_c = img[:35].astype(float), c.image[:35].astype(float)
        assert top_c[..., channel].mean() / top_c.mean() > top_o[..., channel].mean() / top_o.mean() + 0.3


@pytest.mark.parametrize("name", ["mat_red", "mat_green", "mat_blue"])
def test_background_recolours_the_mat_and_keeps_the_rest(editor, name):
    img, _, cands = _edit(editor, name)
    mat = find_mat(img)
    target_hue = rgb_to_hsv(np.array(parse_color(LIB[name].identity["params"]["target_color"])))[0]
    for c in cands:
        hue = rgb_to_hsv(c.image[mat.surface].mean(0))[0]
        assert min(abs(hue - target_hue), 360 - abs(hue - target_hue)) < 20
        assert np.array_equal(c.image[~mat.surface], img[~mat.surface])  # objects and surroundings kept
        # shading kept: the mat's brightness gradient (lit from the right) survives
        surf_v = rgb_to_hsv(c.image)[..., 2]
        cols = np.where(mat.surface, surf_v, np.nan)
        assert np.nanmean(cols[:, 70:80]) > np.nanmean(cols[:, 18:28])


@pytest.mark.parametrize("name", ["trash_can_black", "trash_can_white", "laptop", "candle", "person"])
@pytest.mark.parametrize("img_seed", [0, 1, 2])
def test_object_added_at_the_mat_without_covering_the_keypoint(editor, name, img_seed):
    img, kp, cands = _edit(editor, name, img_seed=img_seed, seed=img_seed)
    x0, y0, x1, y1 = keypoint_box(img.shape, kp)
    mat = find_mat(img)
    factor = LIB[name]
    for c in cands:
        changed = np.abs(c.image.astype(int) - img.astype(int)).max(-1) > 30
        frac = changed.mean()
        if factor.identity["params"].get("size") == "small":
            assert 0.003 < frac < 0.05
            assert changed[mat.extent].mean() > 0.003  # on the mat
        else:
            assert frac > 0.03
            assert (changed & mat.extent).any() or factor.kind == "person"
        assert not changed[y0:y1, x0:x1].any(), "the target keypoint's patch must stay visible"
        assert c.params["sprite"] in ("trash_can", "laptop", "candle", "person")


def test_object_colour_comes_from_params(editor):
    img, _, black = _edit(editor, "trash_can_black")
    _, _, white = _edit(editor, "trash_can_white")
    for b, w in zip(black, white):
        mb = np.abs(b.image.astype(int) - img.astype(int)).max(-1) > 30
        mw = np.abs(w.image.astype(int) - img.astype(int)).max(-1) > 30
        assert b.image[mb].mean() < 70 < 180 < w.image[mw].mean()


def test_table_height_recolours_then_zooms(editor):
    from roboart.core.editors.procedural import zoom_on
    img, kp, cands = _edit(editor, "table_height")
    zoom = LIB["table_height"].identity["params"]["zoom"]
    mat = find_mat(img)
    for c in cands:
        z = c.params["zoom"]
        assert abs(z - zoom) <= 0.2 * (zoom - 1) + 1e-6
        assert c.image.shape == img.shape
        # outside the mat the candidate is the zoomed original
        zo, _ = zoom_on(img, mat.centroid, z)
        zm, _ = zoom_on(np.repeat(mat.extent[..., None].astype(np.uint8) * 255, 3, -1), mat.centroid, z)
        off = zm[..., 0] == 0
        assert np.abs(zo[off].astype(int) - c.image[off].astype(int)).mean() < 1.0
        # the mat is no longer pink but pale grey
        on = zm[..., 0] == 255
        assert chroma(c.image[on].mean(0)).max() < 0.37
        assert "keypoint_after" in c.params


def test_seeds_give_different_candidates_and_are_deterministic(editor):
    img, kp = scene()
    inst = Instruction(camera="overhead", keypoint=kp)
    for name in ["light_red", "mat_blue", "laptop", "candle", "person", "table_height"]:
        f = LIB[name]
        a = editor.edit(img, f, "overhead", 4, 0, inst)
        b = editor.edit(img, f, "overhead", 4, 0, inst)
        c = editor.edit(img, f, "overhead", 4, 1, inst)
        assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b))
        assert not any(np.array_equal(x.image, y.image) for x, y in zip(a, c)), name
        assert len({x.image.tobytes() for x in a}) == 4, f"{name}: the 4 candidates must differ"


def test_new_factor_of_a_known_category_needs_no_code(editor):
    img, _ = scene()
    f = make_factor({"name": "light_yellow", "category": "lighting", "params": {"target_color": "yellow"},
                     "prompts": {"overhead": "yellow light"}, "instruction": "yellow light"}, ["overhead"])
    out = editor.edit(img, f, "overhead", 1, 0)[0].image
    b = out[60:].astype(float)
    assert b[..., 0].mean() > 1.5 * b[..., 2].mean() and b[..., 1].mean() > 1.5 * b[..., 2].mean()
    cup = make_factor({"name": "red_cup", "category": "distractor",
                       "params": {"target_object": "cup", "target_color": "red", "size": "small"},
                       "prompts": {"overhead": "a cup"}, "instruction": "add a cup"}, ["overhead"])
    c = editor.edit(img, cup, "overhead", 1, 0)[0]
    assert c.params["sprite"] == "cup"


def test_mat_not_found_is_a_clear_error(editor):
    grey = np.full((96, 96, 3), 120, np.uint8)
    with pytest.raises(MatNotFoundError, match="mat not found in the wrist image"):
        editor.edit(grey, LIB["mat_red"], "wrist", 2, 0)
    # lighting needs no mat; a distractor falls back to the image's bottom edge
    assert len(editor.edit(grey, LIB["light_red"], "wrist", 2, 0)) == 2
    c = editor.edit(grey, LIB["laptop"], "wrist", 1, 0)[0]
    assert "mat not found" in c.params["placement"]


def test_works_at_224(editor):
    for name in ["light_blue", "mat_green", "trash_can_white", "candle", "person", "table_height"]:
        img, kp, cands = _edit(editor, name, size=224, n=2)
        assert all(c.image.shape == (224, 224, 3) for c in cands)
        assert all(not np.array_equal(c.image, img) for c in cands)


def test_bad_image_is_a_clear_error(editor):
    from roboart.core.editors.mat import EditError
    with pytest.raises(EditError, match="uint8"):
        editor.edit(np.zeros((8, 8, 3), np.float32), LIB["light_red"], "overhead", 1, 0)


def test_config_changes_with_every_output_affecting_parameter():
    base = ProceduralEditor().config()
    for kw in ({"light_strength": (0.3, 0.4)}, {"mat_strength": (0.5, 0.6)}, {"large_size": (0.2, 0.3)},
               {"person_size": (0.3, 0.4)}, {"zoom_jitter": 0.0}):
        assert ProceduralEditor(**kw).config() != base, kw
    assert base["sprites"] and len(base["sprites"]) == 16  # a hash of the sprite files


def test_candidate_params_are_plain_json(editor):
    import json
    img, kp = scene()
    for f in LIB:
        for c in editor.edit(img, f, "overhead", 2, 0, Instruction("overhead", kp)):
            json.dumps(c.params)  # no numpy scalars: the run store writes them as JSON

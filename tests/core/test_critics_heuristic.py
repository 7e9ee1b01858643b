"""The heuristic critic keeps good edits, rejects bad ones, and says what it measured."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import scene  # noqa: E402

from roboart.core.critics import CRITICS, Decision  # noqa: E402
from roboart.core.editors import EDITORS  # noqa: E402
from roboart.core.editors.procedural import composite  # noqa: E402
from roboart.core.editors.sprites import render  # noqa: E402
from roboart.core.factors import FactorLibrary  # noqa: E402
from roboart.core.observations import Instruction  # noqa: E402

LIB = FactorLibrary.load()


@pytest.fixture(scope="module")
def critic():
    return CRITICS.create("heuristic")


def _judge(critic, img, cands, name, kp, camera="overhead"):
    f = LIB[name]
    return critic.judge(img, cands, f.instruction, {"factor": f, "camera": camera, "keypoint": kp})


@pytest.mark.parametrize("name", FactorLibrary.load().names)
@pytest.mark.parametrize("camera", ["overhead", "wrist"])
def test_accepts_procedural_edits_and_rejects_the_unchanged_image(critic, name, camera):
    img, kp = scene(seed=3)
    cands = EDITORS.create("procedural").edit(img, LIB[name], camera, 4, 0, Instruction(camera, kp))
    d = _judge(critic, img, [c.image for c in cands], name, kp, camera)
    assert isinstance(d, Decision) and d.accepted and d.best in range(4), d.reasoning
    assert d.source == "critic"
    assert d.reasoning.count("candidate ") >= 4
    unchanged = _judge(critic, img, [img.copy(), img.copy()], name, kp, camera)
    assert not unchanged.accepted and unchanged.best is None
    assert "rejected all 2" in unchanged.reasoning


def test_rejects_a_candidate_that_covers_the_target_and_keeps_a_good_one(critic):
    img, kp = scene(seed=0)
    good = EDITORS.create("procedural").edit(img, LIB["laptop"], "overhead", 1, 0, Instruction("overhead", kp))[0].image
    sprite = render("laptop", 30, (128, 128, 128))
    bad = composite(img, sprite, int(kp[0]) - sprite.shape[1] // 2, int(kp[1]) - sprite.shape[0] // 2)
    d = _judge(critic, img, [bad, good], "laptop", kp)
    assert d.accepted and d.best == 1
    line0 = d.reasoning.splitlines()[1]
    assert line0.startswith("candidate 0: FAIL") and "keypoint patch covered" in line0
    only_bad = _judge(critic, img, [bad], "laptop", kp)
    assert not only_bad.accepted


def test_rejects_an_edit_that_changes_the_wrong_thing(critic):
    img, kp = scene(seed=1)
    ed = EDITORS.create("procedural")
    red_mat = ed.edit(img, LIB["mat_red"], "overhead", 1, 0)[0].image
    # a red mat is not a blue mat; a red mat is not red light; red light is not a laptop
    assert not _judge(critic, img, [red_mat], "mat_blue", kp).accepted
    assert not _judge(critic, img, [red_mat], "light_red", kp).accepted
    red_light = ed.edit(img, LIB["light_red"], "overhead", 1, 0)[0].image
    assert not _judge(critic, img, [red_light], "laptop", kp).accepted
    assert not _judge(critic, img, [red_light], "table_height", kp).accepted


def test_chooses_the_stronger_lighting_edit(critic):
    img, kp = scene(seed=2)
    from roboart.core.editors.procedural import lighting
    weak, _ = lighting(img, (220, 30, 30), "overhead", 0.15, np.random.default_rng(0))
    strong, _ = lighting(img, (220, 30, 30), "overhead", 0.85, np.random.default_rng(0))
    d = _judge(critic, img, [weak, strong], "light_red", kp)
    assert d.accepted and d.best == 1


def test_no_factor_falls_back_to_the_instruction_text(critic):
    img, kp = scene()
    cand = EDITORS.create("procedural").edit(img, LIB["mat_green"], "overhead", 1, 0)[0].image
    d = critic.judge(img, [cand], "Change the color of the pink mat to green", {"camera": "overhead"})
    assert d.accepted and d.best == 0
    d = critic.judge(img, [cand], "do something", {})
    assert not d.accepted and d.source == "critic-failure" and "cannot place" in d.reasoning


def test_factor_as_json_and_size_mismatch(critic):
    img, kp = scene()
    f = LIB["light_blue"]
    d = critic.judge(img, [img[:50]], f.instruction, {"factor": f.to_json(), "camera": "wrist"})
    assert not d.accepted and "size" in d.reasoning


def test_mat_not_found_rejects_mat_edits(critic):
    grey = np.full((96, 96, 3), 120, np.uint8)
    d = critic.judge(grey, [grey], "x", {"factor": LIB["mat_red"], "camera": "wrist"})
    assert not d.accepted and "mat not found" in d.reasoning


def test_config_is_json():
    import json
    json.dumps(CRITICS.create("heuristic").config())


def test_factor_as_the_pipeline_passes_it(critic):
    img, kp = scene(seed=4)
    f = LIB["candle"]
    cands = EDITORS.create("procedural").edit(img, f, "overhead", 2, 0, Instruction("overhead", kp))
    ctx = {"factor": {"name": f.name, "category": f.identity["category"], "params": dict(f.identity["params"])}, "camera": "overhead",
           "keypoint": [kp[0], kp[1]]}
    d = critic.judge(img, [c.image for c in cands], f.instruction, ctx)
    assert d.accepted and "keypoint patch covered" in d.reasoning


def test_rejects_a_light_that_washes_out_the_scene(critic):
    img, kp = scene(seed=5)
    flat = img.copy()
    flat[48:] = (220, 30, 30)  # red, but nothing is left to see
    d = _judge(critic, img, [flat], "light_red", kp)
    assert not d.accepted and "lit-region structure" in d.reasoning and "FAIL" in d.reasoning


def test_on_sim_like_wrist_views_without_a_keypoint(critic):
    img, _ = scene(seed=6)
    cands = EDITORS.create("procedural").edit(img, LIB["person"], "wrist", 3, 2)
    d = critic.judge(img, [c.image for c in cands], LIB["person"].instruction,
                     {"factor": LIB["person"], "camera": "wrist", "keypoint": None})
    assert d.accepted and "keypoint" not in d.reasoning


def _vae_like(a, rng):
    """What a generative editor's decoder does to the whole image: upsample, blur, noise, downsample."""
    from PIL import Image, ImageFilter
    h, w = a.shape[:2]
    b = Image.fromarray(a).resize((4 * w, 4 * h), Image.BICUBIC).filter(ImageFilter.GaussianBlur(1.5))
    b = np.asarray(b.resize((w, h), Image.BICUBIC)).astype(float) + rng.normal(0, 3, a.shape)
    return np.clip(b, 0, 255).astype(np.uint8)


def test_tolerates_generative_noise_but_not_an_unchanged_image(critic):
    rng = np.random.default_rng(0)
    img, kp = scene(seed=7)
    ed = EDITORS.create("procedural")
    for f in LIB:
        noisy = [_vae_like(c.image, rng) for c in ed.edit(img, f, "overhead", 2, 0, Instruction("overhead", kp))]
        ctx = {"factor": f, "camera": "overhead", "keypoint": kp}
        assert critic.judge(img, noisy, f.instruction, ctx).accepted, f.name
        assert not critic.judge(img, [_vae_like(img, rng)], f.instruction, ctx).accepted, f.name


def test_object_size_defaults_like_the_editor(critic):
    from roboart.core.factors import make_factor
    img, kp = scene(seed=8)
    cup = make_factor({"name": "cup", "category": "distractor", "params": {"target_object": "cup"},
                       "prompts": {"overhead": "add a cup"}, "instruction": "add a cup"}, ["overhead"])
    cands = EDITORS.create("procedural").edit(img, cup, "overhead", 2, 0, Instruction("overhead", kp))
    assert cands[0].params["size"] == "small"
    d = critic.judge(img, [c.image for c in cands], cup.instruction, {"factor": cup, "camera": "overhead", "keypoint": kp})
    assert d.accepted, d.reasoning

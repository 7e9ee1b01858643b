"""The realisation file's extensions: textures, camera changes, counted distractors, on_mat, a lower
table; the new factors do what they say, and the paper's twelve render exactly as before."""
import hashlib
import math
import textwrap

import numpy as np
import pytest

from roboart.core.tomlfile import parse_toml
from roboart.sim.config import SimError
from roboart.sim.factors import (CameraEffects, RealisationError, default_realisations_path, library_from_dict,
                                 load_realisations)
from roboart.sim.placement import ON_MAT_CLEARANCE, _footprint, place_distractors, sample_layout

TWELVE = ("light_red", "light_green", "light_blue", "mat_red", "mat_green", "mat_blue", "trash_can_black",
          "trash_can_white", "laptop", "candle", "person", "table_height")
NEW = ("light_dim", "light_warm", "mat_yellow", "mat_checker", "table_stripes", "table_lower", "camera_shift",
       "camera_blur", "cups_three", "people_two", "light_red_candle", "mat_green_person")

# sha256 (first 16 hex digits) of the overhead + wrist images of the first observation and of the
# one after the step [0.02, -0.01, -0.03, 0.1, 1], 96 px, pybullet 3.2.7 (TinyRenderer), computed
# before the format extensions: the paper's twelve factors must keep rendering bit for bit.
RENDER_HASHES = {
    "nominal/0": "1d23fc552da609d0", "nominal/7": "c76cf983f2f97852",
    "light_red/0": "2c548dbf665cee5f", "light_red/7": "9ab115f40eaaa273",
    "light_green/0": "56a356033f4664c0", "light_green/7": "f7bf2418023ad85f",
    "light_blue/0": "3f527857247f1388", "light_blue/7": "278287bd01257182",
    "mat_red/0": "493fe97a5ccde094", "mat_red/7": "4efb0b825bbac44e",
    "mat_green/0": "6462d9fb4c877040", "mat_green/7": "f28c4dc66941c23c",
    "mat_blue/0": "b4cfe2157ef5e719", "mat_blue/7": "ead9d144fc3d6fcf",
    "trash_can_black/0": "95f3eadf6334fb75", "trash_can_black/7": "64b79f50b5055442",
    "trash_can_white/0": "47e443af64710200", "trash_can_white/7": "8d9a31f1209c1a42",
    "laptop/0": "6f489f1394f8f496", "laptop/7": "5a45f4ced481b5d7",
    "candle/0": "895ad4dba6af9246", "candle/7": "15d1ff74707c5fd0",
    "person/0": "788934148c4c47b4", "person/7": "909b60372f1299a2",
    "table_height/0": "f3b4429957b4ca86", "table_height/7": "83f793548958388c",
}
KEYPOINTS = {0: (52.819, 64.049), 7: (37.797, 45.332)}  # nominal (every factor but table_height)


def _lib_with(extra: str):
    """The default file plus extra [[factor]] tables."""
    text = default_realisations_path().read_text() + textwrap.dedent(extra)
    return library_from_dict(parse_toml(text, "test.toml", RealisationError), "test.toml")


# --- validation (no pybullet) ----------------------------------------------------------------------
@pytest.mark.parametrize("table,needle", [
    ('mat = { pattern = "plaid", colors = [[0, 0, 0], [1, 1, 1]], scale = 0.1 }', "mat: field 'pattern' must be one of solid, checker, stripes, noise, got 'plaid'"),
    ('mat = { pattern = "checker", scale = 0.1 }', "mat: field 'colors' is missing"),
    ('mat = { pattern = "checker", colors = [[0, 0, 0]], scale = 0.1 }', "mat: field 'colors' must be a list with length >= 2"),
    ('mat = { pattern = "stripes", colors = [[0, 0, 0], [1, 1, 1]] }', "mat: field 'scale' is missing"),
    ('mat = { color = [1, 0, 0], scale = 0.1 }', "mat: field 'scale' is only for a pattern"),
    ('table = { pattern = "noise", colors = [[0, 0, 0], [1, 1, 2]], scale = 0.1 }', "table: field 'colors[1][2]' must be a number in [0.0, 1.0], got 2"),
    ('floor = { pattern = "checker", colors = [[0, 0, 0], [1, 1, 1]], scale = 0 }', "floor: field 'scale'"),
    ('camera = { overhead = { blurr = 1.0 } }', "camera overhead: field 'blurr' is not a known field"),
    ('camera = { overhead = { blur = -1 } }', "camera overhead: field 'blur'"),
    ('camera = { wrist = { eye_offset = [0, 0.1] } }', "camera wrist: field 'eye_offset' must be a list with length >= 3"),
    ('camera = { top = { blur = 1 } }', "camera: field 'top' is not a known field"),
    ('camera = { overhead = { occlusion = 1.5 } }', "camera overhead: field 'occlusion'"),
])
def test_bad_appearance_and_camera_fields_are_named(table, needle):
    with pytest.raises(RealisationError) as e:
        _lib_with(f'\n[[factor]]\nname = "bad"\n{table}\n')
    assert "test.toml: [[factor]] 'bad' " in str(e.value) and needle in str(e.value), str(e.value)


@pytest.mark.parametrize("field,needle", [
    ("count = 0", "field 'count'"), ("count = 2.5", "field 'count' must be an integer"), ("count = 100", "field 'count'"),
    ('edges = ["left"]', "field 'edges' does not apply to region 'on_mat'"),
])
def test_bad_distractor_count_or_on_mat_field_is_named(field, needle):
    extra = f'''
        [[factor]]
        name = "bad"
        [[factor.distractor]]
        name = "cup"
        region = "on_mat"
        {field}
        parts = [{{ shape = "cylinder", size = [0.025, 0.06], color = [1, 1, 1], offset = [0, 0, 0.03] }}]
    '''
    with pytest.raises(RealisationError) as e:
        _lib_with(extra)
    assert "'bad' distractor #0" in str(e.value) and needle in str(e.value), str(e.value)


def test_the_new_factors_are_defined_as_specified():
    lib = load_realisations()
    assert set(NEW) <= set(lib.names) and set(TWELVE) <= set(lib.names)
    nominal = lib["nominal"]
    assert lib["light_dim"].light.color == (1.0, 1.0, 1.0)
    assert (lib["light_dim"].light.ambient, lib["light_dim"].light.diffuse) == pytest.approx(
        (0.45 * nominal.light.ambient, 0.45 * nominal.light.diffuse))
    assert lib["mat_checker"].mat.pattern == "checker" and lib["mat_checker"].mat.scale == 0.12  # 6 cm squares
    assert lib["table_stripes"].table.pattern == "stripes" and lib["table_stripes"].mat == nominal.mat
    assert lib["table_lower"].table_height_offset == -0.1
    shift = lib["camera_shift"]
    assert shift.camera("overhead").eye_offset == shift.camera("overhead").target_offset == (0.0, 0.1, 0.0)
    assert shift.camera("wrist") == CameraEffects()
    assert lib["camera_blur"].camera("overhead").blur == lib["camera_blur"].camera("wrist").blur == 1.2
    (cup,) = lib["cups_three"].distractors
    assert (cup.region, cup.count) == ("on_mat", 3)
    (person,) = lib["people_two"].distractors
    assert person.count == 2 and person.parts == lib["person"].distractors[0].parts


def test_combine_keeps_every_new_field():
    lib = load_realisations()
    a = lib["light_red_candle"]
    assert a.light == lib["light_red"].light and a.distractors == lib["candle"].distractors
    b = lib["mat_green_person"]
    assert b.mat == lib["mat_green"].mat and b.distractors == lib["person"].distractors
    lib = _lib_with('''
        [[factor]]
        name = "all"
        combine = ["camera_blur", "mat_checker", "table_stripes", "cups_three", "camera_shift", "table_lower"]
        camera = { wrist = { noise = 3 } }
    ''')
    c = lib["all"]
    assert c.mat == lib["mat_checker"].mat and c.table == lib["table_stripes"].table
    assert c.camera("overhead") == CameraEffects(eye_offset=(0, 0.1, 0), target_offset=(0, 0.1, 0))  # the later one
    assert c.camera("wrist") == CameraEffects(blur=1.2, noise=3.0)  # own fields on top of the combined ones
    assert c.distractors == lib["cups_three"].distractors and c.table_height_offset == -0.1


# --- placement (no pybullet) -----------------------------------------------------------------------
def test_count_places_copies_on_the_mat_clear_of_the_objects_and_each_other():
    lib = load_realisations()
    sc = lib.scene
    for seed in range(0, 400, 7):
        layout = sample_layout(lib, seed)
        cups = place_distractors(lib, lib["cups_three"], layout, seed)
        assert len(cups) == 3 and cups == place_distractors(lib, lib["cups_three"], layout, seed)
        for i, d in enumerate(cups):
            r = d.spec.radius
            assert abs(d.x - sc.mat_center[0]) <= sc.mat_size[0] / 2 - r + 1e-9
            assert abs(d.y - sc.mat_center[1]) <= sc.mat_size[1] / 2 - r + 1e-9
            for o in layout.objects:  # never at an object's (the target's) position
                assert math.hypot(d.x - o.x, d.y - o.y) >= r + o.spec.radius + ON_MAT_CLEARANCE - 1e-9
            for q in cups[:i]:
                assert math.hypot(d.x - q.x, d.y - q.y) >= r + q.spec.radius
        people = place_distractors(lib, lib["people_two"], layout, seed)
        assert len(people) == 2
        for d in people:
            assert math.hypot(d.x, d.y) >= 0.3  # clear of the robot base
        (a, b) = (_footprint(d.spec, d.x, d.y, d.yaw) for d in people)
        assert all(math.hypot(p[0] - q[0], p[1] - q[1]) >= p[2] + q[2] for p in a for q in b)  # no overlap


def test_single_distractors_keep_their_placement():
    """Copy 0 draws from the generator it always did: the old factors' distractors do not move."""
    lib = load_realisations()
    layout = sample_layout(lib, 3)
    assert place_distractors(lib, lib["light_red_candle"], layout, 3) == place_distractors(lib, lib["candle"], layout, 3)


# --- the cell --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cell():
    pytest.importorskip("pybullet")
    from roboart.sim import Cell, CellConfig

    c = Cell(CellConfig())
    yield c
    c.close()


def test_the_papers_twelve_render_as_before(cell):
    for key, expected in RENDER_HASHES.items():
        factor, seed = key.split("/")
        obs = cell.reset(factor, int(seed))
        after = cell.step([0.02, -0.01, -0.03, 0.1, 1.0])
        h = hashlib.sha256()
        for o in (obs, after):
            for cam in ("overhead", "wrist"):
                h.update(o.images[cam].tobytes())
        assert h.hexdigest()[:16] == expected, key
        if factor != "table_height":
            assert obs.instruction.keypoint == KEYPOINTS[int(seed)], key


def _top_colours(pixels, n=2):
    colours, counts = np.unique(pixels.reshape(-1, 3), axis=0, return_counts=True)
    order = np.argsort(counts)[::-1]
    return colours[order[:n]].astype(int), counts[order[:n]].sum() / counts.sum()


def test_textures_paint_a_two_colour_pattern(cell):
    cell.reset("nominal", 2)
    seg = cell.segmentation("overhead")
    nominal = cell.render("overhead")
    obs = cell.reset("mat_checker", 2)
    np.testing.assert_array_equal(cell.segmentation("overhead"), seg)  # same geometry
    mat = obs.images["overhead"][seg == cell.mat]
    (dark, light), share = _top_colours(mat)
    assert share > 0.9 and sorted([dark.mean(), light.mean()])[0] < 50 and max(dark.mean(), light.mean()) > 180
    lum = mat.mean(axis=1)
    assert 0.3 < (lum < 100).mean() < 0.7  # about half of the mat's pixels are black squares
    assert np.array_equal(obs.images["overhead"][seg == cell.table], nominal[seg == cell.table])  # the table unchanged
    # the pattern's period is `scale` on the mat: walking along the mat's y axis, the squares alternate every 6 cm
    from roboart.sim import cameras

    xs = cell.lib.scene.mat_center[0]
    ys = np.arange(-0.21, 0.211, 0.06)  # centres of the 8 squares of the column through the mat centre + 3 cm
    row = []
    for y in ys:
        u, v = cameras.project((xs + 0.03, y, cell.surface_z), cell.view_matrix("overhead"), cell._proj["overhead"], 96, 96)
        if seg[int(v), int(u)] == cell.mat:
            row.append(obs.images["overhead"][int(v), int(u)].mean() > 100)
    assert len(row) >= 5 and all(a != b for a, b in zip(row, row[1:])), row
    # the striped table top: blue and white bands on the table, the mat as before
    obs = cell.reset("table_stripes", 2)
    table = obs.images["overhead"][seg == cell.table]
    (c1, c2), share = _top_colours(table)
    assert share > 0.85
    blue, white = sorted((c1, c2), key=lambda c: c.mean())
    assert blue[2] > blue[0] + 60 and white.min() > 170
    np.testing.assert_array_equal(obs.images["overhead"][seg == cell.mat], nominal[seg == cell.mat])


def test_cups_three_builds_three_bodies_on_the_mat(cell):
    cell.reset("cups_three", 4)
    assert len(cell.distractor_bodies) == 3
    seg = cell.segmentation("overhead")
    for body in cell.distractor_bodies:
        assert (seg == body).sum() >= 10  # each cup is seen
    for o in cell.layout.objects:
        assert (seg == o.body).sum() > 0


def test_camera_offset_moves_the_image_and_the_keypoint(cell):
    nom = cell.reset("nominal", 5)
    seg_n = cell.segmentation("overhead")
    moved = cell.reset("camera_shift", 5)
    seg_m = cell.segmentation("overhead")
    du = moved.instruction.keypoint[0] - nom.instruction.keypoint[0]
    assert du < -3  # the camera moved to its right (+y): the scene moves to the image's left
    u, v = moved.instruction.keypoint
    assert seg_m[int(v), int(u)] == cell.layout.target_object.body  # projected with the moved camera
    mat_n, mat_m = np.argwhere(seg_n == cell.mat).mean(axis=0), np.argwhere(seg_m == cell.mat).mean(axis=0)
    assert mat_m[1] < mat_n[1] - 3 and abs(mat_m[0] - mat_n[0]) < 2
    np.testing.assert_array_equal(moved.images["wrist"], nom.images["wrist"])  # the wrist camera did not move


def _sharpness(img):
    g = img.astype(np.float64).mean(axis=2)
    return float((np.diff(g, axis=0) ** 2).mean() + (np.diff(g, axis=1) ** 2).mean())


def test_blur_lowers_sharpness(cell):
    nom = cell.reset("nominal", 6)
    blur = cell.reset("camera_blur", 6)
    for cam in ("overhead", "wrist"):
        assert _sharpness(blur.images[cam]) < 0.5 * _sharpness(nom.images[cam]), cam
        assert abs(blur.images[cam].mean() - nom.images[cam].mean()) < 2  # defocus keeps the brightness
    assert blur.instruction.keypoint == nom.instruction.keypoint


def test_noise_exposure_and_occlusion_are_deterministic_per_seed():
    pytest.importorskip("pybullet")
    from roboart.sim import Cell, CellConfig

    lib = _lib_with('''
        [[factor]]
        name = "noisy"
        camera = { overhead = { noise = 8 }, wrist = { exposure = 1.5 } }
        [[factor]]
        name = "smudge"
        camera = { overhead = { occlusion = 0.25 } }
    ''')
    with Cell(CellConfig(), lib) as c:
        nom = c.reset("nominal", 1)
        a = c.reset("noisy", 1)
        a1 = c.step([0, 0, 0, 0, 1])
        b = c.reset("noisy", 1)
        b1 = c.step([0, 0, 0, 0, 1])
        other = c.reset("noisy", 2)
        np.testing.assert_array_equal(a.images["overhead"], b.images["overhead"])  # same seed, same step
        np.testing.assert_array_equal(a1.images["overhead"], b1.images["overhead"])
        diff = a.images["overhead"].astype(float) - nom.images["overhead"]
        assert 6 < diff.std() < 10 and abs(diff.mean()) < 1.5
        assert not np.array_equal(a.images["overhead"], a1.images["overhead"])  # fresh noise each step
        c.reset("nominal", 2)
        assert not np.array_equal(other.images["overhead"].astype(int) - c.render("overhead"), diff.astype(int))
        assert a.images["wrist"].mean() > 1.3 * nom.images["wrist"].mean()  # exposure gain (clipped at 255)
        s = c.reset("smudge", 1)
        dark = np.all(s.images["overhead"] < 30, axis=2) & ~np.all(nom.images["overhead"] < 30, axis=2)
        assert 0.2 < dark.mean() < 0.3  # about a quarter of the image under the smudge
        corners = [dark[:10, :10].mean(), dark[:10, -10:].mean(), dark[-10:, :10].mean(), dark[-10:, -10:].mean()]
        assert max(corners) == 1.0 and sorted(corners)[-2] < 0.5  # from one corner
        np.testing.assert_array_equal(c.reset("smudge", 1).images["overhead"], s.images["overhead"])
        np.testing.assert_array_equal(s.images["wrist"], nom.images["wrist"])


def test_combined_light_and_distractor_render_both(cell):
    cell.reset("candle", 3)
    candle = cell.distractors[0]
    nom = cell.reset("nominal", 3)
    red = cell.reset("light_red", 3)
    both = cell.reset("light_red_candle", 3)
    assert [(d.x, d.y) for d in cell.distractors] == [(candle.x, candle.y)]
    seg = cell.segmentation("overhead")
    mat = seg == cell.mat
    chroma = both.images["overhead"][mat].mean(axis=0)
    assert chroma[0] > chroma[1] + 40  # the red light
    assert (seg == cell.distractor_bodies[0]).sum() > 20  # and the candle
    np.testing.assert_array_equal(both.images["overhead"][mat], red.images["overhead"][mat])
    assert not np.array_equal(both.images["overhead"], red.images["overhead"])
    assert not np.array_equal(nom.images["overhead"], red.images["overhead"])


def test_the_demonstrator_reaches_a_lower_table(cell):
    from roboart.sim.demonstrator import ScriptedController
    from roboart.sim.rollout import _run

    for seed in range(3):
        res = _run(cell, ScriptedController(), "table_lower", seed, False, False)
        assert res.success, seed
        assert cell.surface_z == pytest.approx(-0.1 + 0.002)
    cell.reset("table_lower", 0, render=False)
    for _ in range(12):  # the TCP may go down to 1.5 cm above the lowered mat, not below
        cell.step([0, 0, -0.04, 0, 1], render=False)
    assert cell.pose[2] == pytest.approx(cell.surface_z + 0.015)


def test_an_impossible_count_fails_with_one_line():
    lib = _lib_with('''
        [[factor]]
        name = "crowd"
        [[factor.distractor]]
        name = "box"
        region = "on_mat"
        count = 20
        parts = [{ shape = "box", size = [0.05, 0.05, 0.05], color = [1, 1, 1], offset = [0, 0, 0.05] }]
    ''')
    with pytest.raises(SimError, match="'crowd': impossible placement: distractor 'box'"):
        place_distractors(lib, lib["crowd"], sample_layout(lib, 0), 0)

"""The cell renders deterministic scenes, and every factor changes them the way it should (on pixels)."""
import numpy as np
import pytest

pytest.importorskip("pybullet")

from roboart.sim import Cell, CellConfig, load_realisations
from roboart.sim.factors import NOMINAL

SEEDS = (0, 1, 2)
CHANNEL = {"red": 0, "green": 1, "blue": 2}


@pytest.fixture(scope="module")
def cell():
    """One cell (pybullet DIRECT, 96x96) per test module."""
    from roboart.sim import Cell, CellConfig

    c = Cell(CellConfig())
    yield c
    c.close()


def _scene(cell, factor, seed):
    obs = cell.reset(factor, seed)
    return obs, cell.segmentation("overhead")


def _chroma(pixels):
    m = pixels.astype(np.float64).mean(axis=0)
    return m / m.sum()


def test_same_seed_same_images_and_outcome(cell):
    from roboart.sim.rollout import _run
    from roboart.sim.demonstrator import ScriptedController

    other = Cell(CellConfig())
    try:
        a = _run(cell, ScriptedController(), "laptop", 5, True, True)
        _run(cell, ScriptedController(), "nominal", 9, False, False)  # history must not matter
        b = _run(other, ScriptedController(), "laptop", 5, True, True)
        c = _run(cell, ScriptedController(), "laptop", 5, True, True)
    finally:
        other.close()
    for r in (b, c):
        assert r.success == a.success and r.steps == a.steps
        for key in ("overhead", "wrist", "proprio", "action", "waypoint", "mode"):
            np.testing.assert_array_equal(r.trajectory[key], a.trajectory[key])
        assert r.first_observation.instruction.keypoint == a.first_observation.instruction.keypoint
    # and different seeds give different scenes
    d = _run(cell, ScriptedController(), "laptop", 6, True, False)
    assert not np.array_equal(d.first_observation.images["overhead"], a.first_observation.images["overhead"])


def test_observation_format(cell):
    obs = cell.reset(NOMINAL, 3)
    assert obs.episode_id == "nominal-s000003" and obs.timestep == 0
    for cam in ("overhead", "wrist"):
        assert obs.images[cam].shape == (96, 96, 3) and obs.images[cam].dtype == np.uint8
    assert obs.proprio.dtype == np.float32 and obs.proprio.shape == (5,)
    np.testing.assert_allclose(obs.proprio[:4], CellConfig().start_pose, atol=1e-3)
    assert obs.proprio[4] == 1.0
    assert obs.instruction.camera == "overhead"
    u, v = obs.instruction.keypoint
    seg = cell.segmentation("overhead")
    assert seg[int(v), int(u)] == cell.layout.target_object.body  # the keypoint lies on the target
    assert obs.metadata["factor"] == "nominal" and obs.metadata["seed"] == 3
    assert obs.metadata["target"] == cell.layout.target_object.spec.name
    obs = cell.step([0.02, -0.01, -0.03, 0.1, 1.0])
    np.testing.assert_allclose(obs.proprio[:4], np.add(CellConfig().start_pose, [0.02, -0.01, -0.03, 0.1]), atol=1e-3)


def test_matched_seeds_same_objects_under_every_factor(cell):
    lib = load_realisations()
    ref = None
    for f in lib.names:
        cell.reset(f, 4, render=False)
        layout = [(o.spec.name, round(o.x, 6), round(o.y, 6)) for o in cell.layout.objects]
        ref = ref or (layout, cell.layout.target)
        assert (layout, cell.layout.target) == ref, f


@pytest.mark.parametrize("color", ["red", "green", "blue"])
def test_coloured_light_raises_its_channel_on_the_mat(cell, color):
    c = CHANNEL[color]
    for seed in SEEDS[:2]:
        nom, seg_n = _scene(cell, NOMINAL, seed)
        lit, seg_l = _scene(cell, f"light_{color}", seed)
        mat = (seg_n == cell.mat) & (seg_l == cell.mat)
        assert mat.sum() > 500
        before, after = _chroma(nom.images["overhead"][mat]), _chroma(lit.images["overhead"][mat])
        assert after[c] > before[c] + 0.1, (before, after)
        # the wrist camera sees the coloured light too
        wrist_before, wrist_after = _chroma(nom.images["wrist"].reshape(-1, 3)), _chroma(lit.images["wrist"].reshape(-1, 3))
        assert wrist_after[c] > wrist_before[c] + 0.05


@pytest.mark.parametrize("color", ["red", "green", "blue"])
def test_mat_colour_changes_the_mat_and_leaves_the_objects(cell, color):
    c = CHANNEL[color]
    for seed in SEEDS[:2]:
        nom, seg_n = _scene(cell, NOMINAL, seed)
        alt, seg_a = _scene(cell, f"mat_{color}", seed)
        np.testing.assert_array_equal(seg_n, seg_a)  # same geometry
        mat = seg_n == cell.mat
        after = _chroma(alt.images["overhead"][mat])
        assert np.argmax(after) == c and after[c] > 0.5  # the mat's hue is now that colour
        assert np.abs(after - _chroma(nom.images["overhead"][mat])).max() > 0.2
        objects = np.isin(seg_n, [o.body for o in cell.layout.objects])
        assert objects.sum() > 50
        np.testing.assert_array_equal(alt.images["overhead"][objects], nom.images["overhead"][objects])


def _mat_box(seg, mat_id):
    rows, cols = np.nonzero(seg == mat_id)
    return rows.min(), rows.max(), cols.min(), cols.max()


@pytest.mark.parametrize("factor,check", [
    ("trash_can_black", lambda m: m.max() < 60),
    ("trash_can_white", lambda m: m.min() > 140 and np.ptp(m) < 10),
    ("laptop", lambda m: m[2] > m[0] + 20 and m.max() < 160),  # dark case, blue screen
    ("candle", lambda m: m.min() > 120 and m[0] > m[2] + 30),  # cream wax
])
def test_distractor_adds_its_colour_near_the_mat_edge(cell, factor, check):
    for seed in SEEDS:
        nom, seg_n = _scene(cell, NOMINAL, seed)
        alt, seg_a = _scene(cell, factor, seed)
        changed = np.any(nom.images["overhead"] != alt.images["overhead"], axis=2)
        assert changed.sum() >= 40, f"seed {seed}: only {changed.sum()} pixels changed"
        mean = alt.images["overhead"][changed].astype(np.float64).mean(axis=0)
        assert check(mean), f"seed {seed}: changed pixels have mean colour {mean}"
        # near the mat edge: within a margin of the mat's bounding box, but not deep inside it
        r0, r1, c0, c1 = _mat_box(seg_n, cell.mat)
        rows, cols = np.nonzero(changed)
        m = 25
        near = (rows >= r0 - m) & (rows <= r1 + m) & (cols >= c0 - m) & (cols <= c1 + m)
        assert near.mean() > 0.9
        edge_dist = np.minimum.reduce([np.abs(rows - r0), np.abs(rows - r1), np.abs(cols - c0), np.abs(cols - c1)])
        assert np.median(edge_dist) < 15
        # every object stays visible (distractors occlude only partially)
        for o in cell.layout.objects:
            assert (seg_a == o.body).sum() >= 0.3 * (seg_n == o.body).sum()


def test_person_appears_beside_the_table(cell):
    for seed in SEEDS:
        nom, seg_n = _scene(cell, NOMINAL, seed)
        alt, _ = _scene(cell, "person", seed)
        changed = np.any(nom.images["overhead"] != alt.images["overhead"], axis=2)
        assert changed.sum() > 300
        table = seg_n == cell.table
        rows, cols = np.nonzero(changed)
        # mostly off the mat and beside (behind) the table: above the mat in the image
        r0, _, _, _ = _mat_box(seg_n, cell.mat)
        assert (rows < r0).mean() > 0.8
        assert (~table[changed]).mean() > 0.5  # largely where the table is not
        mean = alt.images["overhead"][changed].astype(np.float64).mean(axis=0)
        assert mean[0] > mean[2] + 30  # shirt and skin


def test_table_height_moves_objects_in_the_overhead_view(cell):
    for seed in SEEDS:
        nom, seg_n = _scene(cell, NOMINAL, seed)
        kp_n = np.array(nom.instruction.keypoint)
        cent_n = [np.argwhere(seg_n == o.body).mean(axis=0) for o in cell.layout.objects]
        alt, seg_a = _scene(cell, "table_height", seed)
        kp_a = np.array(alt.instruction.keypoint)
        cent_a = [np.argwhere(seg_a == o.body).mean(axis=0) for o in cell.layout.objects]
        assert np.linalg.norm(kp_a - kp_n) > 2.0
        shifts = [np.linalg.norm(a - b) for a, b in zip(cent_a, cent_n)]
        assert min(shifts) > 1.5, shifts
        assert (seg_a == cell.mat).sum() > (seg_n == cell.mat).sum()  # nearer the camera: larger

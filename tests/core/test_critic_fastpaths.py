"""The editor's and critic's fast paths make the same pixels and verdicts as the plain code they replace.

The sample's predictions must stay byte-identical (benchmarks/check_sample_predictions.py), so every
shortcut on the edit and critique hot path is checked here against the computation it stands for:
scipy's morphology, ``mae`` over a boolean mask, one 4-band resize for two images. And a digest of
the procedural editor's candidates and the heuristic critic's verdicts on sample observations, for
every factor of the paper's twelve on both cameras, pins their output to that of the code before
the fast paths (a0ca81b).
"""
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from roboart.core.critics.heuristic import HeuristicCritic
from roboart.core.editors.procedural import ProceduralEditor
from roboart.core.factors import FactorLibrary, make_factor
from roboart.core.observations import ObservationSet
from roboart.core.png import encode_png
from roboart.core.programs.geometry import _Kept, _zoom_bands, affine, zoom_on
from roboart.core.masks import dilate, erode, opening
from roboart.core.programs.relight import mae

ROOT = Path(__file__).resolve().parents[2]
# sha256 of the candidates and verdicts below, made with a0ca81b's editor and critic
DIGEST = "9e85af32b5c3e3e195066100c8db7feb7499e48eabb118afa91309e558fcfdbb"
EXTRA = {  # the geometry op's other searches: a shift, a zoom out, a zoom under a light change
    "shift": [{"op": "geometry", "shift": [0.06, -0.03]}],
    "zoom_out": [{"op": "geometry", "zoom": 0.9}],
    "dim_and_zoom": [{"op": "relight", "intensity": 0.6}, {"op": "geometry", "zoom": 1.1}],
}


@pytest.mark.parametrize("shape", [(96, 96), (7, 5), (2, 9), (1, 1), (3, 3)])
@pytest.mark.parametrize("density", [0.02, 0.5, 0.97])
def test_dilate_erode_and_opening_are_scipys(shape, density):
    rng = np.random.default_rng([*shape, int(100 * density)])
    for _ in range(20):
        m = rng.random(shape) < density
        for n in (1, 2, 3):
            assert np.array_equal(dilate(m, n), ndimage.binary_dilation(m, iterations=n))
        assert np.array_equal(erode(m), ndimage.binary_erosion(m, iterations=1))
        assert np.array_equal(erode(m, border=True), ndimage.binary_erosion(m, iterations=1, border_value=1))
        assert np.array_equal(opening(m), ndimage.binary_opening(m, iterations=1))


def test_kept_mae_is_mae_over_the_mask():
    rng = np.random.default_rng(0)
    for size, density in [((96, 96), 0.7), ((96, 96), 0.0), ((96, 96), 1.0), ((31, 17), 0.3), ((400, 400), 0.9)]:
        for _ in range(30):
            a = rng.integers(0, 256, size + (3,), dtype=np.uint8)
            b = np.clip(a.astype(int) + rng.integers(-40, 41, a.shape), 0, 255).astype(np.uint8)
            if rng.random() < 0.3:
                b = rng.integers(0, 256, size + (3,), dtype=np.uint8)
            keep = rng.random(size) < density
            assert _Kept(keep).mae(a, b) == mae(a[keep], b[keep])  # the same float, bit for bit


def test_one_four_band_resize_is_two_zooms():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
    pink = (rng.random((96, 96)) < 0.4).astype(np.uint8)[..., None] * 255
    four = np.concatenate([img, pink], -1)
    for _ in range(200):
        c, z = (rng.uniform(0, 96), rng.uniform(0, 96)), float(rng.uniform(1.0, 2.0))
        out = _zoom_bands(four, c, z)
        assert np.array_equal(out[..., :3], zoom_on(img, c, z)[0])
        assert np.array_equal(out[..., 3], zoom_on(np.repeat(pink, 3, -1), c, z)[0][..., 0])
    for _ in range(10):  # the affine path moves a 1-band mask as the 3 bands' first
        c, z, t, r = (rng.uniform(30, 60), rng.uniform(30, 60)), rng.uniform(0.7, 1.3), tuple(rng.uniform(-9, 9, 2)), rng.uniform(-20, 20)
        assert np.array_equal(affine(pink, c, z, t, r)[..., 0], affine(np.repeat(pink, 3, -1), c, z, t, r)[..., 0])


def digest(n_obs: int = 3) -> str:
    """sha256 over (factor, camera, observation): each candidate's PNG and params, the verdict."""
    obs = ObservationSet(ROOT / "sample_data" / "observations" / "val")
    editor, critic = ProceduralEditor(), HeuristicCritic()
    h = hashlib.sha256()
    extra = [make_factor({"name": name, "ops": ops}, ["overhead", "wrist"]) for name, ops in EXTRA.items()]
    for factor in [*FactorLibrary.load(), *extra]:
        for cam in ("overhead", "wrist"):
            for i in range(n_obs if factor.name not in EXTRA else 1):
                o = obs[i * 7]
                cands = editor.edit(o.images[cam], factor, cam, 4, 1000 + i, o.instruction)
                kp = o.instruction.keypoint if o.instruction is not None and o.instruction.camera == cam else None
                d = critic.judge(o.images[cam], [c.image for c in cands], factor.instruction,
                                 {"factor": factor.to_json(), "camera": cam, "keypoint": kp})
                for c in cands:
                    h.update(encode_png(c.image))
                    h.update(json.dumps(c.params, sort_keys=True, default=str).encode())
                h.update(json.dumps([d.accepted, d.best, d.reasoning, d.checks], sort_keys=True).encode())
    return h.hexdigest()


def test_sample_edits_and_verdicts_are_unchanged():
    assert digest() == DIGEST


def test_find_mat_remembers_by_content_and_shares_read_only_masks():
    from roboart.core.editors.mat import MatNotFoundError, _find_mat, find_mat
    img = ObservationSet(ROOT / "sample_data" / "observations" / "val")[0].images["overhead"].copy()
    first = find_mat(img, "overhead")
    assert find_mat(img.copy(), "overhead") is first  # the same content: the same mat
    for a, b in [(first.surface, _find_mat(img, "overhead").surface), (first.objects, _find_mat(img, "overhead").objects)]:
        assert np.array_equal(a, b)
        with pytest.raises(ValueError):
            a[0, 0] = True  # shared: read-only
    img[:, :] = (90, 90, 90)  # changed in place: looked for anew
    with pytest.raises(MatNotFoundError):
        find_mat(img, "overhead")
    with pytest.raises(MatNotFoundError):
        find_mat(img, "overhead")

"""The embedding map's PCA (scikit-learn) against the points the hand-written PCA gave before it.

``data/embedding_map_reference.npz`` holds the map's points for the cases below, computed with the
earlier hand-written PCA (eigenvectors of the smaller Gram matrix). The components agree up to
sign, so each axis is compared after flipping it to the reference's sign.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from roboart.dashboard.embedding_map import EmbeddingMap
from roboart.dashboard.state import FactorData, PolicyData

REFERENCE = Path(__file__).parent / "data" / "embedding_map_reference.npz"

# name: (|S_nom|, D, edited per factor, seed); the branches of the map's fit
CASES = {
    "dim_below_n": (50, 8, 30, 0),  # D < N
    "dim_above_n": (30, 64, 20, 1),  # D > N
    "nominal_subsampled": (600, 16, 10, 2),  # more than max_nominal=500 nominal rows
    "coordinates_subsampled": (20, EmbeddingMap.MAX_DIM + 100, 5, 3),  # D above MAX_DIM
    "two_dims": (12, 2, 6, 4),  # fewer than 3 axes: the third is zero
    "too_few_nominal": (3, 6, 4, 5),  # < 4 nominal rows: the first three coordinates
}


def make_case(name: str) -> PolicyData:
    n_nom, d, n, seed = CASES[name]
    rng = np.random.default_rng(seed)
    center = rng.normal(size=d)
    scales = np.linspace(2.0, 0.5, d)  # distinct variances: well-separated principal axes
    nom = (center + scales * rng.normal(size=(n_nom, d))).astype(np.float32)
    factors = {}
    for i, shift in enumerate((0.2, 1.0)):
        emb = (center + shift + scales * rng.normal(size=(n, d))).astype(np.float32)
        factors[f"f{i}"] = FactorData(f"f{i}", [f"o{j}" for j in range(n)], rng.uniform(0, 1, n), emb)
    return PolicyData("p", [f"nom{j}" for j in range(n_nom)], nom, rng.uniform(0, 1, 10), factors)


@pytest.mark.parametrize("name", list(CASES))
def test_embedding_map_matches_the_hand_written_pca_up_to_sign(name):
    ref = np.load(REFERENCE)
    emap = EmbeddingMap(make_case(name)).fit()
    want = ref[name]
    assert emap.points.shape == want.shape and emap.points.dtype == np.float32
    got = emap.points.astype(np.float64)
    for axis in range(3):
        sign = np.sign(got[:, axis] @ want[:, axis]) or 1.0
        np.testing.assert_allclose(sign * got[:, axis], want[:, axis], atol=1e-5, rtol=0,
                                   err_msg=f"{name}: axis {axis}")
    labels = [tuple(x) for x in ref[f"{name}_labels"].tolist()]
    assert emap.labels == labels

"""The embedding space of one policy: the 3-D map, click picking, colours and S_nom neighbours.

- :class:`EmbeddingMap` — scikit-learn's ``PCA`` fit on S_nom (cosine geometry: rows normalized)
  and applied to nominal and edited embeddings; very wide embeddings (the diffusion policy's
  flattened tokens) are mapped through a seeded subset of coordinates.
- :func:`nearest_on_ray` — the point a click ray hits; :func:`factor_color` and the palette.
- :func:`neighbours` — the k nearest S_nom observations of one embedding (the core's kNN scorer).
"""
from __future__ import annotations

import json
from typing import Any, Iterable, Sequence

import numpy as np

from .policydata import NOMINAL, PolicyData


def nearest_on_ray(points: np.ndarray, origin: Sequence[float], direction: Sequence[float],
                   max_distance: float) -> int | None:
    """Index of the point closest to a click ray (within ``max_distance``, in front of the camera)."""
    if len(points) == 0:
        return None
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / (np.linalg.norm(d) or 1.0)
    rel = np.asarray(points, dtype=np.float64) - o  # (M, 3)
    t = rel @ d  # (M,) distance along the ray
    perp = np.linalg.norm(rel - t[:, None] * d, axis=1)  # (M,) distance from the ray
    perp[t <= 0] = np.inf
    i = int(np.argmin(perp))
    return i if perp[i] <= max_distance else None


# One colour per factor (tab20-like), nominal grey, anomaly flags red/green. A factor whose name
# says a colour (light_red, mat_blue, mat_green) is drawn in that colour; the others take the
# palette's colours in order.
PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                    [140, 86, 75], [227, 119, 194], [188, 189, 34], [23, 190, 207], [174, 199, 232],
                    [255, 187, 120], [152, 223, 138], [255, 152, 150], [197, 176, 213]], dtype=np.uint8)
NAMED_COLORS = {"red": (214, 39, 40), "blue": (31, 119, 180), "green": (44, 160, 44), "purple": (148, 103, 189),
                "violet": (148, 103, 189), "orange": (255, 127, 14), "yellow": (230, 190, 20),
                "brown": (140, 86, 75), "pink": (227, 119, 194), "grey": (110, 110, 110), "gray": (110, 110, 110),
                "black": (30, 30, 30), "white": (200, 200, 200), "cyan": (23, 190, 207), "teal": (23, 150, 150)}
NOMINAL_COLOR = np.array([150, 150, 150], dtype=np.uint8)
FLAG_COLOR = np.array([230, 30, 30], dtype=np.uint8)
OK_COLOR = np.array([40, 170, 60], dtype=np.uint8)


def named_color(name: str) -> np.ndarray | None:
    """The colour a factor's name says (its last colour word: "light_red", "mat_dark_blue"), or None."""
    words = [w for w in name.lower().replace("-", "_").split("_") if w in NAMED_COLORS]
    return np.array(NAMED_COLORS[words[-1]], dtype=np.uint8) if words else None


def factor_color(factors: Sequence[str], name: str) -> np.ndarray:
    if name == NOMINAL:
        return NOMINAL_COLOR
    named = named_color(name)
    if named is not None:
        return named
    others = [f for f in factors if named_color(f) is None]
    i = others.index(name) if name in others else len(others)
    return PALETTE[i % len(PALETTE)]


def _principal_axes(nom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean (D,), axes (3, D)) of S_nom's rows: the top three principal axes (zero rows pad a
    D below 3); fewer than four rows give the first three coordinates."""
    dim = nom.shape[1]
    if len(nom) < 4:
        return nom.mean(0), np.eye(3, dim, dtype=nom.dtype)
    from sklearn.decomposition import PCA  # here: importing sklearn costs the page's first paint

    # exact LAPACK SVD (not "auto", which picks the randomized solver above 500 x 500); float64 as
    # the map always did, so that the axes do not depend on the embeddings' precision
    pca = PCA(n_components=min(3, dim), svd_solver="full").fit(nom.astype(np.float64))
    axes = pca.components_.astype(nom.dtype)
    if len(axes) < 3:
        axes = np.vstack([axes, np.zeros((3 - len(axes), dim), nom.dtype)])
    return pca.mean_.astype(nom.dtype), axes


class EmbeddingMap:
    """3-D PCA of nominal and edited embeddings of one policy (fit on S_nom, applied to all)."""

    MAX_DIM = 8192  # above this, PCA runs on a seeded subset of coordinates (memory stays small)

    def __init__(self, data: PolicyData, max_nominal: int = 500, seed: int = 0) -> None:
        self.data, self.max_nominal, self.seed = data, max_nominal, seed
        self.points: np.ndarray = np.zeros((0, 3), np.float32)  # (M, 3) in a unit-ish box
        self.labels: list[tuple[str, str]] = []  # (factor or "nominal", obs_id) per point

    def fit(self) -> "EmbeddingMap":
        d = self.data
        rng = np.random.default_rng(self.seed)
        nom_rows = np.arange(len(d.nominal_ids))
        if len(nom_rows) > self.max_nominal:
            nom_rows = np.sort(rng.choice(nom_rows, self.max_nominal, replace=False))
        dim = int(np.shape(d.nominal_embeddings)[1])
        cols = None  # e.g. the diffusion policy's flattened tokens: D in the 100k
        if dim > self.MAX_DIM:
            cols = np.sort(rng.choice(dim, self.MAX_DIM, replace=False))

        def take(E: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
            E = E if rows is None else E[rows]
            return np.asarray(E if cols is None else E[:, cols], np.float32)

        blocks = [take(d.nominal_embeddings, nom_rows)]
        labels = [(NOMINAL, d.nominal_ids[i]) for i in nom_rows]
        for name, f in d.factors.items():
            if f.embeddings is not None and len(f.obs_ids):
                blocks.append(take(f.embeddings))
                labels += [(name, o) for o in f.obs_ids]
        X = np.concatenate(blocks).reshape(sum(len(b) for b in blocks), -1)  # (M, D)
        X = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)  # cosine geometry
        mean, axes = _principal_axes(X[: len(nom_rows)])
        P = (X - mean) @ axes.T  # (M, 3); PCA.transform, in the embeddings' float32
        scale = np.percentile(np.abs(P), 99) if len(P) else 1.0
        self.points = (P / (scale or 1.0)).astype(np.float32)
        self.labels = labels
        return self

    def colors(self, flags: dict[str, np.ndarray] | None = None, mode: str = "factor") -> np.ndarray:
        """(M, 3) uint8: by factor (nominal grey), or by anomaly flag (red flagged, green kept)."""
        factors = list(self.data.factors)
        out = np.empty((len(self.labels), 3), np.uint8)
        row_of = {name: {o: i for i, o in enumerate(f.obs_ids)} for name, f in self.data.factors.items()}
        for i, (name, obs) in enumerate(self.labels):
            if name == NOMINAL:
                out[i] = NOMINAL_COLOR
            elif mode == "flag":
                flagged = bool(flags[name][row_of[name][obs]]) if flags and name in flags else False
                out[i] = FLAG_COLOR if flagged else OK_COLOR
            else:
                out[i] = factor_color(factors, name)
        return out

    def pick(self, origin: Sequence[float], direction: Sequence[float], max_distance: float = 0.08,
             visible: Iterable[str] | None = None) -> tuple[str, str] | None:
        """(factor, obs_id) of the point a click ray hits, or None."""
        idx = np.arange(len(self.labels))
        if visible is not None:
            keep = set(visible)
            idx = np.array([i for i, (f, _) in enumerate(self.labels) if f in keep], dtype=int)
        if len(idx) == 0:
            return None
        j = nearest_on_ray(self.points[idx], origin, direction, max_distance)
        return None if j is None else self.labels[int(idx[j])]


def run_detector(data: PolicyData) -> Any:
    """The run's scorer fitted on this policy's S_nom: the ``Detector`` of the run's settings (score,
    k, |S_nom| subsample, seed and kNN search, ``index`` included), fitted once per policy."""
    from roboart.core.settings import PolicySettings

    st = data.settings or PolicySettings(data.name, data.score_name, data.k, data.n_nom, data.r_nom, data.threshold,
                                         data.seed)
    cache = data.__dict__.setdefault("_detectors", {})
    key = json.dumps(st.to_json(), sort_keys=True, default=str)
    if key not in cache:  # fitting reads all of S_nom once (row norms, an index): keep it per policy
        cache[key] = st.detector().fit(data.nominal_embeddings)
    return cache[key]


def score_of(data: PolicyData, query: np.ndarray) -> float:
    """The anomaly score of one embedding by the run's fitted scorer (as the pipeline scores)."""
    return float(run_detector(data).score_samples(np.asarray(query, np.float32).reshape(1, -1))[0])


def neighbours(data: PolicyData, query: np.ndarray, k: int | None = None) -> tuple[np.ndarray, list[str]]:
    """The k nearest S_nom observations of one embedding by the run's fitted kNN scorer (its search,
    exact or approximate): (distances (k,), nominal ids). A score without neighbours (Mahalanobis,
    a plugin's) lists them by cosine distance, exactly."""
    from roboart.core.scoring import KNNScorer

    n_used = min(data.n_nom or len(data.nominal_ids), len(data.nominal_ids))
    k = min(k or data.k, n_used)
    scorer = run_detector(data).scorer_
    if not hasattr(scorer, "kneighbors"):
        cache = data.__dict__.setdefault("_detectors", {})
        if "cosine lookup" not in cache:
            cache["cosine lookup"] = KNNScorer(k=1, n_nom=data.n_nom, seed=data.seed, index="exact").fit(
                data.nominal_embeddings)
        scorer = cache["cosine lookup"]
    dist, idx = scorer.kneighbors(np.asarray(query, np.float32).reshape(1, -1), k)
    dist, idx = np.asarray(dist).reshape(-1), np.asarray(idx).reshape(-1)
    return dist, [data.nominal_ids[int(i)] for i in idx]

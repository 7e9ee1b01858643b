"""Where things stand in an episode: the nominal layout from the seed, the distractors from the factor.

Pure sampling, no pybullet: ``sample_layout(lib, seed)`` draws the objects, their poses and the
target from the seed alone (rejection sampling on the mat), so the layout is the same under every
factor (a matched-seed control); ``place_distractors(lib, realisation, layout, seed)`` then poses
the factor's distractors clear of those objects. An impossible placement is a SimError naming the
seed (and the factor). ``sim/scene.py`` builds the PyBullet cell from the result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import SimError
from .realisation import DistractorSpec, ObjectSpec, Realisation, RealisationLibrary

MAT_THICKNESS = 0.002
ROBOT_CLEARANCE = 0.3  # bodies beside the table stand at least this far from the robot base axis
OBJECT_CLEARANCE = 0.015  # gap between a distractor's and an object's bounding circles (mat_edge)
ON_MAT_CLEARANCE = 0.03  # the same for a distractor standing on the mat among the objects


@dataclass
class PlacedObject:
    spec: ObjectSpec
    x: float
    y: float
    yaw: float
    body: int = -1
    rest_z: float = 0.0  # base z after settling


@dataclass
class Layout:
    """The nominal, factor-independent part of an episode: which objects, where, which target."""

    objects: list[PlacedObject]
    target: int

    @property
    def target_object(self) -> PlacedObject:
        return self.objects[self.target]


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def sample_layout(lib: RealisationLibrary, seed: int) -> Layout:
    """Objects, poses and target from the seed alone (rejection sampling on the mat)."""
    rng = np.random.default_rng([int(seed), 0])
    sc = lib.scene
    n = int(rng.integers(sc.objects[0], sc.objects[1] + 1))
    chosen = rng.choice(len(lib.objects), size=n, replace=False)
    placed: list[PlacedObject] = []
    for idx in chosen:
        spec = lib.objects[int(idx)]
        hx = sc.mat_size[0] / 2 - max(sc.object_margin, spec.radius)
        hy = sc.mat_size[1] / 2 - max(sc.object_margin, spec.radius)
        for _ in range(1000):
            x = sc.mat_center[0] + rng.uniform(-hx, hx)
            y = sc.mat_center[1] + rng.uniform(-hy, hy)
            if all(math.hypot(x - o.x, y - o.y) >= max(sc.object_spacing, spec.radius + o.spec.radius + 0.01)
                   for o in placed):
                break
        else:
            raise SimError(f"seed {seed}: impossible placement: {n} objects do not fit on the mat "
                           f"(mat_size {list(sc.mat_size)}, object_spacing {sc.object_spacing})")
        placed.append(PlacedObject(spec, float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
    return Layout(placed, int(rng.integers(n)))


@dataclass
class PlacedDistractor:
    spec: DistractorSpec
    x: float
    y: float
    z: float
    yaw: float


def place_distractors(lib: RealisationLibrary, real: Realisation, layout: Layout, seed: int) -> list[PlacedDistractor]:
    """Poses for the factor's distractors (``count`` copies of each): clear of every object (which
    stay where the seed put them) and of the distractors placed before. Copy 0 of distractor i draws
    from the generator (seed, 1, i), copy c > 0 from (seed, 1, i, c)."""
    out: list[PlacedDistractor] = []
    for i, d in enumerate(real.distractors):
        for copy in range(d.count):
            rng = np.random.default_rng([int(seed), 1, i] + ([copy] if copy else []))
            out.append(_place_one(lib, real, d, layout, out, rng, seed))
    return out


def _place_one(lib: RealisationLibrary, real: Realisation, d: DistractorSpec, layout: Layout,
               placed: list[PlacedDistractor], rng: np.random.Generator, seed: int) -> PlacedDistractor:
    sc = lib.scene
    surface = real.table_height_offset + MAT_THICKNESS
    r = d.radius
    for _ in range(200):
        if d.region == "on_mat":  # anywhere on the mat, its footprint inside the mat
            pos = [rng.uniform(-1, 1) * (sc.mat_size[k] / 2 - r) for k in (0, 1)]
            z, margin = surface, ON_MAT_CLEARANCE
        else:
            edge = d.edges[int(rng.integers(len(d.edges)))]
            k = 0 if edge in ("front", "back") else 1  # the axis the edge is normal to
            sign = 1.0 if edge in ("front", "left") else -1.0
            span = sc.mat_size[1 - k] / 2
            lo, hi = d.along if d.along is not None else (-span * 0.8, span * 0.8)
            along = rng.uniform(lo, hi)
            if d.region == "mat_edge":
                normal = sc.mat_size[k] / 2 - rng.uniform(*d.overhang) + r  # centre outside the edge
                z = surface
            else:
                normal = sc.table_size[k] / 2 + rng.uniform(*d.distance)
                z = -sc.table_height
            pos = [0.0, 0.0]
            pos[k] = sign * normal
            pos[1 - k] = along
            margin = OBJECT_CLEARANCE
        x, y = sc.mat_center[0] + pos[0], sc.mat_center[1] + pos[1]
        yaw = rng.uniform(*d.yaw)
        if d.face_table:
            yaw += math.atan2(sc.mat_center[1] - y, sc.mat_center[0] - x) if d.region == "beside_table" else \
                math.atan2(-pos[1], -pos[0])
        if d.region == "beside_table":  # on the floor: only the robot (and other bodies there) are in the way
            clear = math.hypot(x, y) >= ROBOT_CLEARANCE
        else:
            clear = all(math.hypot(x - o.x, y - o.y) >= r + o.spec.radius + margin for o in layout.objects)
        clear = clear and all(_bodies_clear(d, x, y, yaw, q) for q in placed)
        if clear:
            break
    else:
        raise SimError(f"factor {real.name!r}: impossible placement: distractor {d.name!r} "
                       f"(radius {r:.3f} m) cannot be placed clear of the objects of seed {seed}")
    return PlacedDistractor(d, float(x), float(y), float(z), float(wrap_angle(yaw)))


def _footprint(d: DistractorSpec, x: float, y: float, yaw: float) -> list[tuple[float, float, float]]:
    """Horizontal circles (x, y, radius) that cover each part of a body posed at (x, y, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return [(x + c * q.offset[0] - s * q.offset[1], y + s * q.offset[0] + c * q.offset[1], q.own_radius_xy)
            for q in d.parts]


def _bodies_clear(d: DistractorSpec, x: float, y: float, yaw: float, other: PlacedDistractor) -> bool:
    """No part of one distractor overlaps a part of the other (part by part: two people may stand
    nearer each other than their bounding circles, which their outstretched arms make large)."""
    if math.hypot(x - other.x, y - other.y) >= d.radius + other.spec.radius:
        return True
    theirs = _footprint(other.spec, other.x, other.y, other.yaw)
    return all(math.hypot(ax - bx, ay - by) >= ar + br
               for ax, ay, ar in _footprint(d, x, y, yaw) for bx, by, br in theirs)

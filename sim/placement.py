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
from .factors import DistractorSpec, ObjectSpec, Realisation, RealisationLibrary

MAT_THICKNESS = 0.002
ROBOT_CLEARANCE = 0.3  # bodies beside the table stand at least this far from the robot base axis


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
    """Poses for the factor's distractors: clear of every object (which stay where the seed put them)."""
    sc = lib.scene
    surface = real.table_height_offset + MAT_THICKNESS
    out: list[PlacedDistractor] = []
    for i, d in enumerate(real.distractors):
        rng = np.random.default_rng([int(seed), 1, i])
        r = d.radius
        for _ in range(200):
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
            x, y = sc.mat_center[0] + pos[0], sc.mat_center[1] + pos[1]
            yaw = rng.uniform(*d.yaw)
            if d.face_table:
                yaw += math.atan2(sc.mat_center[1] - y, sc.mat_center[0] - x) if d.region == "beside_table" else \
                    math.atan2(-pos[1], -pos[0])
            clear = all(math.hypot(x - o.x, y - o.y) >= r + o.spec.radius + 0.015 for o in layout.objects)
            clear = clear and all(math.hypot(x - q.x, y - q.y) >= r + q.spec.radius for q in out)
            if d.region == "beside_table":  # on the floor: only the robot is in the way
                clear = math.hypot(x, y) >= ROBOT_CLEARANCE
            if clear:
                break
        else:
            raise SimError(f"factor {real.name!r}: impossible placement: distractor {d.name!r} "
                           f"(radius {r:.3f} m) cannot be placed clear of the objects of seed {seed}")
        out.append(PlacedDistractor(d, float(x), float(y), float(z), float(wrap_angle(yaw))))
    return out

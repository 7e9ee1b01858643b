"""What a factor does to the cell, as data: the scene, the object set and every factor's realisation.

Frozen dataclasses, read from the realisation file by :mod:`roboart.sim.factors` (which validates
it) and used by the scene builder (``scene.py``, ``bodies.py``, ``placement.py``, ``cameras.py``).
No pybullet import.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from roboart.core.schema.sim import EDGES, MAX_COUNT, PATTERNS, REGIONS, SHAPES  # noqa: F401 (declared with the file's bounds)

from .config import SimError

NOMINAL = "nominal"
CAMERA_NAMES = ("overhead", "wrist")  # as sim/cameras.py's CAMERAS (no pybullet import here)


class RealisationError(SimError):
    """A malformed realisation file; the message names the file, table and field."""


@dataclass(frozen=True)
class Part:
    """One primitive of a body. ``size``: box half extents [x, y, z]; cylinder/capsule [radius,
    length]; sphere [radius]. ``offset`` is relative to the body's origin, which sits on the
    supporting surface (z = 0 is the surface); ``euler`` rotates the part (radians)."""

    shape: str
    size: tuple[float, ...]
    color: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def own_radius_xy(self) -> float:
        """Horizontal bounding radius of the part around its own centre (conservative)."""
        if self.shape == "box":
            return math.hypot(self.size[0], self.size[1])
        if self.shape == "sphere":
            return self.size[0]
        # cylinder / capsule: a tilted one may reach half its length sideways
        tilted = abs(self.euler[0]) > 1e-6 or abs(self.euler[1]) > 1e-6
        return self.size[0] + (self.size[1] / 2 if tilted else 0.0)

    @property
    def radius_xy(self) -> float:
        """Horizontal bounding radius of the part around the body origin (conservative)."""
        return math.hypot(self.offset[0], self.offset[1]) + self.own_radius_xy

    @property
    def top(self) -> float:
        """Height of the part's top above the surface (axis-aligned parts exactly, else conservative)."""
        if self.shape == "box":
            h = self.size[2]
        elif self.shape == "sphere":
            h = self.size[0]
        else:
            h = self.size[1] / 2 + (self.size[0] if self.shape == "capsule" else 0.0)
        if any(abs(a) > 1e-6 for a in self.euler[:2]):
            h = max(h, math.hypot(*self.size[:3]) if self.shape == "box" else self.size[1] / 2 + self.size[0])
        return self.offset[2] + h


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object. ``symmetry_deg``: the grasp works every this many degrees of yaw (90 for
    a square block); 0 = any yaw (round objects). ``mass`` in kg."""

    name: str
    kind: str
    parts: tuple[Part, ...]
    symmetry_deg: float = 0.0
    mass: float = 0.1
    grasp_height: float | None = None  # height of the grasp point above the surface (None: half the height)

    @property
    def grasp_z(self) -> float:
        return self.height / 2 if self.grasp_height is None else self.grasp_height

    @property
    def height(self) -> float:
        return max(p.top for p in self.parts)

    @property
    def radius(self) -> float:
        return max(p.radius_xy for p in self.parts)


@dataclass(frozen=True)
class DistractorSpec:
    """A static body placed by a factor. ``region``: ``mat_edge`` (on the table, straddling one of
    ``edges`` of the mat; ``overhang`` = how far [min, max] its footprint reaches over the mat) or
    ``beside_table`` (on the floor next to one of ``edges`` of the table, its origin ``distance``
    [min, max] from that edge). ``along`` [min, max]: position along the edge relative to the mat centre (metres)."""

    name: str
    region: str
    parts: tuple[Part, ...]
    edges: tuple[str, ...] = ("back", "left", "right")
    overhang: tuple[float, float] = (0.0, 0.04)
    distance: tuple[float, float] = (0.05, 0.15)
    along: tuple[float, float] | None = None
    yaw: tuple[float, float] = (-math.pi, math.pi)
    face_table: bool = False  # yaw so that the body's +x axis points at the mat centre (a person)
    count: int = 1  # copies, each placed clear of the objects and of the copies before it

    @property
    def radius(self) -> float:
        return max(p.radius_xy for p in self.parts)


@dataclass(frozen=True)
class Light:
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    direction: tuple[float, float, float] = (0.4, 0.3, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.4
    specular: float = 0.05


@dataclass(frozen=True)
class Surface:
    """The look of the top of a box body (the mat, the table, the floor). ``pattern`` "solid": the
    whole body has ``color``; otherwise the top face shows a procedural texture of the two
    ``colors`` whose period is ``scale`` metres (checker: squares of scale / 2; stripes: a band of
    each colour scale / 2 wide, running along x; noise: smooth blotches about ``scale`` across) and
    the sides keep ``color``."""

    color: tuple[float, float, float]
    pattern: str = "solid"
    colors: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    scale: float = 0.1

    @property
    def textured(self) -> bool:
        return self.pattern != "solid"


@dataclass(frozen=True)
class CameraEffects:
    """A camera's change: pose offsets in metres (``eye_offset``/``target_offset``, world frame for
    the overhead camera, gripper frame for the wrist camera), ``fov_scale`` (multiplies the field of
    view), and image formation: ``blur`` (defocus, Gaussian sigma in pixels at the render
    resolution), ``noise`` (sensor noise std on 0..255), ``exposure`` (gain, clipped),
    ``occlusion`` (fraction of the image under a dark smudge from one corner)."""

    eye_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fov_scale: float = 1.0
    blur: float = 0.0
    noise: float = 0.0
    exposure: float = 1.0
    occlusion: float = 0.0

    @property
    def moved(self) -> bool:
        return any(self.eye_offset) or any(self.target_offset) or self.fov_scale != 1.0

    @property
    def image_effects(self) -> bool:
        return bool(self.blur or self.noise or self.occlusion) or self.exposure != 1.0


NO_CAMERA_EFFECTS = CameraEffects()


@dataclass(frozen=True)
class SceneSpec:
    """The nominal cell. Sizes: mat [x, y] full extents, table [x, y] full extents, table height
    above the floor; ``objects`` = [min, max] per episode; object centres stay ``object_margin``
    inside the mat edge and ``object_spacing`` apart."""

    light: Light = Light()
    mat_color: tuple[float, float, float] = (0.95, 0.55, 0.75)
    mat_size: tuple[float, float] = (0.36, 0.48)
    mat_center: tuple[float, float] = (0.6, 0.0)
    table_size: tuple[float, float] = (0.7, 1.0)
    table_height: float = 0.7
    table_color: tuple[float, float, float] = (0.55, 0.42, 0.3)
    floor_color: tuple[float, float, float] = (0.5, 0.5, 0.52)
    objects: tuple[int, int] = (3, 5)
    object_margin: float = 0.05
    object_spacing: float = 0.1


@dataclass(frozen=True)
class Realisation:
    """What one factor does to the nominal scene (an empty realisation = nominal)."""

    name: str
    light: Light
    mat: Surface
    table: Surface
    floor: Surface
    table_height_offset: float = 0.0
    distractors: tuple[DistractorSpec, ...] = ()
    description: str = ""
    cameras: tuple[tuple[str, CameraEffects], ...] = ()  # (camera, effects) for the changed cameras

    @property
    def mat_color(self) -> tuple[float, float, float]:
        return self.mat.color

    def camera(self, name: str) -> CameraEffects:
        return dict(self.cameras).get(name, NO_CAMERA_EFFECTS)


@dataclass
class RealisationLibrary:
    """The scene, the object set and every factor's realisation (``nominal`` included)."""

    scene: SceneSpec
    objects: tuple[ObjectSpec, ...]
    factors: dict[str, Realisation] = field(default_factory=dict)
    source: str = "<realisations>"

    @property
    def names(self) -> list[str]:
        return list(self.factors)

    def __getitem__(self, name: str) -> Realisation:
        try:
            return self.factors[name]
        except KeyError:
            raise SimError(f"unknown factor {name!r}; {self.source} has: {', '.join(self.factors)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.factors

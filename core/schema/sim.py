"""The sim cell's files: the realisation file (``sim/data/factors.toml``) and a sample policy's
``config.json`` (its network and normalisation).

The realisation file is checked table by table (each table names itself in errors as
``[[factor]] 'mat_red' mat``): :class:`RealisationFile` holds the top level, and the loader
(``sim/factors.py``) decodes each sub-table with the class of its kind. Defaults live with the
sim's dataclasses; cross-field checks (fits on the table, within reach) stay with the loader.
"""
import math
from typing import Annotated, Any, Literal

from ._base import (UNSET, IntRange, Lst, Meta, Name, Opt, Range, Table, Text, Unit, Vec, Ident, Finite)

SHAPES = {"box": 3, "cylinder": 2, "sphere": 1, "capsule": 2}  # shape -> number of size values
EDGES = ("front", "back", "left", "right")  # front = +x (towards the overhead camera), left = +y
REGIONS = ("mat_edge", "beside_table", "on_mat")
PATTERNS = ("solid", "checker", "stripes", "noise")
MAX_COUNT = 20  # copies of one distractor
MAX_PARTS = 64  # primitives of one body
MAX_DISTRACTORS = 64  # [[factor.distractor]] tables of one factor
TAU = 2 * math.pi

Color = Vec(Unit, 3)
Table_ = dict[str, Any]  # a sub-table, decoded on its own with the class of its kind


class Light(Table):
    color: Opt(Vec(Range(0.0, 3.0), 3)) = UNSET  # > 1 over-drives a channel (an intense light)
    direction: Opt(Vec(Range(-10.0, 10.0), 3)) = UNSET
    ambient: Opt(Range(0.0, 2.0)) = UNSET
    diffuse: Opt(Range(0.0, 2.0)) = UNSET
    specular: Opt(Range(0.0, 2.0)) = UNSET


class Part(Table):
    shape: Literal["box", "cylinder", "sphere", "capsule"]
    size: Lst(Range(0.001, 2.0), 1, 3)  # box 3, cylinder/capsule 2, sphere 1 (checked with the shape)
    color: Color
    offset: Opt(Vec(Range(-3.0, 3.0), 3)) = UNSET
    euler: Opt(Vec(Range(-TAU, TAU), 3)) = UNSET


class Scene(Table):
    light: Opt(Table_) = UNSET
    mat_color: Opt(Color) = UNSET
    mat_size: Opt(Vec(Range(0.05, 2.0), 2)) = UNSET
    mat_center: Opt(Vec(Range(-2.0, 2.0), 2)) = UNSET
    table_size: Opt(Vec(Range(0.05, 5.0), 2)) = UNSET
    table_height: Opt(Range(0.1, 2.0)) = UNSET
    table_color: Opt(Color) = UNSET
    floor_color: Opt(Color) = UNSET
    objects: Opt(Vec(IntRange(1, 20), 2)) = UNSET  # [min, max] objects per episode
    object_margin: Opt(Range(0.0, 1.0)) = UNSET
    object_spacing: Opt(Range(0.0, 1.0)) = UNSET


class Object(Table):
    name: Name
    parts: Lst(Any, 1, MAX_PARTS)  # each decoded as a Part, named "part #i" in errors
    kind: Opt(Name) = UNSET
    symmetry_deg: Opt(Range(0.0, 360.0)) = UNSET
    mass: Opt(Range(0.001, 10.0)) = UNSET
    grasp_height: Opt(Range(0.0, 1.0)) = UNSET


class Surface(Table):
    """The look of a mat, table or floor: ``color``, or a ``pattern`` of two ``colors``."""

    color: Opt(Color) = UNSET
    pattern: Opt(Literal["solid", "checker", "stripes", "noise"]) = UNSET
    colors: Opt(Vec(Color, 2)) = UNSET
    scale: Opt(Range(0.005, 10.0)) = UNSET


class TableSurface(Surface):
    height_offset: Opt(Range(-0.5, 0.5)) = UNSET


class CameraEffects(Table):
    eye_offset: Opt(Vec(Range(-1.0, 1.0), 3)) = UNSET
    target_offset: Opt(Vec(Range(-1.0, 1.0), 3)) = UNSET
    fov_scale: Opt(Range(0.2, 2.0)) = UNSET
    blur: Opt(Range(0.0, 10.0)) = UNSET
    noise: Opt(Range(0.0, 100.0)) = UNSET
    exposure: Opt(Range(0.05, 10.0)) = UNSET
    occlusion: Opt(Range(0.0, 0.9)) = UNSET


class Cameras(Table):
    overhead: Opt(Table_) = UNSET
    wrist: Opt(Table_) = UNSET


Interval = Vec(Finite, 2)


class Distractor(Table):
    region: Literal["mat_edge", "beside_table", "on_mat"]
    parts: Lst(Any, 1, MAX_PARTS)  # each decoded as a Part, named "part #i" in errors
    name: Opt(Name) = UNSET
    edges: Opt(Lst(Literal["front", "back", "left", "right"], 1, 4)) = UNSET
    overhang: Opt(Vec(Range(-0.5, 0.5), 2)) = UNSET
    distance: Opt(Vec(Range(0.0, 3.0), 2)) = UNSET
    along: Opt(Vec(Range(-3.0, 3.0), 2)) = UNSET
    yaw: Opt(Vec(Range(-TAU, TAU), 2)) = UNSET
    face_table: Opt(bool) = UNSET
    count: Opt(IntRange(1, MAX_COUNT)) = UNSET


class Factor(Table):
    name: Ident
    combine: Opt(Lst(Name, 0, 64)) = UNSET
    description: Opt(Text) = UNSET
    light: Opt(Table_) = UNSET
    mat: Opt(Table_) = UNSET
    table: Opt(Table_) = UNSET
    floor: Opt(Table_) = UNSET
    camera: Opt(Table_) = UNSET
    distractor: Opt(Lst(Any, 0, MAX_DISTRACTORS)) = UNSET


class RealisationFile(Table):
    """The top level (``None`` = absent: a realisation built from programs passes its tables so)."""

    scene: Opt(Table_ | None) = UNSET
    object: Opt(Lst(Any, 0, 1000) | None) = UNSET
    factor: Opt(Lst(Any, 0, 10_000) | None) = UNSET


# -- a sample policy's config.json ------------------------------------------------------------------
MAX_CAMERAS = 16


def _dim(hi: int) -> Any:
    return IntRange(1, hi)


class PolicyNet(Table):
    """``config.json``'s ``config``: bounds far beyond the sample policies, so that a corrupt or
    hostile file is refused before a single tensor is allocated (d_model = 10**9 would ask for exabytes)."""

    arch: Opt(Literal["hybrid", "diffusion"]) = UNSET
    image_size: Opt(_dim(4096)) = UNSET
    cameras: Opt(Lst(Name, 1, MAX_CAMERAS)) = UNSET
    instruction_camera: Opt(Name) = UNSET
    d_model: Opt(_dim(8192)) = UNSET
    tokens_per_camera: Opt(_dim(4096)) = UNSET
    patch_size: Opt(_dim(4096)) = UNSET
    fourier_freqs: Opt(IntRange(0, 64)) = UNSET
    proprio_dim: Opt(IntRange(0, 4096)) = UNSET
    action_dim: Opt(IntRange(0, 4096)) = UNSET
    waypoint_dim: Opt(IntRange(0, 4096)) = UNSET
    horizon: Opt(_dim(10000)) = UNSET
    fuser_layers: Opt(_dim(256)) = UNSET
    denoiser_layers: Opt(_dim(256)) = UNSET
    heads: Opt(_dim(256)) = UNSET
    execute_steps: Opt(_dim(10000)) = UNSET
    ode_steps: Opt(_dim(10000)) = UNSET
    sigma_data: Opt(Range(1e-6, 1e6)) = UNSET
    sigma_min: Opt(Range(1e-9, 1e6)) = UNSET
    sigma_max: Opt(Range(1e-9, 1e9)) = UNSET
    rho: Opt(Range(1e-3, 1e3)) = UNSET
    p_mean: Opt(Range(-100.0, 100.0)) = UNSET
    p_std: Opt(Range(1e-6, 100.0)) = UNSET


Stats = Annotated[list[Finite], Meta(max_length=4096)]


class Normalization(Table):
    """``config.json``'s ``normalization``: every field given, each a list of finite numbers."""

    action_mean: Stats
    action_std: Stats
    proprio_mean: Stats
    proprio_std: Stats
    waypoint_mean: Stats
    waypoint_std: Stats


__all__ = ["RealisationFile", "Scene", "Light", "Part", "Object", "Surface", "TableSurface",
           "CameraEffects", "Cameras", "Distractor", "Factor", "PolicyNet", "Normalization", "SHAPES", "EDGES",
           "REGIONS", "PATTERNS", "MAX_COUNT", "MAX_CAMERAS"]

"""Realisation of factors in the scene, read from a declarative TOML file.

The file (default ``sim/data/factors.toml``, documented in ``sim/README.md``) holds

* ``[scene]``: the nominal cell (light, mat, table, floor, how many objects and how they are spread),
* ``[[object]]``: the graspable object set (coloured primitives; the target is drawn from them),
* ``[[factor]]``: one table per off-nominal factor, each with any of ``light``, ``mat``, ``table``,
  ``floor``, ``camera``, ``[[factor.distractor]]`` effects, or ``combine = [names]`` to merge other
  factors in order.

Everything is validated here; errors name the file, the table and the field. The data it makes
(``Realisation``, ``RealisationLibrary``, ...) is declared in :mod:`roboart.sim.realisation` and
re-exported here. No pybullet import.
"""
from __future__ import annotations

import copy
import math
import re
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from roboart.core.tomlfile import read_toml
from roboart.core.validate import Fail, check_number, check_str, is_number

from .config import X_RANGE, Y_RANGE
from .realisation import (CAMERA_NAMES, EDGES, MAX_COUNT, NO_CAMERA_EFFECTS, NOMINAL, PATTERNS, REGIONS,  # noqa: F401
                          SHAPES, CameraEffects, DistractorSpec, Light, ObjectSpec, Part, Realisation,
                          RealisationError, RealisationLibrary, SceneSpec, Surface)


# --- parsing ---------------------------------------------------------------------------------------
class _Reader:
    """Typed getters over one TOML table that name the file, table and field on error."""

    def __init__(self, data: Any, where: str, source: str) -> None:
        if not isinstance(data, Mapping):
            raise RealisationError(f"{source}: {where} must be a table")
        self.data, self.where, self.source = data, where, source
        self.used: set[str] = set()

    def err(self, key: str, why: str) -> RealisationError:
        return RealisationError(f"{self.source}: {self.where}: field {key!r} {why}")

    def fail(self, key: str) -> Fail:
        return lambda why: self.err(key, why)

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: float | None = None, lo: float = -math.inf, hi: float = math.inf) -> float:
        v = self.get(key, default)
        if v is None:
            raise self.err(key, "is missing")
        return check_number(v, self.fail(key), lo, hi)

    def vector(self, key: str, n: int, default: Any = None, lo: float = -math.inf, hi: float = math.inf) -> tuple:
        v = self.get(key, default)
        if v is None:
            raise self.err(key, "is missing")
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(is_number(x) and lo <= x <= hi for x in v):
            raise self.err(key, f"must be a list of {n} numbers in [{lo}, {hi}], got {v!r}")
        return tuple(float(x) for x in v)

    def interval(self, key: str, default: Any = None, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
        a, b = self.vector(key, 2, default, lo, hi)
        if a > b:
            raise self.err(key, f"must be [min, max] with min <= max, got {[a, b]}")
        return a, b

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        v = check_str(self.get(key, default), self.fail(key))
        if choices and v not in choices:  # worded as the factor library's own choices (core/factors.py)
            raise self.err(key, f"is {v!r}; expected one of {', '.join(choices)}")
        return v

    def finish(self) -> None:
        unknown = set(self.data) - self.used
        if unknown:
            raise RealisationError(f"{self.source}: {self.where}: unknown field(s) {', '.join(sorted(unknown))}")


def _color(r: _Reader, key: str, default: Any = None) -> tuple[float, float, float]:
    return r.vector(key, 3, default, 0.0, 1.0)  # type: ignore[return-value]


def _parts(raw: Any, where: str, source: str) -> tuple[Part, ...]:
    if not isinstance(raw, list) or not raw:
        raise RealisationError(f"{source}: {where}: field 'parts' must be a non-empty list of part tables")
    parts = []
    for i, praw in enumerate(raw):
        r = _Reader(praw, f"{where} part #{i}", source)
        shape = r.string("shape", choices=tuple(SHAPES))
        size = r.vector("size", SHAPES[shape], lo=0.001, hi=2.0)
        parts.append(Part(shape, size, _color(r, "color"), r.vector("offset", 3, (0, 0, 0), -3, 3),
                          r.vector("euler", 3, (0, 0, 0), -2 * math.pi, 2 * math.pi)))
        r.finish()
    return tuple(parts)


def _light(r: _Reader, base: Light) -> Light:
    light = Light(
        color=r.vector("color", 3, base.color, 0.0, 3.0),  # > 1 over-drives a channel (an intense light)
        direction=r.vector("direction", 3, base.direction, -10, 10),
        ambient=r.number("ambient", base.ambient, 0.0, 2.0),
        diffuse=r.number("diffuse", base.diffuse, 0.0, 2.0),
        specular=r.number("specular", base.specular, 0.0, 2.0))
    if math.hypot(*light.direction) < 1e-6:
        raise r.err("direction", "must not be the zero vector")
    r.finish()
    return light


def _scene(raw: Any, source: str) -> SceneSpec:
    r = _Reader(raw or {}, "[scene]", source)
    d = SceneSpec()
    light = _light(_Reader(r.get("light", {}), "[scene.light]", source), d.light)
    objects = r.vector("objects", 2, d.objects, 1, 20)
    if objects[0] > objects[1] or any(o != int(o) for o in objects):
        raise r.err("objects", f"must be [min, max] integers with min <= max, got {list(objects)}")
    scene = SceneSpec(
        light=light, mat_color=_color(r, "mat_color", d.mat_color),
        mat_size=r.vector("mat_size", 2, d.mat_size, 0.05, 2.0),  # type: ignore[arg-type]
        mat_center=r.vector("mat_center", 2, d.mat_center, -2.0, 2.0),  # type: ignore[arg-type]
        table_size=r.vector("table_size", 2, d.table_size, 0.05, 5.0),  # type: ignore[arg-type]
        table_height=r.number("table_height", d.table_height, 0.1, 2.0),
        table_color=_color(r, "table_color", d.table_color), floor_color=_color(r, "floor_color", d.floor_color),
        objects=(int(objects[0]), int(objects[1])),
        object_margin=r.number("object_margin", d.object_margin, 0.0, 1.0),
        object_spacing=r.number("object_spacing", d.object_spacing, 0.0, 1.0))
    r.finish()
    if scene.mat_size[0] > scene.table_size[0] or scene.mat_size[1] > scene.table_size[1]:
        raise RealisationError(f"{source}: [scene]: field 'mat_size' {list(scene.mat_size)} does not fit on "
                               f"the table (table_size {list(scene.table_size)})")
    for k, (lo, hi) in enumerate((X_RANGE, Y_RANGE)):
        a = scene.mat_center[k] - scene.mat_size[k] / 2 + scene.object_margin
        b = scene.mat_center[k] + scene.mat_size[k] / 2 - scene.object_margin
        if a < lo - 1e-9 or b > hi + 1e-9:
            raise RealisationError(f"{source}: [scene]: fields 'mat_center'/'mat_size' put objects at "
                                   f"{'xy'[k]} in [{a:.2f}, {b:.2f}] m, outside the robot's reach [{lo}, {hi}]: "
                                   f"impossible placement")
        if 2 * scene.object_margin >= scene.mat_size[k]:
            raise RealisationError(f"{source}: [scene]: field 'object_margin' {scene.object_margin} leaves no room "
                                   f"for objects on the mat (mat_size {list(scene.mat_size)}): impossible placement")
    return scene


def _objects(raw: Any, scene: SceneSpec, source: str) -> tuple[ObjectSpec, ...]:
    if not isinstance(raw, list) or not raw:
        raise RealisationError(f"{source}: no [[object]] tables (the graspable object set)")
    out, seen = [], set()
    for i, oraw in enumerate(raw):
        name = oraw.get("name") if isinstance(oraw, Mapping) else None
        where = f"[[object]] {name!r}" if name else f"[[object]] #{i}"
        r = _Reader(oraw, where, source)
        name = r.string("name")
        if name in seen:
            raise r.err("name", f"is duplicated ({name!r})")
        seen.add(name)
        obj = ObjectSpec(name=name, kind=r.string("kind", "object"), parts=_parts(r.get("parts"), where, source),
                         symmetry_deg=r.number("symmetry_deg", 0.0, 0.0, 360.0), mass=r.number("mass", 0.1, 0.001, 10.0),
                         grasp_height=r.number("grasp_height", lo=0.0, hi=1.0) if r.has("grasp_height") else None)
        r.finish()
        free = [s - 2 * scene.object_margin for s in scene.mat_size]
        if 2 * obj.radius > min(scene.mat_size):
            raise RealisationError(f"{source}: {where}: field 'parts': the object (radius {obj.radius:.3f} m) does not "
                                   f"fit on the mat (mat_size {list(scene.mat_size)}): impossible placement")
        if min(free) <= 0:
            raise RealisationError(f"{source}: {where}: no room on the mat: impossible placement")
        out.append(obj)
    if len(out) < scene.objects[1]:
        # objects are drawn without replacement, so the set must hold at least the maximum count
        raise RealisationError(f"{source}: [scene]: field 'objects' asks for up to {scene.objects[1]} objects "
                               f"but only {len(out)} [[object]] tables exist")
    return tuple(out)


def _surface(r: _Reader, base: Surface) -> Surface:
    """The appearance fields (``color``, ``pattern``, ``colors``, ``scale``) of a mat/table/floor table.
    A solid surface needs ``color``; a pattern needs ``colors`` and ``scale`` (``color``, the sides,
    defaults to the base colour). The caller finishes the reader."""
    pattern = r.string("pattern", "solid", PATTERNS)
    if pattern == "solid":
        for key in ("colors", "scale"):
            if r.has(key):
                raise r.err(key, "is only for a pattern (checker, stripes, noise); pattern is 'solid'")
        return Surface(_color(r, "color"))
    colors = r.get("colors")
    if colors is None:
        raise r.err("colors", f"is missing (pattern {pattern!r} needs two colours)")
    if not isinstance(colors, list) or len(colors) != 2 or not all(
            isinstance(c, list) and len(c) == 3 and all(is_number(x) and 0 <= x <= 1 for x in c) for c in colors):
        raise r.err("colors", f"must be two colours [[r, g, b], [r, g, b]] in [0, 1], got {colors!r}")
    return Surface(_color(r, "color", base.color), pattern, tuple(tuple(float(x) for x in c) for c in colors),  # type: ignore[arg-type]
                   r.number("scale", lo=0.005, hi=10.0))


APPEARANCE = ("color", "pattern", "colors", "scale")


def _camera_effects(r: _Reader, base: CameraEffects) -> CameraEffects:
    """One camera's table of ``[factor] camera``; missing fields keep the base value."""
    e = CameraEffects(
        eye_offset=r.vector("eye_offset", 3, base.eye_offset, -1.0, 1.0),  # type: ignore[arg-type]
        target_offset=r.vector("target_offset", 3, base.target_offset, -1.0, 1.0),  # type: ignore[arg-type]
        fov_scale=r.number("fov_scale", base.fov_scale, 0.2, 2.0),
        blur=r.number("blur", base.blur, 0.0, 10.0), noise=r.number("noise", base.noise, 0.0, 100.0),
        exposure=r.number("exposure", base.exposure, 0.05, 10.0),
        occlusion=r.number("occlusion", base.occlusion, 0.0, 0.9))
    r.finish()
    return e


def _cameras(raw: Any, where: str, source: str,
             base: tuple[tuple[str, CameraEffects], ...]) -> tuple[tuple[str, CameraEffects], ...]:
    r = _Reader(raw, where, source)
    out = dict(base)
    for name in CAMERA_NAMES:
        if r.has(name):
            out[name] = _camera_effects(_Reader(r.get(name), f"{where} {name}", source),
                                        out.get(name, NO_CAMERA_EFFECTS))
    r.finish()
    return tuple((name, out[name]) for name in CAMERA_NAMES if out.get(name, NO_CAMERA_EFFECTS) != NO_CAMERA_EFFECTS)


def _distractor(raw: Any, where: str, source: str, scene: SceneSpec) -> DistractorSpec:
    r = _Reader(raw, where, source)
    region = r.string("region", choices=REGIONS)
    if region == "on_mat":
        for key in ("edges", "overhang", "distance", "along"):
            if r.has(key):
                raise r.err(key, "does not apply to region 'on_mat' (placed anywhere on the mat, clear of the objects)")
    default_edges = ["back", "left", "right"] if region == "mat_edge" else ["left", "right"]
    edges = r.get("edges", default_edges)
    if not isinstance(edges, list) or not edges or any(e not in EDGES for e in edges):
        raise r.err("edges", f"must be a non-empty list of {', '.join(EDGES)}, got {edges!r}")
    count = r.number("count", 1, 1, MAX_COUNT)
    if count != int(count):
        raise r.err("count", f"must be an integer in [1, {MAX_COUNT}], got {count!r}")
    d = DistractorSpec(
        name=r.string("name", where), region=region, parts=_parts(r.get("parts"), where, source), edges=tuple(edges),
        overhang=r.interval("overhang", (0.0, 0.04), -0.5, 0.5), distance=r.interval("distance", (0.05, 0.15), 0.0, 3.0),
        along=r.interval("along", None, -3.0, 3.0) if r.has("along") else None,
        yaw=r.interval("yaw", (-math.pi, math.pi), -2 * math.pi, 2 * math.pi), face_table=bool(r.get("face_table", False)),
        count=int(count))
    r.finish()
    if region == "on_mat" and 2 * d.radius >= min(scene.mat_size):
        raise RealisationError(f"{source}: {where}: distractor (radius {d.radius:.3f} m) does not fit on the mat "
                               f"(mat_size {list(scene.mat_size)}): impossible placement")
    if region == "mat_edge":
        for e in d.edges:
            k = 0 if e in ("front", "back") else 1
            reach = scene.mat_size[k] / 2 - d.overhang[0] + 2 * d.radius  # farthest extent from mat centre
            if reach > scene.table_size[k] / 2 + 1e-9:
                raise RealisationError(f"{source}: {where}: distractor (radius {d.radius:.3f} m) at the {e} edge of the mat "
                                       f"does not fit on the table (table_size {list(scene.table_size)}): impossible placement")
            if d.overhang[0] >= 2 * d.radius:
                raise RealisationError(f"{source}: {where}: field 'overhang' {list(d.overhang)} would put the whole "
                                       f"distractor on the mat, over the objects: impossible placement")
    return d


def _factor_effects(raw: Mapping[str, Any], where: str, source: str, scene: SceneSpec, base: Realisation) -> Realisation:
    r = _Reader(raw, where, source)
    r.get("name"), r.get("combine")
    desc = r.get("description", "")
    if not isinstance(desc, str):
        raise r.err("description", "must be a string")
    real = replace(base, description=desc or base.description)
    if r.has("light"):
        real = replace(real, light=_light(_Reader(r.get("light"), f"{where} light", source), real.light))
    if r.has("mat"):
        m = _Reader(r.get("mat"), f"{where} mat", source)
        real = replace(real, mat=_surface(m, real.mat))
        m.finish()
    if r.has("table"):
        t = _Reader(r.get("table"), f"{where} table", source)
        if t.has("height_offset"):
            off = t.number("height_offset", lo=-0.5, hi=0.5)
            if scene.table_height + off < 0.1:
                raise t.err("height_offset", f"{off} leaves a table lower than 10 cm")
            real = replace(real, table_height_offset=off)
        if any(t.has(k) for k in APPEARANCE):
            real = replace(real, table=_surface(t, real.table))
        t.finish()
    if r.has("floor"):
        f = _Reader(r.get("floor"), f"{where} floor", source)
        real = replace(real, floor=_surface(f, real.floor))
        f.finish()
    if r.has("camera"):
        real = replace(real, cameras=_cameras(r.get("camera"), f"{where} camera", source, real.cameras))
    if r.has("distractor"):
        draws = r.get("distractor")
        if not isinstance(draws, list):
            raise r.err("distractor", "must be a list of [[factor.distractor]] tables")
        real = replace(real, distractors=real.distractors + tuple(
            _distractor(d, f"{where} distractor #{i}", source, scene) for i, d in enumerate(draws)))
    r.finish()
    return real


def library_from_dict(data: Mapping[str, Any], source: str = "<realisations>") -> RealisationLibrary:
    unknown = set(data) - {"scene", "object", "factor"}
    if unknown:
        raise RealisationError(f"{source}: unknown top-level table(s) {', '.join(sorted(unknown))}")
    scene = _scene(data.get("scene"), source)
    objects = _objects(data.get("object"), scene, source)
    nominal = Realisation(NOMINAL, scene.light, Surface(scene.mat_color), Surface(scene.table_color),
                          Surface(scene.floor_color), description="the unchanged cell")
    lib = RealisationLibrary(scene, objects, {NOMINAL: nominal}, source)
    raw_factors = data.get("factor") or []
    if not isinstance(raw_factors, list):
        raise RealisationError(f"{source}: 'factor' must be an array of [[factor]] tables")
    for i, raw in enumerate(raw_factors):
        name = raw.get("name") if isinstance(raw, Mapping) else None
        where = f"[[factor]] {name!r}" if name else f"[[factor]] #{i}"
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_\-]+", name):
            raise RealisationError(f"{source}: {where}: field 'name' must be an identifier (letters, digits, '_', '-')")
        if name in lib.factors:
            raise RealisationError(f"{source}: {where}: field 'name' is duplicated"
                                   + (f" ({NOMINAL!r} is the unchanged cell)" if name == NOMINAL else ""))
        base = copy.copy(nominal)
        combine = raw.get("combine", [])
        if not isinstance(combine, list) or not all(isinstance(c, str) for c in combine):
            raise RealisationError(f"{source}: {where}: field 'combine' must be a list of factor names")
        for c in combine:
            if c not in lib.factors:
                raise RealisationError(f"{source}: {where}: field 'combine' names {c!r}, which is not defined above it")
            other = lib.factors[c]
            # an effect of a later factor replaces an earlier one's; nominal parts change nothing
            changed = {k: getattr(other, k) for k in ("light", "mat", "table", "floor")
                       if getattr(other, k) != getattr(nominal, k)}
            cams = dict(base.cameras)
            cams.update(other.cameras)
            base = replace(base, **changed, table_height_offset=base.table_height_offset + other.table_height_offset,
                           distractors=base.distractors + other.distractors,
                           cameras=tuple((n, cams[n]) for n in CAMERA_NAMES if n in cams))
        if combine:
            base = replace(base, description=" + ".join(combine))
        real = _factor_effects(raw, where, source, scene, replace(base, name=name))
        lib.factors[name] = real
    return lib


def default_realisations_path() -> Path:
    return Path(str(resources.files("roboart.sim").joinpath("data/factors.toml")))


def load_realisations(path: str | Path | None = None) -> RealisationLibrary:
    """Load a realisation file; ``None`` loads the default (the paper's twelve factors)."""
    p = default_realisations_path() if path is None else Path(path)
    source = "default realisation file" if path is None else str(p)
    return library_from_dict(read_toml(p, "realisation file", RealisationError, source), source)

"""Realisation of factors in the scene, read from a declarative TOML file.

The file (default ``sim/data/factors.toml``, documented in ``sim/README.md``) holds

* ``[scene]``: the nominal cell (light, mat, table, floor, how many objects and how they are spread),
* ``[[object]]``: the graspable object set (coloured primitives; the target is drawn from them),
* ``[[factor]]``: one table per off-nominal factor, each with any of ``light``, ``mat``, ``table``,
  ``floor``, ``camera``, ``[[factor.distractor]]`` effects, or ``combine = [names]`` to merge other
  factors in order.

Everything is validated here (fields, types and bounds as ``core/schema/sim.py`` declares them);
errors name the file, the table and the field. The data it makes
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

from roboart.core import schema
from roboart.core.schema import sim as ss
from roboart.core.tomlfile import read_toml

from .config import X_RANGE, Y_RANGE
from .realisation import (CAMERA_NAMES, EDGES, MAX_COUNT, NO_CAMERA_EFFECTS, NOMINAL, PATTERNS, REGIONS,  # noqa: F401
                          SHAPES, CameraEffects, DistractorSpec, Light, ObjectSpec, Part, Realisation,
                          RealisationError, RealisationLibrary, SceneSpec, Surface)


# --- parsing ---------------------------------------------------------------------------------------
# Fields, types and bounds of every table are declared once in roboart/core/schema/sim.py; each
# table is decoded on its own so that an error names the file, the table and the field.
def _table(raw: Any, kind: type, where: str, source: str) -> Any:
    return schema.decode({} if raw is None else raw, kind, RealisationError, f"{where}: field", source)


def _or(v: Any, default: Any) -> Any:
    """A schema value, or ``default`` where the file left it out; lists become tuples of floats."""
    if v is schema.UNSET:
        return default
    if isinstance(v, list):
        return tuple(_or(x, None) for x in v)
    return float(v) if isinstance(v, int) and not isinstance(v, bool) else v


def _err(source: str, where: str, key: str, why: str) -> RealisationError:
    return RealisationError(f"{source}: {where}: field {key!r} {why}")


def _parts(raw: list[Any], where: str, source: str) -> tuple[Part, ...]:
    parts = []
    for i, praw in enumerate(raw):
        t = _table(praw, ss.Part, f"{where} part #{i}", source)
        if len(t.size) != SHAPES[t.shape]:
            raise _err(source, f"{where} part #{i}", "size", f"must be a list of {SHAPES[t.shape]} numbers in "
                                                              f"[0.001, 2.0] for a {t.shape}, got {t.size!r}")
        parts.append(Part(t.shape, _or(t.size, None), _or(t.color, None), _or(t.offset, (0.0, 0.0, 0.0)),
                          _or(t.euler, (0.0, 0.0, 0.0))))
    return tuple(parts)


def _light(raw: Any, where: str, source: str, base: Light) -> Light:
    t = _table(raw, ss.Light, where, source)
    light = Light(color=_or(t.color, base.color), direction=_or(t.direction, base.direction),
                  ambient=_or(t.ambient, base.ambient), diffuse=_or(t.diffuse, base.diffuse),
                  specular=_or(t.specular, base.specular))
    if math.hypot(*light.direction) < 1e-6:
        raise _err(source, where, "direction", "must not be the zero vector")
    return light


def _scene(raw: Any, source: str) -> SceneSpec:
    t = _table(raw, ss.Scene, "[scene]", source)
    d = SceneSpec()
    objects = _or(t.objects, d.objects)
    if objects[0] > objects[1]:
        raise _err(source, "[scene]", "objects", f"must be [min, max] integers with min <= max, got {list(objects)}")
    scene = SceneSpec(
        light=_light(_or(t.light, {}), "[scene.light]", source, d.light), mat_color=_or(t.mat_color, d.mat_color),
        mat_size=_or(t.mat_size, d.mat_size), mat_center=_or(t.mat_center, d.mat_center),
        table_size=_or(t.table_size, d.table_size), table_height=_or(t.table_height, d.table_height),
        table_color=_or(t.table_color, d.table_color), floor_color=_or(t.floor_color, d.floor_color),
        objects=(int(objects[0]), int(objects[1])), object_margin=_or(t.object_margin, d.object_margin),
        object_spacing=_or(t.object_spacing, d.object_spacing))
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
    if not raw:
        raise RealisationError(f"{source}: no [[object]] tables (the graspable object set)")
    out, seen = [], set()
    for i, oraw in enumerate(raw):
        name = oraw.get("name") if isinstance(oraw, Mapping) else None
        where = f"[[object]] {schema.short(name)}" if isinstance(name, str) and name else f"[[object]] #{i}"
        t = _table(oraw, ss.Object, where, source)
        if t.name in seen:
            raise _err(source, where, "name", f"is duplicated ({t.name!r})")
        seen.add(t.name)
        obj = ObjectSpec(name=t.name, kind=_or(t.kind, "object"), parts=_parts(t.parts, where, source),
                         symmetry_deg=_or(t.symmetry_deg, 0.0), mass=_or(t.mass, 0.1),
                         grasp_height=_or(t.grasp_height, None))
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


def _surface(t: Any, where: str, source: str, base: Surface) -> Surface:
    """The appearance fields (``color``, ``pattern``, ``colors``, ``scale``) of a mat/table/floor table.
    A solid surface needs ``color``; a pattern needs ``colors`` and ``scale`` (``color``, the sides,
    defaults to the base colour)."""
    pattern = _or(t.pattern, "solid")
    if pattern == "solid":
        for key in ("colors", "scale"):
            if getattr(t, key) is not schema.UNSET:
                raise _err(source, where, key, "is only for a pattern (checker, stripes, noise); pattern is 'solid'")
        if t.color is schema.UNSET:
            raise _err(source, where, "color", "is missing")
        return Surface(_or(t.color, None))
    if t.colors is schema.UNSET:
        raise _err(source, where, "colors", f"is missing (pattern {pattern!r} needs two colours)")
    if t.scale is schema.UNSET:
        raise _err(source, where, "scale", "is missing")
    return Surface(_or(t.color, base.color), pattern, _or(t.colors, None), _or(t.scale, None))


APPEARANCE = ("color", "pattern", "colors", "scale")


def _camera_effects(raw: Any, where: str, source: str, base: CameraEffects) -> CameraEffects:
    """One camera's table of ``[factor] camera``; missing fields keep the base value."""
    t = _table(raw, ss.CameraEffects, where, source)
    return CameraEffects(**{k: _or(getattr(t, k), getattr(base, k)) for k in t.__struct_fields__})


def _cameras(raw: Any, where: str, source: str,
             base: tuple[tuple[str, CameraEffects], ...]) -> tuple[tuple[str, CameraEffects], ...]:
    t = _table(raw, ss.Cameras, where, source)
    out = dict(base)
    for name in CAMERA_NAMES:
        if getattr(t, name) is not schema.UNSET:
            out[name] = _camera_effects(getattr(t, name), f"{where} {name}", source, out.get(name, NO_CAMERA_EFFECTS))
    return tuple((name, out[name]) for name in CAMERA_NAMES if out.get(name, NO_CAMERA_EFFECTS) != NO_CAMERA_EFFECTS)


def _distractor(raw: Any, where: str, source: str, scene: SceneSpec) -> DistractorSpec:
    t = _table(raw, ss.Distractor, where, source)
    if t.region == "on_mat":
        for key in ("edges", "overhang", "distance", "along"):
            if getattr(t, key) is not schema.UNSET:
                raise _err(source, where, key, "does not apply to region 'on_mat' (placed anywhere on the mat, "
                                               "clear of the objects)")
    default_edges = ("back", "left", "right") if t.region == "mat_edge" else ("left", "right")
    intervals = {}
    for key, default in (("overhang", (0.0, 0.04)), ("distance", (0.05, 0.15)), ("along", None),
                         ("yaw", (-math.pi, math.pi))):
        v = _or(getattr(t, key), default)
        if v is not None and v[0] > v[1]:
            raise _err(source, where, key, f"must be [min, max] with min <= max, got {list(v)}")
        intervals[key] = v
    d = DistractorSpec(name=_or(t.name, where), region=t.region, parts=_parts(t.parts, where, source),
                       edges=_or(t.edges, default_edges), face_table=_or(t.face_table, False),
                       count=int(_or(t.count, 1)), **intervals)
    if d.region == "on_mat" and 2 * d.radius >= min(scene.mat_size):
        raise RealisationError(f"{source}: {where}: distractor (radius {d.radius:.3f} m) does not fit on the mat "
                               f"(mat_size {list(scene.mat_size)}): impossible placement")
    if d.region == "mat_edge":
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


def _factor_effects(t: Any, where: str, source: str, scene: SceneSpec, base: Realisation) -> Realisation:
    real = replace(base, description=_or(t.description, "") or base.description)
    if t.light is not schema.UNSET:
        real = replace(real, light=_light(t.light, f"{where} light", source, real.light))
    if t.mat is not schema.UNSET:
        real = replace(real, mat=_surface(_table(t.mat, ss.Surface, f"{where} mat", source), f"{where} mat",
                                          source, real.mat))
    if t.table is not schema.UNSET:
        tt = _table(t.table, ss.TableSurface, f"{where} table", source)
        if tt.height_offset is not schema.UNSET:
            off = float(tt.height_offset)
            if scene.table_height + off < 0.1:
                raise _err(source, f"{where} table", "height_offset", f"{off} leaves a table lower than 10 cm")
            real = replace(real, table_height_offset=off)
        if any(getattr(tt, k) is not schema.UNSET for k in APPEARANCE):
            real = replace(real, table=_surface(tt, f"{where} table", source, real.table))
    if t.floor is not schema.UNSET:
        real = replace(real, floor=_surface(_table(t.floor, ss.Surface, f"{where} floor", source), f"{where} floor",
                                            source, real.floor))
    if t.camera is not schema.UNSET:
        real = replace(real, cameras=_cameras(t.camera, f"{where} camera", source, real.cameras))
    if t.distractor is not schema.UNSET:
        real = replace(real, distractors=real.distractors + tuple(
            _distractor(d, f"{where} distractor #{i}", source, scene) for i, d in enumerate(t.distractor)))
    return real


def library_from_dict(data: Mapping[str, Any], source: str = "<realisations>") -> RealisationLibrary:
    top = schema.decode(data, ss.RealisationFile, RealisationError, "table", source)
    scene = _scene(_or(top.scene, None), source)
    objects = _objects(_or(top.object, None), scene, source)
    nominal = Realisation(NOMINAL, scene.light, Surface(scene.mat_color), Surface(scene.table_color),
                          Surface(scene.floor_color), description="the unchanged cell")
    lib = RealisationLibrary(scene, objects, {NOMINAL: nominal}, source)
    for i, raw in enumerate(_or(top.factor, None) or ()):
        name = raw.get("name") if isinstance(raw, Mapping) else None
        where = f"[[factor]] {schema.short(name)}" if isinstance(name, str) and name else f"[[factor]] #{i}"
        t = _table(raw, ss.Factor, where, source)
        if t.name in lib.factors:
            raise RealisationError(f"{source}: {where}: field 'name' is duplicated"
                                   + (f" ({NOMINAL!r} is the unchanged cell)" if t.name == NOMINAL else ""))
        base = copy.copy(nominal)
        combine = _or(t.combine, ())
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
        lib.factors[t.name] = _factor_effects(t, where, source, scene, replace(base, name=t.name))
    return lib


def default_realisations_path() -> Path:
    return Path(str(resources.files("roboart.sim").joinpath("data/factors.toml")))


def load_realisations(path: str | Path | None = None) -> RealisationLibrary:
    """Load a realisation file; ``None`` loads the default (the paper's twelve factors)."""
    p = default_realisations_path() if path is None else Path(path)
    source = "default realisation file" if path is None else str(p)
    return library_from_dict(read_toml(p, "realisation file", RealisationError, source), source)

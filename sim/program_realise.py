"""Realise any edit program physically in the cell: map each op of a ``core/programs`` program to
the realisation fields of ``sim/data/factors.toml``, and write a realisation file that
``roboart sim rollout --factors-file`` reads, so that true success can be measured for factors no
one wrote a realisation for (the proposals of ``roboart search``).

The mapping (``sim/README.md``, *Realising edit programs*, has the table and its limits):

* ``relight``: a coloured light is the paper's side light in that hue (colour ``0.3 + 1.5 c``
  with ``c`` the colour scaled to a brightest channel of 1, the paper's direction, ambient 0.3,
  diffuse 0.9: ``light_red`` comes out as the default file's); a colour temperature multiplies
  the colour by ``core.programs.relight.kelvin_gains``; an intensity scales ambient, diffuse and
  specular (of the nominal light, or of the coloured one). The cell has one directional light:
  the op's ``region`` (half image, gradient) is not realised.
* ``resurface``: the ``mat``, ``table`` or ``floor`` table; a solid colour, or the pattern
  (checker, stripes, noise) in its two colours with the period ``scale x`` the surface's width
  (the mat 0.48 m, the table 1.0 m, the floor ``FLOOR_WIDTH``). A texture image is not realised.
* ``add_object``: a static distractor of primitive parts, one shape per sprite of the editor's set
  (``SHAPES``: cup, candle, box, ball, bottle, book, trash can, laptop, plant, and the generated
  disc / square / triangle), in the op's colour (the sprite's default otherwise), scaled x2 or
  x0.5 when the op's size is not the shape's own, ``count`` copies, placed by ``placement``
  (``on_mat``, or the edge of the mat the overhead image shows there: image left is the cell's
  ``right`` edge (-y), image right its ``left`` edge, "behind" the ``back`` edge, "front" the
  ``front`` edge; ``auto``: small on the mat, large at the left, right or back edge).
* ``add_person``: the person distractor of the default file (shirt in the op's colour), ``count``
  copies behind the table (two or more: behind and beside it) or beside it (``left`` / ``right``).
* ``geometry``: a ``zoom`` about the table is a table height offset: the offset whose overhead
  render shows the mat's width scaled by ``zoom`` (``ZOOM_CALIBRATION``, measured on 288 px
  renders; ``zoom_mapping = "paper"`` instead anchors zoom 1.15 at the paper's +6 cm and scales
  ``log zoom`` linearly); a zoom about the image centre is the cameras' field of view; a
  ``shift`` moves the overhead camera's eye and target (``SHIFT_METRES_PER_IMAGE``, measured);
  a rotation is not realised.
* ``camera``: blur, noise, exposure and occlusion as the cameras' image formation (the op's
  ``cameras``, else both); haze is not realised.

An op that the cell cannot realise raises :class:`ProgramRealiseError` naming the factor, the op
and the field. Ops limited to some cameras (``cameras = [...]``) that change the world (light,
surfaces, objects, the table) change it for every camera. No pybullet import here.
"""
from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from roboart.core.editors.colors import parse_color
from roboart.core.editors.sprites import manifest, sprite_for
from roboart.core.programs import Program, ProgramError
from roboart.core.programs.relight import kelvin_gains
from roboart.core.tomlfile import read_toml

from .cameras import OVERHEAD_FOV, WRIST_FOV
from .config import SimError
from .factors import (CAMERA_NAMES, RealisationLibrary, SceneSpec, default_realisations_path, library_from_dict,
                      load_realisations)

NOMINAL_LIGHT = {"ambient": 0.6, "diffuse": 0.4, "specular": 0.05}
PAPER_SIDE_LIGHT = {"direction": [0.6, -0.4, 1.0], "ambient": 0.3, "diffuse": 0.9, "specular": 0.05}
FLOOR_WIDTH = 2.0  # metres of floor the overhead image shows across (for a pattern's period)

# (table height offset in metres, the mat's width in the overhead render / nominal): measured on
# 288 px renders of seeds 200000 and 200001 (one object each), the mat found by its pink colour.
ZOOM_CALIBRATION = (
    (-0.25, 0.7943), (-0.225, 0.8171), (-0.2, 0.8286), (-0.175, 0.8514), (-0.15, 0.8743), (-0.125, 0.8857),
    (-0.1, 0.9086), (-0.075, 0.9314), (-0.05, 0.9543), (-0.025, 0.9771), (0.0, 1.0), (0.025, 1.0343),
    (0.05, 1.0571), (0.075, 1.08), (0.1, 1.1143), (0.125, 1.1486), (0.15, 1.1829), (0.175, 1.2171),
    (0.2, 1.2629))
PAPER_ZOOM, PAPER_OFFSET = 1.15, 0.06  # the paper's table_height: zoom 1.15 in the edit, +6 cm in the cell
# Moving the overhead camera (eye and target) by 5 cm along +y moved the mat's centroid 0.0565 of
# the image width to the left; 5 cm along +x moved it 0.0478 of the image height up (288 px).
SHIFT_METRES_PER_IMAGE = (0.05 / 0.0565, 0.05 / 0.0478)  # (per image width in x, per image height in y)
ZOOM_MAPPINGS = ("measured", "paper")


class ProgramRealiseError(SimError):
    """A program the cell cannot realise; the message names the factor, op and field."""


# -- distractor shapes: parts at the shape's own size (metres), "body" parts take the op's colour --
def _cyl(r: float, h: float, z: float, color: Any = "body") -> dict[str, Any]:
    return {"shape": "cylinder", "size": [r, h], "color": color, "offset": [0.0, 0.0, z]}


SHAPES: dict[str, tuple[str, list[dict[str, Any]]]] = {
    # name: (its own size class, parts); colour "body" = the op's colour, ("body", f) = it times f
    "trash_can": ("large", [_cyl(0.09, 0.3, 0.15), _cyl(0.095, 0.02, 0.3, ("body", 0.9))]),
    "laptop": ("large", [
        {"shape": "box", "size": [0.055, 0.085, 0.007], "color": "body", "offset": [0.015, 0, 0.007]},
        {"shape": "box", "size": [0.005, 0.085, 0.065], "color": "body", "offset": [-0.06, 0, 0.065], "euler": [0, -0.3, 0]},
        {"shape": "box", "size": [0.002, 0.078, 0.058], "color": [0.2, 0.45, 0.9], "offset": [-0.053, 0, 0.066],
         "euler": [0, -0.3, 0]}]),
    "candle": ("small", [_cyl(0.03, 0.1, 0.05), _cyl(0.002, 0.012, 0.106, [0.1, 0.1, 0.1]),
                         {"shape": "sphere", "size": [0.009], "color": [1.0, 0.6, 0.05], "offset": [0, 0, 0.12]}]),
    "cup": ("small", [_cyl(0.025, 0.06, 0.03), _cyl(0.026, 0.006, 0.057, ("body", 0.63)),
                      _cyl(0.021, 0.002, 0.0605, ("body", 0.93))]),
    "bottle": ("small", [_cyl(0.025, 0.12, 0.06), _cyl(0.011, 0.04, 0.14), _cyl(0.012, 0.012, 0.166, [0.15, 0.15, 0.15])]),
    "box": ("large", [{"shape": "box", "size": [0.07, 0.07, 0.07], "color": "body", "offset": [0, 0, 0.07]}]),
    "ball": ("small", [{"shape": "sphere", "size": [0.035], "color": "body", "offset": [0, 0, 0.035]}]),
    "plant": ("large", [_cyl(0.06, 0.1, 0.05), {"shape": "sphere", "size": [0.085], "color": [0.2, 0.55, 0.2],
                                                "offset": [0, 0, 0.17]}]),
    "book": ("small", [{"shape": "box", "size": [0.07, 0.05, 0.015], "color": "body", "offset": [0, 0, 0.015]}]),
    "disc": ("small", [_cyl(0.035, 0.02, 0.01)]),
    "square": ("small", [{"shape": "box", "size": [0.03, 0.03, 0.03], "color": "body", "offset": [0, 0, 0.03]}]),
    "triangle": ("small", [{"shape": "box", "size": [0.03, 0.03, 0.03], "color": "body", "offset": [0, 0, 0.0424],
                            "euler": [0.7854, 0, 0]}]),  # a ridge: the cube on an edge
}
SIZE_SCALE = {("small", "large"): 2.0, ("large", "small"): 0.5}
# the person of the default file (sim/data/factors.toml, factor "person"); parts 2-4 are the shirt
_SKIN, _HAIR, _LEGS = [0.9, 0.7, 0.55], [0.25, 0.15, 0.08], [0.15, 0.2, 0.4]
PERSON = [
    {"shape": "box", "size": [0.07, 0.07, 0.42], "color": _LEGS, "offset": [0, 0.1, 0.42]},
    {"shape": "box", "size": [0.07, 0.07, 0.42], "color": _LEGS, "offset": [0, -0.1, 0.42]},
    {"shape": "box", "size": [0.12, 0.2, 0.3], "color": "body", "offset": [0, 0, 1.14]},
    {"shape": "capsule", "size": [0.045, 0.5], "color": "body", "offset": [0.12, 0.25, 1.1], "euler": [0, -0.5, 0]},
    {"shape": "capsule", "size": [0.045, 0.5], "color": "body", "offset": [0.12, -0.25, 1.1], "euler": [0, -0.5, 0]},
    {"shape": "sphere", "size": [0.05], "color": _SKIN, "offset": [0.3, 0.25, 0.88]},
    {"shape": "sphere", "size": [0.05], "color": _SKIN, "offset": [0.3, -0.25, 0.88]},
    {"shape": "sphere", "size": [0.11], "color": _SKIN, "offset": [0, 0, 1.58]},
    {"shape": "sphere", "size": [0.112], "color": _HAIR, "offset": [-0.02, 0, 1.61]}]
PERSON_SHIRT = (0.85, 0.3, 0.15)
EDGE_OF = {"left": "right", "right": "left", "behind": "back", "front": "front"}  # image side -> cell edge


# -- the mapping --------------------------------------------------------------------------------
def zoom_to_offset(zoom: float, mapping: str = "measured") -> float:
    """The table height offset (metres) that realises a zoom about the table (module docstring)."""
    if mapping == "paper":
        return round(PAPER_OFFSET * math.log(zoom) / math.log(PAPER_ZOOM), 4)
    offs, zooms = zip(*ZOOM_CALIBRATION)
    if not zooms[0] <= zoom <= zooms[-1]:
        raise ValueError(f"zoom {zoom:g} is outside the calibrated range [{zooms[0]:g}, {zooms[-1]:g}]")
    return round(float(np.interp(zoom, zooms, offs)), 4)


def realise_program(program: Program | list, name: str, scene: SceneSpec | None = None,
                    zoom_mapping: str = "measured", description: str | None = None) -> dict[str, Any]:
    """The ``[[factor]]`` table (a dict in the realisation file's schema) of ``program``."""
    if zoom_mapping not in ZOOM_MAPPINGS:
        raise ProgramRealiseError(f"zoom_mapping must be one of {', '.join(ZOOM_MAPPINGS)}, got {zoom_mapping!r}")
    scene = scene or load_realisations(None).scene
    try:
        prog = program if isinstance(program, Program) else Program.from_json(program)
    except ProgramError as exc:
        raise ProgramRealiseError(f"factor {name!r}: {exc}") from None
    table: dict[str, Any] = {"name": name, "description": description or prog.describe()}
    for i, op in enumerate(prog.ops):
        where = f"factor {name!r}: op #{i} {op.name!r}"
        j = op.to_json()
        if op.name == "relight":
            table["light"] = _light(j)
        elif op.name == "resurface":
            surface = j.get("surface", "mat")
            look = _surface(j, scene, where)
            if surface == "table":
                table["table"] = {**table.get("table", {}), **look}
            else:
                table[surface] = look
        elif op.name in ("add_object", "add_person"):
            table.setdefault("distractor", []).append(_distractor(op, j, scene, where))
        elif op.name == "geometry":
            _geometry(table, j, zoom_mapping, where)
        elif op.name == "camera":
            if j.get("haze"):
                raise ProgramRealiseError(f"{where}: field 'haze' has no realisation in the cell (no fog in TinyRenderer)")
            effects = {k: float(j[k]) for k in ("blur", "noise", "exposure", "occlusion") if k in j}
            cams = table.setdefault("camera", {})
            for cam in (op.cameras or CAMERA_NAMES):
                if cam not in CAMERA_NAMES:
                    raise ProgramRealiseError(f"{where}: field 'cameras': the cell has no camera {cam!r}")
                cams[cam] = {**cams.get(cam, {}), **effects}
        else:
            raise ProgramRealiseError(f"{where}: the cell has no realisation of op {op.name!r}")
    return table


def _rgb01(color: Any) -> list[float]:
    return [round(v / 255.0, 4) for v in parse_color(color)]


def _light(j: Mapping[str, Any]) -> dict[str, Any]:
    if j.get("color") is not None:
        c = np.asarray(parse_color(j["color"]), np.float64)
        c = c / max(c.max(), 1.0)
        color = 0.3 + 1.5 * c
        base = dict(PAPER_SIDE_LIGHT)
    else:
        color = np.ones(3)
        base = {**NOMINAL_LIGHT}
    if j.get("temperature") is not None:
        color = color * kelvin_gains(float(j["temperature"]))
    i = float(j.get("intensity", 1.0))
    out: dict[str, Any] = {"color": [round(float(v), 4) for v in np.clip(color, 0.0, 3.0)]}
    if "direction" in base:
        out["direction"] = base["direction"]
    for k in ("ambient", "diffuse", "specular"):
        out[k] = round(float(np.clip(base[k] * i, 0.0, 2.0)), 4)
    return out


def _surface(j: Mapping[str, Any], scene: SceneSpec, where: str) -> dict[str, Any]:
    pattern = j.get("pattern", "solid")
    if pattern == "image":
        raise ProgramRealiseError(f"{where}: field 'texture' (an image pattern) has no realisation in the cell")
    if pattern == "solid":
        return {"color": _rgb01(j["color"])}
    width = {"mat": scene.mat_size[1], "table": scene.table_size[1], "floor": FLOOR_WIDTH}[j.get("surface", "mat")]
    scale = float(j.get("scale", 0.17)) * width
    return {"pattern": pattern, "colors": [_rgb01(c) for c in j["colors"]], "scale": round(min(max(scale, 0.005), 10.0), 4)}


def _parts(parts: Iterable[Mapping[str, Any]], color: list[float], scale: float) -> list[dict[str, Any]]:
    out = []
    for p in parts:
        q = {k: v for k, v in p.items()}
        c = q["color"]
        if c == "body":
            q["color"] = list(color)
        elif isinstance(c, tuple):
            q["color"] = [round(min(1.0, v * c[1]), 4) for v in color]
        q["size"] = [round(v * scale, 4) for v in q["size"]]
        q["offset"] = [round(v * scale, 4) for v in q["offset"]]
        out.append(q)
    return out


def _distractor(op: Any, j: Mapping[str, Any], scene: SceneSpec, where: str) -> dict[str, Any]:
    count = int(j.get("count", 1))
    placement = j.get("placement", "auto")
    if op.name == "add_person":
        color = _rgb01(j["color"]) if j.get("color") is not None else list(PERSON_SHIRT)
        side = EDGE_OF.get(placement, "back")
        edges = [side] if count == 1 else sorted({side, "back"} | ({"left", "right"} if side == "back" else set()))
        return {"name": "person", "region": "beside_table", "count": count, "edges": edges, "distance": [0.06, 0.12],
                "along": [-0.42, 0.42], "face_table": True, "yaw": [-0.3, 0.3], "parts": _parts(PERSON, color, 1.0)}
    shape = op.sprite() if op.shape == "sprite" else op.shape
    if shape not in SHAPES:
        raise ProgramRealiseError(f"{where}: field 'target_object': no cell shape for sprite {shape!r} "
                                  f"(shapes: {', '.join(SHAPES)})")
    own, parts = SHAPES[shape]
    size = op.resolved_size()
    color = j.get("color") if j.get("color") is not None else manifest().get(shape, {}).get("default_color", "grey")
    scale = SIZE_SCALE.get((own, size), 1.0)
    d: dict[str, Any] = {"name": (j.get("target_object") or shape).replace("_", " "), "count": count,
                         "parts": _parts(parts, _rgb01(color), scale)}
    if placement == "on_mat" or (placement == "auto" and size == "small"):
        d["region"] = "on_mat"
        return d
    d["region"] = "mat_edge"
    d["edges"] = {"auto": ["left", "right", "back"], "mat_edge": ["left", "right", "back", "front"]}.get(
        placement, [EDGE_OF.get(placement, "back")])
    radius = max(math.hypot(p["offset"][0], p["offset"][1]) + _own_radius(p) for p in d["parts"])
    lo, hi = (0.0, 0.04) if size == "large" else (0.5 * radius, radius)
    # a large body at a short edge reaches over the mat enough to stand on the table (as the laptop)
    need = max(scene.mat_size[k] / 2 + 2 * radius - scene.table_size[k] / 2 + 0.005
               for k in [0 if e in ("front", "back") else 1 for e in d["edges"]])
    lo = max(lo, need)
    hi = max(hi, lo + 0.02)
    if hi >= 2 * radius:
        raise ProgramRealiseError(f"{where}: field 'size': a {size} {shape} ({radius:.3f} m) does not fit at "
                                  f"the {', '.join(d['edges'])} edge(s) of the mat on the table")
    d["overhang"] = [round(lo, 4), round(hi, 4)]
    return d


def _own_radius(p: Mapping[str, Any]) -> float:
    s = p["size"]
    if p["shape"] == "box":
        return math.hypot(s[0], s[1])
    return s[0]


def _geometry(table: dict[str, Any], j: Mapping[str, Any], mapping: str, where: str) -> None:
    if float(j.get("rotate", 0.0)):
        raise ProgramRealiseError(f"{where}: field 'rotate' has no realisation in the cell (its cameras do not roll)")
    zoom = float(j.get("zoom", 1.0))
    cams = table.setdefault("camera", {})
    if zoom != 1.0:
        if j.get("center", "table") == "table":
            try:
                off = zoom_to_offset(zoom, mapping)
            except ValueError as exc:
                raise ProgramRealiseError(f"{where}: field 'zoom': {exc}") from None
            t = table.setdefault("table", {})
            t["height_offset"] = round(t.get("height_offset", 0.0) + off, 4)
        else:  # about the image centre: a narrower (zoom > 1) or wider field of view
            for cam, fov in (("overhead", OVERHEAD_FOV), ("wrist", WRIST_FOV)):
                if j.get("cameras") and cam not in j["cameras"]:
                    continue
                half = math.radians(fov / 2)
                scale = 2 * math.atan(math.tan(half) / zoom) / math.radians(fov)
                cams.setdefault(cam, {})["fov_scale"] = round(scale, 4)
    dx, dy = (float(v) for v in j.get("shift", (0.0, 0.0)))
    if dx or dy:  # the scene moves right / down in the image: the overhead camera moves to -y / -x
        offset = [round(-dy * SHIFT_METRES_PER_IMAGE[1], 4), round(-dx * SHIFT_METRES_PER_IMAGE[0], 4), 0.0]
        cams.setdefault("overhead", {}).update(eye_offset=offset, target_offset=offset)
    if not cams:
        del table["camera"]


# -- the realisation file -------------------------------------------------------------------------
def toml_value(v: Any) -> str:
    """A TOML value: strings (JSON escapes are TOML's), numbers, booleans, lists, inline tables."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ProgramRealiseError(f"a realisation value must be finite, got {v!r}")
        return repr(round(v, 6))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise ProgramRealiseError(f"cannot write {type(v).__name__} {v!r} to a realisation file")


def factor_toml(table: Mapping[str, Any]) -> str:
    """One ``[[factor]]`` table (and its ``[[factor.distractor]]`` tables) as TOML text."""
    lines = ["[[factor]]"]
    for k, v in table.items():
        if k != "distractor":
            lines.append(f"{k} = {toml_value(v)}")
    for d in table.get("distractor", []):
        lines.append("[[factor.distractor]]")
        lines += [f"{k} = {toml_value(v)}" for k, v in d.items()]
    return "\n".join(lines) + "\n"


def base_text(path: str | Path | None = None) -> str:
    """The ``[scene]`` and ``[[object]]`` tables of a realisation file (default: the cell's own),
    verbatim: everything before its first ``[[factor]]`` table and the comments just above it."""
    text = (Path(path).read_text() if path is not None else
            resources.files("roboart.sim").joinpath("data/factors.toml").read_text())
    lines = text.splitlines()
    cut = next((i for i, ln in enumerate(lines) if ln.strip() == "[[factor]]"), len(lines))
    while cut > 0 and (lines[cut - 1].startswith("#") or not lines[cut - 1].strip()):
        cut -= 1
    return "\n".join(lines[:cut]) + "\n"


def realisation_toml(programs: Mapping[str, Program | list], zoom_mapping: str = "measured",
                     base: str | Path | None = None, header: str = "") -> str:
    """A whole realisation file: ``base``'s scene and objects, then one factor per program."""
    scene = load_realisations(base).scene
    parts = [base_text(base)]
    parts.append("\n# --- factors realised from edit programs (roboart.sim.program_realise) "
                 + "-" * 20 + "\n" + "".join(f"# {ln}\n" for ln in header.splitlines()))
    for name, prog in programs.items():
        table = realise_program(prog, name, scene, zoom_mapping)
        program_json = (prog if not isinstance(prog, Program) else prog.to_json())
        parts.append(f"\n# program: {json.dumps(program_json, sort_keys=True)}\n" + factor_toml(table))
    return "".join(parts)


def as_written(v: Any) -> Any:
    """A realisation value as the file holds it (``toml_value``'s checks and 6-decimal floats), so
    that a library built in memory equals the one its written file loads."""
    if isinstance(v, bool) or isinstance(v, (int, str)):
        return v
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ProgramRealiseError(f"a realisation value must be finite, got {v!r}")
        return round(v, 6)
    if isinstance(v, (list, tuple)):
        return [as_written(x) for x in v]
    if isinstance(v, Mapping):
        return {k: as_written(x) for k, x in v.items()}
    raise ProgramRealiseError(f"cannot write {type(v).__name__} {v!r} to a realisation file")


def realisation_library(programs: Mapping[str, Program | list], zoom_mapping: str = "measured",
                        base: str | Path | None = None, source: str = "<programs>") -> RealisationLibrary:
    """``base``'s scene and objects with one factor per program, built from the programs directly
    (no file written or read back) and validated as a realisation file is."""
    p = default_realisations_path() if base is None else Path(base)
    tables = read_toml(p, "realisation file", ProgramRealiseError, str(p))
    scene = library_from_dict({k: v for k, v in tables.items() if k != "factor"}, source).scene
    factors = [as_written(realise_program(prog, name, scene, zoom_mapping)) for name, prog in programs.items()]
    return library_from_dict({"scene": tables.get("scene"), "object": tables.get("object"), "factor": factors}, source)


def write_realisations(path: str | Path, programs: Mapping[str, Program | list], zoom_mapping: str = "measured",
                       base: str | Path | None = None, header: str = "") -> RealisationLibrary:
    """Write the realisation file of ``programs`` to ``path`` and return it loaded (validated)."""
    lib = realisation_library(programs, zoom_mapping, base, str(path))  # validated before anything is written
    text = realisation_toml(programs, zoom_mapping, base, header)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(p)
    return lib


def placement_failure(lib: RealisationLibrary, name: str, seeds: Iterable[int]) -> str | None:
    """Why the distractors of factor ``name`` cannot be placed on one of ``seeds`` (None: they can);
    a rollout would stop there, so a measurement checks every seed first."""
    from .placement import place_distractors, sample_layout

    real = lib[name]
    for s in seeds:
        try:
            place_distractors(lib, real, sample_layout(lib, int(s)), int(s))
        except SimError as exc:
            return f"seed {s}: {exc}"
    return None

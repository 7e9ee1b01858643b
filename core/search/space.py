"""The program space a search moves in: how each op's parameters step to a neighbouring program,
how two programs combine, and how a program is drawn at random (the baseline a search is measured
against draws from this same space).

Neighbours of a program change **one parameter of one op** by one step:

| op | parameter | step |
|---|---|---|
| relight | ``color`` | hue +-``hue_step`` degrees (an achromatic colour: value +-``value_step``) |
| relight | ``intensity`` (unset: 1) | x or / ``intensity_factor``, inside ``intensity_range`` |
| relight | ``temperature`` (when set) | +-``temperature_step`` K, inside ``temperature_range`` |
| resurface | ``color`` / ``colors[0]`` | as relight's colour |
| resurface | ``surface`` | each other of ``surfaces`` |
| resurface | ``pattern`` | each other of ``patterns`` (solid <-> a pattern in the colour and white) |
| resurface | ``scale`` (a pattern) | x or / ``scale_factor``, inside ``scale_range`` |
| add_object | ``target_object`` | each other of ``objects`` |
| add_object | ``color`` | as relight's (unset: from the sprite's own colour) |
| add_object | ``size`` | large <-> small |
| add_object | ``count`` | +-1 inside ``count_range`` |
| add_object | ``placement`` | each other of ``placements`` |
| add_person | ``count`` | +-1 inside ``people_range`` |
| add_person | ``color`` (the shirt) | as relight's |
| add_person | ``placement`` | each other of ``person_placements`` |
| geometry | ``zoom`` | +-``zoom_step`` inside ``zoom_range`` (never exactly 1 when nothing else moves) |
| geometry | ``shift`` x / y | +-``shift_step`` inside +-``shift_limit`` |
| camera | ``blur``, ``noise``, ``occlusion`` | +-``blur_step`` / ``noise_step`` / ``occlusion_step``, inside their ranges |
| camera | ``exposure`` | x or / ``exposure_factor`` inside ``exposure_range`` |

A relight region, a geometry rotation, a resurface texture image and camera haze are kept as they
are (the sim cell cannot realise the last three: ``sim/program_realise.py``).

**Combination** of programs A and B: A's ops, then each of B's ops whose kind A lacks (a second
distractor, ``add_object``, is always added unless it is the same op), ordered by kind as a scene
forms an image (surfaces, objects, people, geometry, light, camera); at most ``max_ops`` ops.

**Random programs** (``random_program``): 1 to ``random_max_ops`` distinct op kinds of ``kinds``, each with its
parameters drawn uniformly from the grids and choices above (colours from ``palette``).

Colours stepped in hue are written ``"#rrggbb"``. Every program made here is built through the
ops' own constructors, so it is valid by construction; ``key`` (the canonical JSON) dedupes them.
"""
from __future__ import annotations

import colorsys
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import schema
from ..editors.colors import parse_color
from ..editors.sprites import manifest
from ..errors import RoboartError
from ..programs import OPS, Op, Program, ProgramError
from ..programs.objects import PLACEMENTS
from ..programs.resurface import SURFACES
from ..schema.space import MAX_GRID, MIN_FACTOR_STEP, SpaceFile
from ..tomlfile import read_toml

KIND_ORDER = ("resurface", "add_object", "add_person", "geometry", "relight", "camera")
STACKABLE = ("add_object",)  # kinds a combination may hold twice (two different distractors)


class SearchError(RoboartError, ValueError):
    """A bad search setting; the message names the field."""


def key(program: Program) -> str:
    """The canonical JSON of a program: equal programs, equal keys (the dedupe key)."""
    return json.dumps(program.to_json(), sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True)
class Proposal:
    """A program and how it was made: ``kind`` "mutation" (``change`` names the step) or "combination"."""

    program: Program
    kind: str
    change: str


@dataclass(frozen=True)
class ProgramSpace:
    """The steps and ranges of every op's parameters (the module docstring lists them)."""

    hue_step: float = 30.0
    value_step: float = 0.35
    intensity_factor: float = 0.7
    intensity_range: tuple[float, float] = (0.2, 2.5)
    temperature_step: float = 1000.0
    temperature_range: tuple[float, float] = (2000.0, 10000.0)
    surfaces: tuple[str, ...] = SURFACES
    patterns: tuple[str, ...] = ("solid", "checker", "stripes")
    scale_factor: float = 1.5
    scale_range: tuple[float, float] = (0.05, 0.6)
    objects: tuple[str, ...] = ("cup", "candle", "box", "ball", "bottle", "book", "trash can", "laptop", "plant")
    placements: tuple[str, ...] = tuple(p for p in PLACEMENTS if p != "auto")
    count_range: tuple[int, int] = (1, 4)
    people_range: tuple[int, int] = (1, 3)
    person_placements: tuple[str, ...] = ("behind", "left", "right")
    zoom_step: float = 0.05
    zoom_range: tuple[float, float] = (0.8, 1.25)
    shift_step: float = 0.05
    shift_limit: float = 0.15
    blur_step: float = 0.6
    blur_range: tuple[float, float] = (0.0, 3.0)
    noise_step: float = 6.0
    noise_range: tuple[float, float] = (0.0, 30.0)
    exposure_factor: float = 1.4
    exposure_range: tuple[float, float] = (0.4, 2.5)
    occlusion_step: float = 0.1
    occlusion_range: tuple[float, float] = (0.0, 0.4)
    palette: tuple[str, ...] = ("red", "green", "blue", "yellow", "orange", "purple", "cyan", "magenta",
                                "white", "black", "grey", "brown")
    max_ops: int = 3
    random_max_ops: int = 2
    kinds: tuple[str, ...] = KIND_ORDER  # the op kinds random programs draw from

    @classmethod
    def from_dict(cls, raw: dict[str, Any], where: str = "search space") -> "ProgramSpace":
        """A space from plain data (a TOML table, search.json's ``space``), checked against
        ``core/schema/space.py`` (unknown fields, types, bounds: one line naming the field)."""
        table = schema.decode(raw, SpaceFile, SearchError, "field", where)
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in schema.given(table).items()})

    @classmethod
    def load(cls, path: str | Path) -> "ProgramSpace":
        """A space from a TOML file of ProgramSpace fields (``roboart search --space``)."""
        return cls.from_dict(read_toml(path, "search space", SearchError), where=f"{path}")

    def __post_init__(self) -> None:
        values = {f.name: list(v) if isinstance(v, tuple) else v for f in fields(self) for v in [getattr(self, f.name)]}
        schema.decode(values, SpaceFile, SearchError, "search space field")  # types and bounds, declared once
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
            if f.name.endswith("_range") and v[0] > v[1]:
                raise SearchError(f"search space field {f.name!r} must be [low, high] numbers with low <= high, "
                                  f"got {list(v)!r}")
        for name in ("intensity_factor", "scale_factor", "exposure_factor"):
            f = getattr(self, name)
            if max(f, 1 / f) < MIN_FACTOR_STEP:  # 1.0000000000000002 would step ~10^16 times to leave its range
                raise SearchError(f"search space field {name!r} must differ from 1 by at least "
                                  f"{MIN_FACTOR_STEP - 1:.0%} (x or / it is one step), got {f!r}")
        for step, rng_ in (("temperature_step", "temperature_range"), ("zoom_step", "zoom_range"),
                           ("blur_step", "blur_range"), ("noise_step", "noise_range"),
                           ("occlusion_step", "occlusion_range"), ("shift_step", None)):
            lo, hi = getattr(self, rng_) if rng_ else (-self.shift_limit, self.shift_limit)
            if (hi - lo) / getattr(self, step) > MAX_GRID:
                raise SearchError(f"search space field {step!r} makes more than {MAX_GRID} steps across "
                                  f"{rng_ or 'shift_limit'!r}; take a larger step")
        for name, allowed in (("surfaces", SURFACES), ("placements", PLACEMENTS),
                              ("person_placements", PLACEMENTS), ("patterns", ("solid", "checker", "stripes", "noise"))):
            bad = [x for x in getattr(self, name) if x not in allowed]
            if bad:
                raise SearchError(f"search space field {name!r}: unknown {bad}; expected some of {', '.join(allowed)}")
        for c in self.palette:
            _rgb(c, "search space field 'palette'")
        bad = [k for k in self.kinds if k not in KIND_ORDER]
        if bad or len(set(self.kinds)) != len(self.kinds):
            raise SearchError(f"search space field 'kinds' must be distinct op kinds of {', '.join(KIND_ORDER)}, "
                              f"got {list(self.kinds)}")
        if self.random_max_ops > len(self.kinds):
            raise SearchError(f"search space field 'random_max_ops' ({self.random_max_ops}) exceeds the "
                              f"{len(self.kinds)} op kind(s) of 'kinds'")

    # -- neighbours ---------------------------------------------------------------------------
    def neighbours(self, program: Program) -> list[Proposal]:
        """Every program one parameter step away (module docstring), in a fixed order, deduped."""
        out, seen = [], {key(program)}
        for i, op in enumerate(program.ops):
            for change, new_op in self._op_steps(op):
                prog = Program(program.ops[:i] + (new_op,) + program.ops[i + 1:])
                k = key(prog)
                if k not in seen:
                    seen.add(k)
                    out.append(Proposal(prog, "mutation", f"op #{i} {op.name}: {change}"))
        return out

    def mutate(self, program: Program, rng: np.random.Generator, n: int) -> list[Proposal]:
        """``n`` distinct neighbours drawn without replacement (seeded by ``rng``)."""
        nbrs = self.neighbours(program)
        if n >= len(nbrs):
            order = rng.permutation(len(nbrs))
        else:
            order = rng.choice(len(nbrs), size=n, replace=False)
        return [nbrs[int(i)] for i in order]

    def _op_steps(self, op: Op) -> list[tuple[str, Op]]:
        steps: list[tuple[str, dict[str, Any]]] = []
        j = op.to_json()
        if op.name == "relight":
            steps += self._color_steps("color", j.get("color"))
            # an unset intensity is the nominal 1 (a coloured light then gets dimmer or brighter)
            steps += self._factor_steps("intensity", j.get("intensity", 1.0), self.intensity_factor, self.intensity_range)
            if j.get("temperature") is not None:
                steps += self._add_steps("temperature", j["temperature"], self.temperature_step, self.temperature_range)
        elif op.name == "resurface":
            pattern = j.get("pattern", "solid")
            if pattern == "solid":
                steps += self._color_steps("color", j.get("color"))
            elif pattern != "image":
                for change, c in self._color_steps("colors[0]", j["colors"][0]):
                    steps.append((change, {"colors": [c["colors[0]"], j["colors"][1]]}))
                steps += self._factor_steps("scale", j.get("scale", 0.17), self.scale_factor, self.scale_range)
            for s in self.surfaces:
                if s != j.get("surface", "mat"):
                    steps.append((f"surface -> {s}", {"surface": s}))
            if pattern != "image":
                base = j.get("color") if pattern == "solid" else j["colors"][0]
                for p in self.patterns:
                    if p == pattern:
                        continue
                    if p == "solid":
                        steps.append(("pattern -> solid", {"pattern": "solid", "color": base, "colors": [], "scale": 0.17}))
                    else:
                        steps.append((f"pattern -> {p}", {"pattern": p, "color": None, "colors": [base, "white"]}))
        elif op.name in ("add_object", "add_person"):
            person = op.name == "add_person"
            color = j.get("color")
            if color is None:
                sprite = "person" if person else (op.sprite() if op.shape == "sprite" else None)  # type: ignore[attr-defined]
                color = manifest().get(sprite or "", {}).get("default_color", "grey")
            steps += [(c, d) for c, d in self._color_steps("color", color)]
            lo, hi = self.people_range if person else self.count_range
            for d in (-1, 1):
                n = j.get("count", 1) + d
                if lo <= n <= hi:
                    steps.append((f"count {j.get('count', 1)} -> {n}", {"count": n}))
            placements = self.person_placements if person else self.placements
            for p in placements:
                if p != j.get("placement", "auto"):
                    steps.append((f"placement -> {p}", {"placement": p}))
            if not person:
                for o in self.objects:
                    if o != j.get("target_object"):
                        steps.append((f"object -> {o}", {"target_object": o, "shape": "sprite"}))
                size = op.resolved_size()  # type: ignore[attr-defined]
                other = "small" if size == "large" else "large"
                steps.append((f"size {size} -> {other}", {"size": other}))
        elif op.name == "geometry":
            zoom = float(j.get("zoom", 1.0))
            steps += self._add_steps("zoom", zoom, self.zoom_step, self.zoom_range)
            shift = list(j.get("shift", [0.0, 0.0]))
            for axis in (0, 1):
                for d in (-1, 1):
                    v = round(shift[axis] + d * self.shift_step, 4)
                    if abs(v) <= self.shift_limit + 1e-9:
                        new = list(shift)
                        new[axis] = v
                        steps.append((f"shift {'xy'[axis]} {shift[axis]:g} -> {v:g}", {"shift": new}))
        elif op.name == "camera":
            for name, step, rng_ in (("blur", self.blur_step, self.blur_range), ("noise", self.noise_step, self.noise_range),
                                     ("occlusion", self.occlusion_step, self.occlusion_range)):
                steps += self._add_steps(name, float(j.get(name, 0.0)), step, rng_)
            steps += self._factor_steps("exposure", float(j.get("exposure", 1.0)), self.exposure_factor, self.exposure_range)
        out = []
        for change, update in steps:
            new = _rebuild(op, {**j, **update})
            if new is not None:
                out.append((change, new))
        return out

    def _color_steps(self, name: str, color: Any) -> list[tuple[str, dict[str, Any]]]:
        if color is None:
            return []
        r, g, b = (v / 255.0 for v in _rgb(color, name))
        h, s, v = colorsys.rgb_to_hsv(r, g, b)
        out = []
        if s < 0.15:  # white, grey, black: no hue to turn; lighter or darker instead
            for d in (-1, 1):
                nv = float(np.clip(v + d * self.value_step, 0.08, 0.97))
                if abs(nv - v) > 1e-3:
                    out.append((f"{name} {_label(color)} -> {'lighter' if d > 0 else 'darker'}",
                                {name: _hex(colorsys.hsv_to_rgb(h, s, nv))}))
            return out
        for d in (-1, 1):
            nh = (h + d * self.hue_step / 360.0) % 1.0
            out.append((f"{name} {_label(color)} hue {d * self.hue_step:+g} deg", {name: _hex(colorsys.hsv_to_rgb(nh, s, v))}))
        return out

    @staticmethod
    def _factor_steps(name: str, v: float, factor: float, bounds: tuple[float, float]) -> list[tuple[str, dict[str, Any]]]:
        out = []
        for f in (factor, 1.0 / factor):
            nv = round(float(np.clip(v * f, *bounds)), 4)
            if abs(nv - v) > 1e-6:
                out.append((f"{name} {v:g} -> {nv:g}", {name: nv}))
        return out

    @staticmethod
    def _add_steps(name: str, v: float, step: float, bounds: tuple[float, float]) -> list[tuple[str, dict[str, Any]]]:
        out = []
        for d in (-1, 1):
            nv = round(float(np.clip(v + d * step, *bounds)), 4)
            if abs(nv - v) > 1e-6:
                out.append((f"{name} {v:g} -> {nv:g}", {name: nv}))
        return out

    # -- combination --------------------------------------------------------------------------
    def combine(self, a: Program, b: Program) -> Program | None:
        """A's ops plus B's of kinds A lacks, in kind order; None if nothing new or over ``max_ops``."""
        ops = list(a.ops)
        kinds = {op.name for op in ops}
        have = {json.dumps(op.to_json(), sort_keys=True) for op in ops}
        added = False
        for op in b.ops:
            if json.dumps(op.to_json(), sort_keys=True) in have:
                continue
            if op.name in kinds and op.name not in STACKABLE:
                continue
            ops.append(op)
            kinds.add(op.name)
            added = True
        if not added or len(ops) > self.max_ops:
            return None
        order = {k: i for i, k in enumerate(KIND_ORDER)}
        ops.sort(key=lambda op: order.get(op.name, len(order)))  # stable: A's before B's within a kind
        return Program(tuple(ops))

    # -- random draws -------------------------------------------------------------------------
    def random_program(self, rng: np.random.Generator) -> Program:
        """1 to ``random_max_ops`` distinct op kinds, parameters uniform over the space."""
        n = int(rng.integers(1, self.random_max_ops + 1))
        kinds = [self.kinds[int(i)] for i in rng.choice(len(self.kinds), size=n, replace=False)]
        ops = [self._random_op(kind, rng) for kind in kinds]
        order = {k: i for i, k in enumerate(KIND_ORDER)}
        return Program(tuple(sorted(ops, key=lambda op: order[op.name])))

    def _random_op(self, kind: str, rng: np.random.Generator) -> Op:
        def pick(seq: Sequence[Any]) -> Any:
            return seq[int(rng.integers(len(seq)))]

        def grid(lo: float, hi: float, step: float) -> float:
            return round(float(pick(np.arange(lo, hi + 1e-9, step))), 4)

        color = pick(self.palette)
        if kind == "relight":
            which = pick(("color", "intensity", "temperature"))
            if which == "color":
                raw: dict[str, Any] = {"color": color}
            elif which == "intensity":
                lo, hi = self.intensity_range
                raw = {"intensity": pick([v for v in _geometric(lo, hi, self.intensity_factor) if abs(v - 1) > 0.05])}
            else:
                raw = {"temperature": grid(*self.temperature_range, self.temperature_step),
                       "intensity": pick([v for v in _geometric(*self.intensity_range, self.intensity_factor)])}
        elif kind == "resurface":
            pattern = pick(self.patterns)
            raw = {"surface": pick(self.surfaces), "pattern": pattern}
            if pattern == "solid":
                raw["color"] = color
            else:
                raw["colors"] = [color, pick([c for c in self.palette if c != color])]
                raw["scale"] = pick(_geometric(*self.scale_range, self.scale_factor))
        elif kind == "add_object":
            raw = {"target_object": pick(self.objects), "size": pick(("large", "small")),
                   "count": int(rng.integers(self.count_range[0], self.count_range[1] + 1)),
                   "placement": pick(self.placements)}
            if rng.random() < 0.5:
                raw["color"] = color
        elif kind == "add_person":
            raw = {"count": int(rng.integers(self.people_range[0], self.people_range[1] + 1)),
                   "placement": pick(self.person_placements)}
            if rng.random() < 0.5:
                raw["color"] = color
        elif kind == "geometry":
            zooms = [v for v in np.arange(self.zoom_range[0], self.zoom_range[1] + 1e-9, self.zoom_step)
                     if abs(v - 1.0) > 1e-6]
            raw = {"zoom": round(float(pick(zooms)), 4)}
            if rng.random() < 0.5:
                shifts = np.arange(-self.shift_limit, self.shift_limit + 1e-9, self.shift_step)
                raw["shift"] = [round(float(pick(shifts)), 4), round(float(pick(shifts)), 4)]
        else:
            params = {"blur": grid(self.blur_step, self.blur_range[1], self.blur_step),
                      "noise": grid(self.noise_step, self.noise_range[1], self.noise_step),
                      "occlusion": grid(self.occlusion_step, self.occlusion_range[1], self.occlusion_step),
                      "exposure": pick([v for v in _geometric(*self.exposure_range, self.exposure_factor)
                                        if abs(v - 1) > 0.05])}
            names = list(params)
            chosen = [names[int(i)] for i in rng.choice(len(names), size=int(rng.integers(1, 3)), replace=False)]
            raw = {k: params[k] for k in chosen}
        op = _rebuild(OPS.get(kind), raw)
        if op is None:  # every draw above is inside the ops' ranges; a narrowed space may not be
            raise SearchError(f"search space: a random {kind} op {raw} is not a valid op; widen its ranges")
        return op


def _rebuild(op_or_cls: Any, raw: dict[str, Any]) -> Op | None:
    """The op of ``raw`` (JSON fields), or None if those values are not a valid op."""
    cls = op_or_cls if isinstance(op_or_cls, type) else type(op_or_cls)
    raw = {k: v for k, v in raw.items() if k != "op" and v is not None and not (k == "colors" and v == [])}
    try:
        return cls.from_json(raw)
    except (ProgramError, TypeError, ValueError):
        return None


def _geometric(lo: float, hi: float, factor: float) -> list[float]:
    """1 multiplied and divided by ``factor`` while inside [lo, hi] (1 included if inside)."""
    f = factor if factor > 1 else 1.0 / factor
    out = [1.0] if lo <= 1.0 <= hi else []
    v = 1.0
    while v * f <= hi + 1e-9:
        v *= f
        out.append(round(v, 4))
    v = 1.0
    while v / f >= lo - 1e-9:
        v /= f
        out.append(round(v, 4))
    return sorted(x for x in out if lo - 1e-9 <= x <= hi + 1e-9) or [round(lo, 4)]


def _rgb(color: Any, where: str) -> tuple[int, int, int]:
    from ..factors import FactorError
    try:
        return parse_color(color, where)
    except FactorError as exc:
        raise SearchError(str(exc)) from None


def _hex(rgb: Sequence[float]) -> str:
    return "#" + "".join(f"{int(round(float(np.clip(c, 0, 1)) * 255)):02x}" for c in rgb)


def _label(color: Any) -> str:
    return str(color) if not isinstance(color, (list, tuple)) else _hex([c / 255.0 for c in color])


__all__ = ["ProgramSpace", "Proposal", "SearchError", "key", "KIND_ORDER"]

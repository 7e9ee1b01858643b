"""The edit-program contract: an edit is an ordered list of operations, each one small class.

An :class:`Op` is a frozen dataclass of validated parameters that can

* ``apply`` itself to the image being edited (:class:`EditContext`: the current image, the
  camera, the target keypoint, the mat found in the nominal image) drawing its randomness from
  the candidate's generator,
* ``describe`` itself in one line (``relight(intensity 0.5)``), write the text prompt a generative
  editor would get for a camera (``prompt``), and serialise to JSON (``{"op": "relight", ...}``),
* list the critic's ``checks`` of its effect in a candidate (:class:`JudgeContext`), each a
  measured :class:`Check` against a limit.

A :class:`Program` is a tuple of ops. Ops are registered by name in ``OPS`` (entry point group
``roboart.ops``), so that a plugin can add one without touching the parser or the editor.

Ops with ``geometric = True`` move pixels (a zoom, a shift): the critic estimates them first and
judges every other op in the aligned frame. Ops with ``global_ = True`` change every pixel (blur,
noise): the other ops' preservation checks have no untouched pixels left, so only their change
checks run.
"""
from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar, Iterable, Mapping, Sequence

import numpy as np

from ..errors import RoboartError
from ..registry import Registry


class ProgramError(RoboartError, ValueError):
    """A malformed edit program; the message names the op and the field."""


# -- checks ---------------------------------------------------------------------------------------
@dataclass
class Check:
    """One measured number of a critic against its limit (``role``: "change" = the intended edit
    happened; "keep" = something that should not change was preserved)."""

    name: str
    value: float
    limit: float
    higher_is_better: bool
    role: str
    op_index: int | None = None  # which op of the program this check belongs to

    @property
    def passed(self) -> bool:
        if not np.isfinite(self.value):
            return False
        return self.value >= self.limit if self.higher_is_better else self.value <= self.limit

    def to_json(self) -> dict[str, Any]:
        v = float(self.value)
        out = {"name": self.name, "value": round(v, 6) if np.isfinite(v) else None, "limit": float(self.limit),
               "op": ">=" if self.higher_is_better else "<=", "passed": bool(self.passed), "role": self.role}
        if self.op_index is not None:
            out["op_index"] = int(self.op_index)
        return out

    def text(self) -> str:
        op = ">=" if self.higher_is_better else "<="
        mark = "" if self.passed else " FAIL"
        return f"{self.name} {self.value:.3f} {op} {self.limit:g}{mark}"


def amount_checks(what: str, measured: float, asked: str, lo: float, hi: float, role: str = "change") -> list[Check]:
    """A two-sided check of an asked amount: the measured value within [``lo``, ``hi``] (two rows,
    so that every consumer of ``Check`` reads them as before). The label says what was asked and
    what was measured: ``brightness ratio: asked x0.5, measured x0.31 (at least)``."""
    label = f"{what}: asked {asked}, measured {measured:.3g}"
    return [Check(f"{label} (at least)", measured, lo, True, role),
            Check(f"{label} (at most)", measured, hi, False, role)]


def band(asked: float, tolerance: float, floor: float, neutral: float = 1.0) -> tuple[float, float]:
    """[lo, hi] around ``asked``: the asked change from ``neutral`` scaled by 1 -/+ ``tolerance``,
    and at least ``floor`` either side (the measurement's resolution)."""
    change = asked - neutral
    lo, hi = neutral + change * (1 - tolerance), neutral + change * (1 + tolerance)
    lo, hi = min(lo, hi), max(lo, hi)
    return min(lo, asked - floor), max(hi, asked + floor)


# -- contexts -------------------------------------------------------------------------------------
class EditContext:
    """What an op sees while a candidate is made: the image so far, the camera, the keypoint (moved
    by geometric ops), the editor's strength ranges and the nominal image's mat (found once)."""

    def __init__(self, image: np.ndarray, camera: str, keypoint: tuple[float, float] | None,
                 settings: Any, scene: Any) -> None:
        self.image = image  # (H, W, 3) uint8, replaced by each op
        self.original = image
        self.camera = camera
        self.keypoint = keypoint
        self.settings = settings  # the ProceduralEditor: light_strength, mat_strength, sizes, jitter
        self.scene = scene  # lazily finds the mat in the nominal image (procedural._Scene)
        self.warps: list[Any] = []  # geometric ops applied so far (callables on (H, W) masks)
        self.added: list[np.ndarray] = []  # (H, W) bool: pixels covered by objects added so far

    def mat(self):
        """The nominal image's mat, carried through the geometric ops applied so far."""
        mat = self.scene.mat()
        for warp in self.warps:
            mat = warp_mat(mat, warp)
        return mat

    def taken(self) -> np.ndarray:
        """(H, W) bool: pixels the objects added so far cover (later objects avoid them)."""
        h, w = self.image.shape[:2]
        out = np.zeros((h, w), bool)
        for m in self.added:
            out |= m
        return out


class JudgeContext:
    """What an op's checks see: the original aligned by the program's geometric ops, the candidate,
    the critic's limits, and what the program's other ops touch (their pixels are not "kept")."""

    def __init__(self, original: np.ndarray, candidate: np.ndarray, camera: str,
                 keypoint: tuple[float, float] | None, mat: Any, limits: Any, program: "Program",
                 aligned: bool = False) -> None:
        self.original = original  # (H, W, 3) uint8, after the estimated geometric transform
        self.candidate = candidate
        self.camera = camera
        self.keypoint = keypoint  # moved with the estimated transform
        self.mat = mat  # the aligned original's mat or None
        self.limits = limits  # the HeuristicCritic (thresholds)
        self.program = program
        self.aligned = aligned  # a geometric op was estimated: preservation is its match error
        self.cache: dict[str, Any] = {}  # shared by the ops of one candidate (e.g. new-object blobs)

    @property
    def global_change(self) -> bool:
        """Another op changes every pixel (blur, noise, a whole-image light, exposure)."""
        return any(op.global_for(self.camera) for op in self.program.ops)

    def others(self, me: "Op") -> list["Op"]:
        return [op for op in self.program.ops if op is not me]


# -- the op contract ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Op(ABC):
    """Base of every op. Subclasses are frozen dataclasses whose fields are the op's parameters;
    ``cameras`` (empty = all) limits the op to some cameras (e.g. only the overhead camera moved)."""

    name: ClassVar[str] = "op"
    geometric: ClassVar[bool] = False
    kind: ClassVar[str] = "program"  # what this op does, in the paper's words (Program.kind)

    cameras: tuple[str, ...] = field(default=(), kw_only=True)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(_str_list(self.cameras, self.where("cameras"))))
        self.validate()

    def where(self, fieldname: str) -> str:
        return f"op {self.name!r}: field {fieldname!r}"

    def validate(self) -> None:
        """Raise ProgramError naming the field for a bad parameter (and normalise fields)."""

    def applies_to(self, camera: str) -> bool:
        return not self.cameras or camera in self.cameras

    def global_for(self, camera: str) -> bool:
        """Whether this op changes every pixel of ``camera``'s image."""
        return False

    @abstractmethod
    def apply(self, ctx: EditContext, rng: np.random.Generator) -> dict[str, Any]:
        """Replace ``ctx.image`` with the edited image; return what was drawn (JSON-able)."""

    @abstractmethod
    def checks(self, jc: JudgeContext) -> list[Check]:
        """The measured checks of this op's effect in ``jc.candidate`` (at least one "change")."""

    @abstractmethod
    def describe(self) -> str:
        """One line: ``relight(intensity 0.5)``."""

    def prompt(self, camera: str) -> str:
        """The instruction a generative editor gets for this op on ``camera``."""
        return self.describe()

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"op": self.name}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v == f.default or (f.default_factory is not dataclasses.MISSING and v == f.default_factory()):
                continue
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_json(cls, raw: Mapping[str, Any], where: str = "") -> "Op":
        from .. import schema
        names = [f.name for f in dataclasses.fields(cls)]
        schema.known_fields(raw, names + ["op"], ProgramError, f"{where}op {cls.name!r}: field")
        kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in raw.items() if k != "op"}
        try:
            return cls(**kwargs)
        except ProgramError as exc:
            raise ProgramError(f"{where}{exc}") from None


OPS: Registry[type] = Registry("op")


@dataclass(frozen=True)
class Program:
    """An ordered list of ops: applied in order by the editor, judged op by op by the critic."""

    ops: tuple[Op, ...]

    def describe(self) -> str:
        """One line: each op's ``describe()``, and the cameras of an op limited to some
        (``camera(blur 1.5, wrist camera)``)."""
        return " + ".join(_with_cameras(op) for op in self.ops) or "no change"

    def to_json(self) -> list[dict[str, Any]]:
        return [op.to_json() for op in self.ops]

    def for_camera(self, camera: str) -> "Program":
        return Program(tuple(op for op in self.ops if op.applies_to(camera)))

    def prompt(self, camera: str) -> str:
        """A generative editor's prompt for ``camera``: each op's instruction, in order."""
        parts = [op.prompt(camera) for op in self.ops if op.applies_to(camera)]
        if not parts:
            return "Keep the image unchanged."
        parts = [parts[0]] + [p[:1].lower() + p[1:] for p in parts[1:]]
        return " Then ".join(parts) + " Preserve everything else in the image."

    def instruction(self, camera: str | None = None) -> str:
        """A short edit instruction for a critic (appendix B: not the full prompt): each op's first
        sentence, joined."""
        parts = [op.prompt(camera or "overhead").split(". ")[0].rstrip(".") for op in self.ops]
        return "; ".join(parts) or "Keep the image unchanged"

    @property
    def kind(self) -> str:
        """What the program does, in the paper's words: its ops' kind when they share one (lighting,
        background, distractor, person, geometry, camera), "geometry" for a surface recoloured and
        the table moved (appendix A's table height), else "program"."""
        kinds = {op.kind for op in self.ops}
        if len(kinds) == 1:
            return kinds.pop()
        return "geometry" if kinds == {"background", "geometry"} else "program"

    @classmethod
    def from_json(cls, raw: Any, where: str = "") -> "Program":
        """A program from plain data (a factor's ``ops``, a translator's or an API's reply): its shape
        and bounds checked against ``core/schema`` (at most MAX_OPS ops, MAX_PROGRAM_OBJECTS objects
        added, values finite and bounded), then each op by its own class."""
        from .. import schema
        from ..schema.library import OpTable
        if isinstance(raw, tuple):
            raw = list(raw)
        if not isinstance(raw, list) or not raw:
            raise ProgramError(f"{where}an edit program must be a non-empty list of op tables "
                               f"({{op = \"relight\", ...}}), got {schema.short(raw)}")
        if len(raw) > schema.MAX_OPS:
            raise ProgramError(f"{where}an edit program has at most {schema.MAX_OPS} ops, got {len(raw)}")
        ops = []
        for i, r in enumerate(raw):
            if isinstance(r, Op):
                ops.append(r)
                continue
            if not isinstance(r, Mapping) or not isinstance(r.get("op"), str):
                raise ProgramError(f"{where}op #{i}: must be a table with an 'op' name, got {schema.short(r)}")
            schema.decode(r, OpTable, ProgramError, f"{where}op #{i}: field")  # its size, its names
            schema.check_tree(dict(r), ProgramError, f"{where}op #{i}: field")  # finite, bounded values
            try:
                op_cls = OPS.get(r["op"])
            except RoboartError:
                raise ProgramError(f"{where}op #{i}: unknown op {schema.short(r['op'])}; "
                                   f"known: {', '.join(OPS.names())}") from None
            ops.append(op_cls.from_json(r, where=f"{where}op #{i}: "))
        added = sum(int(getattr(op, "count", 0) or 0) for op in ops if op.name in ("add_object", "add_person"))
        if added > schema.MAX_PROGRAM_OBJECTS:
            raise ProgramError(f"{where}the program adds {added} objects and people; at most "
                               f"{schema.MAX_PROGRAM_OBJECTS} fit in one scene")
        return cls(tuple(ops))


# -- helpers shared by the ops --------------------------------------------------------------------
def _with_cameras(op: Op) -> str:
    text = op.describe()
    if not op.cameras or not text.endswith(")"):
        return text
    cams = " and ".join(op.cameras) + (" camera" if len(op.cameras) == 1 else " cameras")
    return text[:-1] + ("" if text.endswith("()") else ", ") + cams + ")"


def warp_mat(mat, warp):
    """The mat with its masks moved by ``warp`` ((H, W) bool -> (H, W) bool)."""
    from ..editors.mat import Mat
    surface = warp(mat.surface)
    extent = warp(mat.extent)
    ys, xs = np.nonzero(extent)
    if not len(ys):
        return Mat(surface, extent, (0, 0, 0, 0), (surface.shape[1] / 2.0, surface.shape[0] / 2.0))
    return Mat(surface, extent, (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
               (float(xs.mean()), float(ys.mean())))


def number(v: Any, where: str, lo: float = -np.inf, hi: float = np.inf, allow_none: bool = False) -> float | None:
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ProgramError(f"{where} must be a number, got {v!r}")
    if not lo <= float(v) <= hi:
        raise ProgramError(f"{where} must be in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def choice(v: Any, where: str, choices: Sequence[str]) -> str:
    if v not in choices:
        raise ProgramError(f"{where} is {v!r}; expected one of {', '.join(choices)}")
    return str(v)


def color_or_none(v: Any, where: str) -> Any:
    """A colour name, #rrggbb or [r, g, b] (validated by parsing it), or None."""
    if v is None:
        return None
    from ..editors.colors import parse_color
    from ..factors import FactorError
    try:
        parse_color(v, where)
    except FactorError as exc:
        raise ProgramError(str(exc)) from None
    return list(v) if isinstance(v, (list, tuple)) else v


def _str_list(v: Any, where: str) -> Iterable[str]:
    if isinstance(v, str):
        v = (v,)
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) and x for x in v):
        raise ProgramError(f"{where} must be a list of camera names, got {v!r}")
    return v


def fmt(v: float) -> str:
    return f"{v:g}"

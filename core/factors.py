"""The factor library: which environment changes to red-team, and how to prompt each camera.

A library file (TOML) lists ``cameras`` and ``[[factor]]`` tables (see ``core/data/factors.toml``,
the paper's twelve factors with appendix A's prompts). A factor IS an edit program
(``Factor.program``, ``core/programs/``), whichever way it is written: ``category`` + ``params``
(the paper's categories, read as their program once, when the library loads:
``core/programs/legacy.py``), or ``ops = [{op = "relight", intensity = 0.5}, {op = "add_object",
target_object = "mug"}]`` (then ``category`` defaults to "program" and ``prompts`` /
``instruction`` default to the program's own text per camera). Nothing downstream reads how it was
written, except the cache identity (``Factor.identity``: the written form, unchanged from earlier
releases, so that stored edits, verdicts and reviews are still found). ``Factor.kind`` names what a
program does (lighting, background, ...) for pages and reports. Prompts may reference a shared
``[templates]`` entry as ``"@name"``; ``<variable>`` placeholders are filled from the factor's
``params`` (``<target color>`` reads ``params.target_color``). A factor may also be written as a
typed prompt, ``prompt = "raise the table by 2 cm"``: it is read by the offline prompt parser
(``core/programs/parser.py``) into its program when the library loads (a prompt it cannot read is
an error naming the factor), and ``Factor.reading`` keeps what was understood, so that ``roboart
run`` and ``roboart factors check`` print it before anything is spent. Errors name the factor and field.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from . import schema
from .errors import RoboartError
from .programs.base import Program
from .schema import library as ls
from .tomlfile import parse_toml, read_toml

CATEGORIES = ("lighting", "background", "distractor", "person", "geometry")  # one-op programs
PROGRAM = "program"  # the category of a factor given by its ops
NOMINAL = "nominal"
PAPER_FACTORS = ("light_red", "light_green", "light_blue", "mat_red", "mat_green", "mat_blue",
                 "trash_can_black", "trash_can_white", "laptop", "candle", "person", "table_height")
_VAR = re.compile(r"<([^<>]+)>")


class FactorError(RoboartError, ValueError):
    """A malformed factor or library; the message names the factor and field."""


def fill_template(text: str, params: Mapping[str, Any], where: str) -> str:
    """Replace ``<name with spaces>`` by ``params['name_with_spaces']``; unknown names raise."""

    def sub(m: re.Match) -> str:
        key = m.group(1).strip().replace(" ", "_")
        if key not in params:
            raise FactorError(f"{where}: unknown template variable <{m.group(1)}> "
                              f"(params has: {', '.join(sorted(params)) or 'nothing'})")
        return str(params[key])

    return _VAR.sub(sub, text)


@dataclass(frozen=True)
class Factor:
    """One environmental factor: its edit program, its filled per-camera prompts and critic instruction."""

    name: str
    program: Program  # what the factor does: the editors edit from it, the critics check it
    prompts: dict[str, str] = field(default_factory=dict)  # camera -> filled edit prompt
    instruction: str = ""  # short edit instruction for the critic (appendix B)
    # the factor as its library wrote it, {"category": ..., "params": {...}} (params of a factor written
    # as ops hold them as "ops"): its identity in cache keys and stored rows only (``identity``), so that
    # the edits, verdicts and reviews stored by earlier releases are still found. Nothing decides an
    # edit from it: that is ``program``'s job. None: written as its program ({"category": "program"}).
    written: Mapping[str, Any] | None = None
    # a factor written as a prompt: (the prompt, the program read from it, the parser's notices)
    reading: tuple[str, str, tuple[str, ...]] | None = field(default=None, compare=False, repr=False)

    @property
    def kind(self) -> str:
        """What the program does, for pages and reports: lighting, background, distractor, person,
        geometry, camera, or "program" (several kinds)."""
        return self.program.kind

    @property
    def identity(self) -> dict[str, Any]:
        """``{"name", "category", "params"}``: the factor's part of every cache key, and the factor a
        critic's context carries (``Factor.from_json`` reads it back)."""
        w = self.written or {"category": PROGRAM, "params": {"ops": self.program.to_json()}}
        return {"name": self.name, "category": w["category"], "params": dict(w["params"])}

    @property
    def written_as_ops(self) -> bool:
        """Whether the library gave the program's ops (its prompts then default to the program's)."""
        return "ops" in self.identity["params"]

    def prompt(self, camera: str) -> str:
        try:
            return self.prompts[camera]
        except KeyError:
            raise FactorError(f"factor {self.name!r}: field 'prompts' has no prompt for camera {camera!r}") from None

    def to_json(self) -> dict[str, Any]:
        return {**self.identity, "prompts": dict(self.prompts), "instruction": self.instruction}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "Factor":
        """A factor from ``to_json()`` (or ``identity``): its program read from the written form."""
        return written_factor(d["name"], d["category"], dict(d.get("params") or {}), dict(d.get("prompts") or {}),
                              d.get("instruction", ""))


def written_factor(name: str, category: str, params: Mapping[str, Any], prompts: Mapping[str, str] | None = None,
                   instruction: str = "") -> Factor:
    """The factor written as ``category`` + ``params`` (``params.ops``: its program), read once."""
    from .programs.legacy import written_program
    program = written_program(name, category, params)
    return Factor(name, program, dict(prompts or {}), instruction, {"category": category, "params": dict(params)})


def make_factor(raw: Mapping[str, Any], cameras: list[str], templates: Mapping[str, str] | None = None,
                index: int | None = None) -> Factor:
    """Validate one raw factor table (as read from TOML or typed in the dashboard) into a Factor."""
    templates = templates or {}
    name = raw.get("name") if isinstance(raw, Mapping) else None
    label = f"factor {schema.short(name)}" if isinstance(name, str) and name else f"factor #{index}"
    f = schema.decode(raw, ls.FactorTable, FactorError, f"{label}: field")  # fields, types, bounds
    if f.prompt is not schema.UNSET:
        return _prompt_factor(raw, cameras, templates, index, label)
    name = f.name
    if name == NOMINAL:
        raise FactorError(f"{label}: field 'name': {NOMINAL!r} is reserved for the unchanged scene")
    ops = None if f.ops is schema.UNSET else f.ops
    category = (PROGRAM if ops is not None else None) if f.category is schema.UNSET else f.category
    if category not in CATEGORIES and not (ops is not None and category in (PROGRAM, "camera")):
        raise FactorError(f"{label}: field 'category' is {category!r}; expected one of {', '.join(CATEGORIES)}"
                          f" (or give the factor's edit program as field 'ops')")
    params = {} if f.params is schema.UNSET else dict(f.params)
    schema.check_tree(params, FactorError, f"{label}: field", "params")
    program = None
    if ops is not None:
        from .programs import Program, ProgramError
        try:
            program = Program.from_json(ops)
        except ProgramError as exc:
            raise FactorError(f"{label}: field 'ops': {exc}") from None
        params["ops"] = program.to_json()
    raw = {"prompts": None if f.prompts is schema.UNSET else f.prompts,
           "instruction": None if f.instruction is schema.UNSET else f.instruction}
    prompts_raw = raw.get("prompts")
    if prompts_raw is None and program is not None:
        prompts_raw = {cam: program.prompt(cam) for cam in cameras}
    if prompts_raw is None:
        raise FactorError(f"{label}: field 'prompts' must map each camera to a prompt")
    prompts = {}
    for cam in cameras:
        if cam not in prompts_raw:
            raise FactorError(f"{label}: field 'prompts' is missing camera {cam!r}")
        text = prompts_raw[cam]
        if isinstance(text, str) and text.startswith("@"):
            if text[1:] not in templates:
                raise FactorError(f"{label}: field 'prompts.{cam}': unknown template {text!r}")
            text = templates[text[1:]]
        if not isinstance(text, str) or not text.strip():
            raise FactorError(f"{label}: field 'prompts.{cam}' must be a non-empty string")
        prompts[cam] = fill_template(text, params, where=f"{label}: field 'prompts.{cam}'")
    extra = set(prompts_raw) - set(cameras)
    if extra:
        raise FactorError(f"{label}: field 'prompts' names camera(s) {sorted(extra)} not in the library's cameras {cameras}")
    instruction = raw.get("instruction") or ""
    if not instruction and program is not None:
        instruction = program.instruction(cameras[0])
    if not isinstance(instruction, str) or not instruction.strip():
        raise FactorError(f"{label}: field 'instruction' (the critic's short instruction) must be a non-empty string")
    instruction = fill_template(instruction, params, where=f"{label}: field 'instruction'")
    if program is None:
        return written_factor(name, category, params, prompts, instruction)
    return Factor(name, program, prompts, instruction, {"category": category, "params": params})


def _prompt_factor(raw: Mapping[str, Any], cameras: list[str], templates: Mapping[str, str], index: int | None,
                   label: str) -> Factor:
    """A factor written as ``prompt = "..."``: its program read by the offline parser."""
    text = raw["prompt"]
    clash = sorted(set(raw) & {"ops", "category", "params"})
    if clash:
        raise FactorError(f"{label}: field 'prompt' is the factor's program: give it or {', '.join(clash)}, not both")
    if not isinstance(text, str) or not text.strip():
        raise FactorError(f"{label}: field 'prompt' must be a non-empty string")
    from .editors.prompt_parser import legacy_params
    from .programs.parser import parse_program
    try:
        program, notes = parse_program(text)
    except FactorError as exc:
        raise FactorError(f"{label}: field 'prompt': {exc}") from None
    clean = " ".join(text.split()).replace("<", "(").replace(">", ")")
    out = {k: v for k, v in raw.items() if k != "prompt"}
    legacy = legacy_params(program)
    if legacy is not None:
        out.update(category=legacy[0], params=legacy[1])
    else:
        out["ops"] = program.to_json()
    out.setdefault("prompts", {cam: clean for cam in cameras})
    out.setdefault("instruction", clean[:200])
    factor = make_factor(out, cameras, templates, index)
    return replace(factor, reading=(" ".join(text.split()), program.describe(), tuple(notes)))


def reading_line(factor: Factor) -> str:
    """One line: what a factor written as a prompt was read as (``roboart run``, ``factors check``)."""
    if factor.reading is None:
        return f"{factor.name}: {factor.kind} factor, {factor.program.describe()}"
    text, program, notes = factor.reading
    return f"{factor.name}: {text!r} read as {program}" + (f" ({'; '.join(notes)})" if notes else "")


@dataclass
class FactorLibrary:
    """An ordered set of factors for a fixed list of cameras."""

    cameras: list[str]
    factors: dict[str, Factor]

    def __getitem__(self, name: str) -> Factor:
        try:
            return self.factors[name]
        except KeyError:
            raise FactorError(f"unknown factor {name!r}; the library has: {', '.join(self.factors)}") from None

    def __iter__(self):
        return iter(self.factors.values())

    def __len__(self) -> int:
        return len(self.factors)

    @property
    def names(self) -> list[str]:
        return list(self.factors)

    def add(self, factor: Factor) -> None:
        missing = set(self.cameras) - set(factor.prompts)
        if missing:
            raise FactorError(f"factor {factor.name!r}: field 'prompts' is missing camera(s) {sorted(missing)}")
        self.factors[factor.name] = factor

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<library>") -> "FactorLibrary":
        lib = schema.decode(data, ls.LibraryFile, FactorError, "field", source)  # fields, types, bounds
        cameras, raw_factors = lib.cameras, lib.factor
        templates = {} if lib.templates is schema.UNSET else lib.templates
        if not raw_factors:
            raise FactorError(f"{source}: no [[factor]] tables")
        factors: dict[str, Factor] = {}
        for i, raw in enumerate(raw_factors):
            try:
                f = make_factor(raw, cameras, templates, index=i)
            except FactorError as exc:
                raise FactorError(f"{source}: {exc}") from None
            if f.name in factors:
                raise FactorError(f"{source}: factor {f.name!r}: field 'name' is duplicated")
            factors[f.name] = f
        return cls(list(cameras), factors)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "FactorLibrary":
        """Load a library file; ``None`` loads the paper's twelve factors."""
        if path is None:
            source = "default factor library"
            text = resources.files("roboart.core").joinpath("data/factors.toml").read_text()
            return cls.from_dict(parse_toml(text, source, FactorError), source)
        return cls.from_dict(read_toml(path, "factor library file", FactorError), str(path))

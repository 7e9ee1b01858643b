"""Edit programs as editable rows, and typed text kept in sync with them (no viser here).

A program shows as one row per op, ``op key=value key=value``, values in JSON when they are not a
plain word (``relight intensity=0.5`` / ``add_object target_object=mug color=green count=2``).
:func:`parse_rows` reads rows back (ProgramError naming the row and field), so that an engineer can
fix what the parser understood before running it. :func:`resolve_edit` decides what running an
existing factor with edited prompt texts means: the offline editor edits from the program, so a
prompt edit either changes the program (re-read from the text; the run uses it) or changes nothing
(and says so), and a generative editor uses the text itself.
"""
from __future__ import annotations

import json
import shlex
from dataclasses import dataclass, replace
from typing import Any, Mapping

from roboart.core.factors import Factor
from roboart.core.programs import Program, ProgramError


def rows_text(program: Program) -> str:
    """One row per op: ``op key=value ...``."""
    lines = []
    for op in program.to_json():
        parts = [op["op"]]
        for k, v in op.items():
            if k == "op":
                continue
            if isinstance(v, str) and v and " " not in v and "=" not in v:
                parts.append(f"{k}={v}")
            elif isinstance(v, str):
                parts.append(f"{k}={shlex.quote(v)}")
            else:
                parts.append(f"{k}={json.dumps(v, separators=(',', ''))}")
        lines.append(" ".join(parts))
    return "\n".join(lines)


def parse_rows(text: str) -> Program:
    """Rows -> Program; a malformed row raises ProgramError naming the row (1-based) and field."""
    ops: list[dict[str, Any]] = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            words = shlex.split(line)
        except ValueError as exc:
            raise ProgramError(f"row {n}: {exc}") from None
        op: dict[str, Any] = {"op": words[0]}
        for w in words[1:]:
            if "=" not in w:
                raise ProgramError(f"row {n} ({words[0]}): {w!r} is not key=value")
            k, v = w.split("=", 1)
            try:
                op[k] = json.loads(v)
            except ValueError:
                op[k] = v
        ops.append(op)
    if not ops:
        raise ProgramError("the program has no rows: one op per row, e.g. 'relight intensity=0.5'")
    return Program.from_json(ops)


def factor_from_rows(rows: str, base: Factor, cameras: list[str]) -> Factor:
    """The factor the rows describe, named as ``base`` and keeping its typed prompts."""
    program = parse_rows(rows)
    from roboart.core.editors.prompt_parser import program_factor
    text = next(iter(base.prompts.values()), program.describe())
    factor = program_factor(program, text, cameras, base.name)
    return replace(factor, prompts=dict(base.prompts) or factor.prompts, instruction=base.instruction or factor.instruction)


@dataclass
class EditOutcome:
    factor: Factor  # what "Run" runs
    message: str  # one line for the page
    changed: bool  # whether the run differs from the stored factor


def resolve_edit(factor: Factor, prompts: Mapping[str, str], editor: str, cameras: list[str]) -> EditOutcome:
    """What running ``factor`` with the (possibly edited) ``prompts`` means for ``editor``."""
    edited = {cam: (prompts.get(cam) or "").strip() or factor.prompts.get(cam, "") for cam in cameras}
    if edited == {cam: factor.prompts.get(cam, "") for cam in cameras}:
        return EditOutcome(factor, "", False)
    new = replace(factor, prompts=edited)
    if editor != "procedural":
        return EditOutcome(new, f"the {editor} editor gets the edited prompt text", True)
    # the offline editor edits from the program: read the edited text as one
    from roboart.core.editors.prompt_parser import PromptError, program_factor
    from roboart.core.programs.parser import parse_program
    texts = {cam: edited[cam] for cam in cameras if edited[cam] != factor.prompts.get(cam, "")}
    current = factor.program
    try:
        programs = {cam: parse_program(t)[0] for cam, t in texts.items()}
    except PromptError as exc:
        return EditOutcome(factor, f"the procedural editor edits from the program, and the edited prompt "
                                   f"cannot be read as one ({exc}); running the unchanged program "
                                   f"{current.describe()}", False)
    distinct = {p.describe() for p in programs.values()}
    if distinct == {current.describe()}:
        return EditOutcome(factor, f"the edited prompt reads as the same program ({current.describe()}): "
                                   f"the procedural editor's edits do not change", False)
    if len(distinct) > 1:
        return EditOutcome(factor, "the edited prompts of the two cameras read as different programs "
                                   f"({' / '.join(sorted(distinct))}); the procedural editor needs one: unchanged",
                           False)
    program = next(iter(programs.values()))
    made = program_factor(program, next(iter(texts.values())), cameras, factor.name)
    run = replace(made, prompts=edited, instruction=factor.instruction)
    return EditOutcome(run, f"the edited prompt reads as {program.describe()} (was {current.describe()}): "
                            f"Run uses it", True)

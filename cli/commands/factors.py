"""``roboart factors check LIBRARY``: what every factor of a library will edit, without running.

    roboart factors check my_factors.toml
    roboart factors check            # the paper's twelve (core/data/factors.toml)

One line per factor: a factor written as a prompt (``prompt = "raise the table by 2 cm"``) shows the
program the offline parser read from it and its notices (units converted through the cell's
calibration, the robot's left as the image's right, a stand-in sprite); any other factor shows its
program. Every factor is checked: each one that cannot be read gets its own one-line reason, and
the exit status is 2 when any failed (nothing is edited, critiqued or paid for either way).
"""
from __future__ import annotations

from . import COMMON


def register(sub) -> None:
    p = sub.add_parser("factors", help="factor libraries: check what each factor will edit")
    fsub = p.add_subparsers(dest="factors_command", metavar="FACTORS_COMMAND")
    c = fsub.add_parser("check", parents=[COMMON], help="print the program of every factor (prompts read offline)")
    c.add_argument("library", nargs="?", default=None, metavar="LIBRARY",
                   help="factor library file (TOML); default: the paper's twelve")
    c.set_defaults(func=cmd_check)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def program_line(factor) -> str:
    """``name: 'prompt' read as PROGRAM (notices)`` for a typed factor, ``name: PROGRAM`` otherwise."""
    from roboart.core.factors import reading_line

    if factor.reading is not None:
        return reading_line(factor)
    return f"{factor.name}: {factor.program.describe()}"


def check_lines(library: str | None) -> tuple[list[str], int]:
    """(one line per factor, how many could not be read)."""
    from roboart.core.factors import FactorError, FactorLibrary, make_factor
    from roboart.core.tomlfile import read_toml

    if library is None:
        return [program_line(f) for f in FactorLibrary.load()], 0
    data = read_toml(library, "factor library file", FactorError)
    try:  # the library's own checks (cameras, duplicate names) first
        FactorLibrary.from_dict(data, str(library))
        whole_ok = True
    except FactorError:
        whole_ok = False
    cameras = data.get("cameras")
    if not isinstance(cameras, list) or not cameras:
        raise FactorError(f"{library}: field 'cameras' must be a non-empty list of camera names")
    lines, failed = [], 0
    for i, raw in enumerate(data.get("factor") or []):
        try:
            lines.append(program_line(make_factor(raw, cameras, data.get("templates") or {}, index=i)))
        except FactorError as exc:
            failed += 1
            lines.append(f"REFUSED {exc}")
    if not lines:
        raise FactorError(f"{library}: no [[factor]] tables")
    if not whole_ok and not failed:
        FactorLibrary.from_dict(data, str(library))  # raises its one-line reason (e.g. a duplicate name)
    return lines, failed


def cmd_check(args) -> int:
    lines, failed = check_lines(args.library)
    for line in lines:
        print(line)
    if failed:
        print(f"{failed} of {len(lines)} factor(s) could not be read")
        return 2
    return 0

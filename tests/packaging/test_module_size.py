"""No module of the package is over 450 lines: one concept per module, read top to bottom (a module
that grows past it is split along a real seam, as core/programs/parser.py and core/stages/edit.py
were)."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = ("cli", "core", "dashboard", "layouts", "sim")
MAX_LINES = 450


def test_no_module_is_over_450_lines():
    sizes = {p.relative_to(ROOT).as_posix(): len(p.read_text(encoding="utf-8").splitlines())
             for folder in FOLDERS for p in sorted((ROOT / folder).rglob("*.py"))}
    assert len(sizes) > 100  # the folders were found
    over = sorted(((n, path) for path, n in sizes.items() if n > MAX_LINES), reverse=True)
    assert not over, (f"{len(over)} module(s) over {MAX_LINES} lines (split each along a real seam): "
                      + ", ".join(f"{path} ({n})" for n, path in over))

"""The wheel carries every subpackage and data file (a wrong setup.py mapping drops them silently)."""
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_holds_subpackages_and_data(built_wheel):
    names = set(zipfile.ZipFile(built_wheel).namelist())
    for pkg in ("core", "core/editors", "core/critics", "core/embedders", "cli", "cli/commands", "dashboard",
                "dashboard/panels", "layouts", "sim", "sim/commands", "sim/policies", "sim/experiment"):
        assert f"roboart/{pkg}/__init__.py" in names, pkg
    for data in ("core/data/factors.toml", "core/data/example_run.toml", "core/data/sprites/sprites.json",
                 "core/data/sprites/trash_can.png", "sim/data/factors.toml", "py.typed"):
        assert f"roboart/{data}" in names, data


def test_wheel_holds_the_whole_sample_beside_core(built_wheel):
    """sample_data/ ships as roboart/sample_data/, so example_run.toml's ../../sample_data resolves."""
    names = set(zipfile.ZipFile(built_wheel).namelist())
    sample = {p.relative_to(ROOT).as_posix() for p in (ROOT / "sample_data").rglob("*") if p.is_file()}
    assert sample and not {f"roboart/{p}" for p in sample} - names

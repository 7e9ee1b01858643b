"""The wheel carries every subpackage and data file (a wrong setup.py mapping drops them silently)."""
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_holds_subpackages_and_data(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    str(ROOT), "-w", str(tmp_path)], check=True, capture_output=True, cwd=tmp_path)
    [wheel] = tmp_path.glob("roboart-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in ("core", "core/editors", "core/critics", "core/embedders", "cli", "cli/commands", "dashboard",
                "dashboard/panels", "layouts", "sim", "sim/policies", "sim/experiment"):
        assert f"roboart/{pkg}/__init__.py" in names, pkg
    for data in ("core/data/factors.toml", "core/data/example_run.toml", "core/data/sprites/sprites.json",
                 "core/data/sprites/trash_can.png", "sim/data/factors.toml"):
        assert f"roboart/{data}" in names, data

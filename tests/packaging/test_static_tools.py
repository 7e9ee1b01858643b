"""Static tools follow ``roboart.*`` to the folders, and the layers hold (import-linter).

The folders (core/, cli/, ...) become ``roboart.core``, ``roboart.cli``, ... through setup.py's
package mapping. A default ("lenient") editable install serves that mapping with an import hook,
which no static tool runs; an editable install in *strict* mode (what scripts/install.sh does) lays a
link tree ``build/__editable__.*/roboart/`` of symlinks to the files, which mypy, pyright, jedi and
import-linter read like any installed package. The test makes such an install in a fresh venv.
"""
import subprocess
import sys
from pathlib import Path

import pytest

from venvs import fresh_venv

ROOT = Path(__file__).resolve().parents[2]
# mypy needs no analysis of the heavy third-party packages to resolve roboart's own types
MYPY_INI = """[mypy]
follow_imports = silent
cache_dir = {cache}

[mypy-numpy.*,scipy.*,sklearn.*,torch.*,PIL.*,safetensors.*,tqdm.*]
follow_imports = skip
"""


@pytest.fixture(scope="module")
def strict_python(tmp_path_factory) -> Path:
    """The python of a fresh venv holding a strict-mode editable install of this checkout."""
    py = fresh_venv(tmp_path_factory.mktemp("strict") / "venv")
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q", "-e", str(ROOT),
                    "--config-settings", "editable_mode=strict"], check=True, capture_output=True, cwd=ROOT)
    return py


def test_mypy_resolves_the_detector_on_an_editable_install(strict_python, tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from roboart.core.detector import Detector\n\nreveal_type(Detector)\n"
                     "reveal_type(Detector(k=7).fit)\n")
    ini = tmp_path / "mypy.ini"
    ini.write_text(MYPY_INI.format(cache=tmp_path / "cache"))
    got = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ini), "--python-executable",
                          str(strict_python), str(probe)], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert got.returncode == 0, got.stdout + got.stderr
    assert "import-not-found" not in got.stdout and "import-untyped" not in got.stdout
    assert '-> roboart.core.detector.Detector"' in got.stdout  # the class, read from core/detector.py
    assert "def (nominal_embeddings: Any) -> roboart.core.detector.Detector" in got.stdout


def test_the_layers_hold_under_import_linter(strict_python):
    code = ("import sys; from importlinter.cli import lint_imports; "
            "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True))")
    got = subprocess.run([str(strict_python), "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert got.returncode == 0, got.stdout + got.stderr
    assert "0 broken" in got.stdout and " 5 kept" in got.stdout, got.stdout
    assert "Analyzed 1 files" not in got.stdout  # the whole tree was seen, not the mapping's one module

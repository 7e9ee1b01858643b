"""Fresh virtual environments for the packaging tests, made in seconds and offline.

``python -m venv --without-pip`` plus one ``.pth`` file naming the current interpreter's
site-packages folders: the new venv finds every dependency already installed here, but its own
site-packages (first on ``sys.path``) holds only what the test installs into it, and the checkout is
nowhere on its path. Only the new venv's own ``.pth`` files run, so this checkout's editable
install (an import hook started by a ``.pth`` here) does not follow it there.
"""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path


def fresh_venv(path: Path) -> Path:
    """A venv at ``path`` that reuses this interpreter's installed packages; returns its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(path)], check=True, capture_output=True)
    py = path / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    here = [p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir()]
    here.append(sysconfig.get_paths()["purelib"])
    (site / "zz-deps.pth").write_text("\n".join(dict.fromkeys(here)) + "\n")
    return py


def clean_env(home: Path) -> dict[str, str]:
    """The environment of a command run as a user would: no sample overrides, no PYTHONPATH, its own HOME."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROBOART_SAMPLE") and k != "PYTHONPATH"}
    env["HOME"] = str(home)
    return env

"""pyproject's ranges, the floor set and the lock agree, and the tests run on the set they claim.

- every direct dependency's lower bound is the version in requirements/floor.txt (the lowest the
  suite ran on) and its lock version lies inside its range;
- when scripts/test.sh installed with a lock (it exports ROBOART_EXPECT_LOCK), every installed
  package is exactly the locked version: a suite that passes on other versions proves nothing
  about the lock.
"""
import os
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]


def _pins(path: Path) -> dict[str, Version]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip().removesuffix("\\").strip()
        if line and not line.startswith("--hash="):  # a hashed lock: "name==ver \" then its hash lines
            name, _, ver = line.partition("==")
            assert ver, f"{path.name}: {line!r} is not an exact pin"
            pins[canonicalize_name(name)] = Version(ver)
    return pins


def _direct_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra if not r.startswith("roboart")]
    return reqs


def test_project_needs_python_3_11():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["requires-python"] == ">=3.11"  # tomllib; no 3.10 was available to test a fallback


def test_lower_bounds_are_the_floor_set_and_the_lock_lies_in_range():
    floor, lock = _pins(ROOT / "requirements" / "floor.txt"), _pins(ROOT / "requirements" / "lock.txt")
    for req in _direct_requirements():
        name = canonicalize_name(req.name)
        if name in {"setuptools", "wheel"}:
            continue
        lows = [Version(s.version) for s in req.specifier if s.operator in (">=", "==")]
        assert lows, f"{req}: no lower bound"
        if name != "torch":  # torch is installed first, pinned, by scripts/install.sh
            assert name in floor, f"{req.name} is missing from requirements/floor.txt"
            assert floor[name] in req.specifier, f"floor {req.name}=={floor[name]} is outside {req}"
            assert max(lows).release[:2] == floor[name].release[:2], f"{req}: lower bound is not the floor {floor[name]}"
        assert name in lock, f"{req.name} is missing from requirements/lock.txt"
        assert req.specifier.contains(lock[name], prereleases=True), f"lock {req.name}=={lock[name]} is outside {req}"


def test_every_locked_pin_has_a_sha256_hash():
    """The lock is installed in pip's hash-checking mode by scripts/install.sh dev (CI)."""
    lines = (ROOT / "requirements" / "lock.txt").read_text().splitlines()
    pins = [i for i, line in enumerate(lines) if "==" in line and not line.startswith("#")]
    assert pins and all(lines[i].endswith(" \\") and lines[i + 1].strip().startswith("--hash=sha256:")
                        for i in pins)


def test_installed_versions_are_the_lock():
    expected = os.environ.get("ROBOART_EXPECT_LOCK")
    if not expected:
        pytest.skip("not installed from a lock (scripts/test.sh exports ROBOART_EXPECT_LOCK when it is)")
    wrong = []
    for name, pinned in _pins(ROOT / expected).items():
        try:
            installed = Version(version(name))
        except PackageNotFoundError:
            wrong.append(f"{name} (locked {pinned}, not installed)")
            continue
        if Version(installed.public) != pinned:
            wrong.append(f"{name} {installed} (locked {pinned})")
    assert not wrong, "installed versions differ from " + expected + ": " + ", ".join(wrong)

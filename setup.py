"""Maps the top-level folders onto the ``roboart`` namespace (``core/`` -> ``roboart.core``).

Metadata lives in pyproject.toml; this file only exists because a pure ``package-dir`` mapping in
pyproject silently drops subpackages from wheels.
"""
from setuptools import find_packages, setup

TOP_LEVEL = ["cli", "core", "dashboard", "layouts", "sim"]

packages, package_dir = ["roboart"], {"roboart": "roboart_pkg"}
for folder in TOP_LEVEL:
    for sub in find_packages(where=".", include=[folder, f"{folder}.*"]):
        name = f"roboart.{sub}"
        packages.append(name)
        package_dir[name] = sub.replace(".", "/")

setup(
    packages=packages,
    package_dir=package_dir,
    # Data files live in non-package folders (core/data/, sim/data/), so they are listed per package.
    package_data={
        "roboart.core": ["data/*.toml", "data/sprites/*.png", "data/sprites/*.json", "data/sprites/*.md",
                         "data/sprites/*.py"],
        "roboart.sim": ["data/*.toml"],
    },
)

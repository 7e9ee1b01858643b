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

# The bundled sample ships as package data with the checkout's layout (roboart/sample_data/ beside
# roboart/core/), so core/data/example_run.toml's ../../sample_data paths hold in an installed wheel
# too and `roboart dashboard` opens it (dashboard/sample.py). It is data, not code: no __init__.py.
packages.append("roboart.sample_data")
package_dir["roboart.sample_data"] = "sample_data"

setup(
    packages=packages,
    package_dir=package_dir,
    # Data files live in non-package folders (core/data/, sim/data/), so they are listed per package.
    package_data={
        "roboart": ["py.typed"],  # PEP 561: type checkers read the package's own annotations
        "roboart.core": ["data/*.toml", "data/sprites/*.png", "data/sprites/*.json", "data/sprites/*.md",
                         "data/sprites/*.py"],
        "roboart.sim": ["data/*.toml"],
        "roboart.sample_data": ["**/*"],
    },
)

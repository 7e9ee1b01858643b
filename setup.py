"""Maps the top-level folders onto the ``roboart`` namespace (``core/`` -> ``roboart.core``).

Metadata lives in pyproject.toml; this file only exists because a pure ``package-dir`` mapping in
pyproject silently drops subpackages from wheels.
"""
from setuptools import find_packages, setup

TOP_LEVEL = ["core", "dashboard", "layouts", "sim"]

packages, package_dir = ["roboart"], {"roboart": "roboart_pkg"}
for folder in TOP_LEVEL:
    for sub in find_packages(where=".", include=[folder, f"{folder}.*"]):
        name = f"roboart.{sub}"
        packages.append(name)
        package_dir[name] = sub.replace(".", "/")

setup(
    packages=packages,
    package_dir=package_dir,
    include_package_data=True,
    package_data={"": ["*.toml", "*.png", "*.json", "*.md"]},
)

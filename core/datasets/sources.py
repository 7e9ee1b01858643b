"""Where a run's observation sets come from: an ObservationSet folder, or a LeRobot dataset.

A run config names each set (``[observations] nominal / val / edit``) by a folder or by a table::

    nominal = "obs/nominal"
    nominal = { lerobot = "data/my_dataset", timesteps = "0", episodes = "0:40", cameras = { "observation.images.top" = "overhead" } }

``open_observations`` gives an ObservationSet for either. A LeRobot dataset is imported once into
``<cache>/lerobot-<key>/``, where ``key`` is the cache key of the reader's version, the sha256 of
every file of the dataset (``meta/``, ``data/``, ``videos/``) and the options: an unchanged dataset
is decoded once per machine, a changed file or option imports anew. The imported PNGs are
lossless and written the same way every time, so the run's own caching (by image content) works
on them exactly as on a folder. The cache is ``$ROBOART_DATASET_CACHE``, else
``~/.cache/roboart/datasets``.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from .lerobot import LeRobotOptions

READER_VERSION = 1  # raise when the import writes different observations for the same dataset
DATASET_DIRS = ("meta", "data", "videos")


@dataclass(frozen=True)
class LeRobotSource:
    """A LeRobot v3.0 dataset folder and which of its frames make the set."""

    path: Path
    options: LeRobotOptions = field(default_factory=LeRobotOptions)

    def to_json(self) -> dict[str, Any]:
        """The config table it was read from (``lerobot`` plus the options), as the run store keeps it."""
        return {"lerobot": str(self.path), **self.options.to_json()}

    def __str__(self) -> str:
        o = self.options
        return f"{self.path} (LeRobot, timesteps {o.timesteps.spec}, episodes {o.episodes.spec})"


ObservationSource = Union[Path, LeRobotSource]


def cache_dir() -> Path:
    return Path(os.environ.get("ROBOART_DATASET_CACHE") or Path.home() / ".cache" / "roboart" / "datasets")


def dataset_digest(root: Path) -> list[tuple[str, int, str]]:
    """(relative path, size, sha256) of every file of the dataset's meta/, data/ and videos/."""
    from ..editors.weights import file_digest  # content hashes, kept per machine by (path, size, mtime)

    files = sorted(p for d in DATASET_DIRS for p in (root / d).rglob("*") if p.is_file())
    return [(p.relative_to(root).as_posix(), p.stat().st_size, file_digest(p)) for p in files]


def import_key(source: LeRobotSource) -> str:
    from ..cachekeys import cache_key

    return cache_key(format="lerobot", reader=READER_VERSION, files=dataset_digest(source.path),
                     options=source.options.to_json())


def open_observations(source: ObservationSource, quiet: bool = True):
    """The ObservationSet a source names (a LeRobot dataset: its cached import, made if needed)."""
    from ..observations import ObservationSet

    if not isinstance(source, LeRobotSource):
        return ObservationSet(source)
    from .lerobot import LeRobotDataset, import_lerobot

    LeRobotDataset(source.path)  # not a v3.0 dataset: one line before any hashing
    out = cache_dir() / f"lerobot-{import_key(source)[:24]}"
    if not (out / "manifest.json").is_file():
        if out.exists():  # an import interrupted by hand (they are renamed into place whole)
            shutil.rmtree(out)
        tmp = out.with_name(f"{out.name}.{os.getpid()}")
        import_lerobot(source.path, tmp, source.options, quiet=quiet)
        try:
            os.replace(tmp, out)
        except OSError:  # another process imported the same dataset first: keep its copy
            shutil.rmtree(tmp, ignore_errors=True)
    return ObservationSet(out)

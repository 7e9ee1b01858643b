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


def dataset_files(root: Path, confine: Path | None = None) -> list[Path]:
    """Every regular file of the dataset's meta/, data/ and videos/, sorted. A symlink (a file or a
    folder) is followed only inside the dataset folder (or ``confine``): one leading outside is a
    LeRobotError; a folder reached twice (a symlink loop) is walked once; FIFOs, sockets and
    devices are left out (nothing the reader opens)."""
    from .lerobot_meta import LeRobotError, is_inside

    real_root = Path(confine if confine is not None else root).resolve()
    files, seen = [], set()
    for d in DATASET_DIRS:
        if not (root / d).is_dir():
            continue
        for dirpath, dirnames, filenames in os.walk(root / d, followlinks=True):
            here = Path(dirpath)
            real = here.resolve()
            if not is_inside(real, real_root):
                raise LeRobotError(f"{here}: a symlink leading outside the dataset folder {root} (to {real})")
            if real in seen:
                dirnames[:] = []
                continue
            seen.add(real)
            dirnames.sort()
            for name in filenames:
                p = here / name
                target = p.resolve()
                if not is_inside(target, real_root):
                    raise LeRobotError(f"{p}: a symlink leading outside the dataset folder {root} (to {target})")
                if p.is_file():
                    files.append(p)
    return sorted(files)


def dataset_digest(root: Path, confine: Path | None = None) -> list[tuple[str, int, str]]:
    """(relative path, size, sha256) of every file of the dataset's meta/, data/ and videos/."""
    from ..editors.weights import file_digest  # content hashes, kept per machine by (path, size, mtime)

    return [(p.relative_to(root).as_posix(), p.stat().st_size, file_digest(p)) for p in dataset_files(root, confine)]


def import_key(source: LeRobotSource) -> str:
    from ..cachekeys import cache_key

    return cache_key(format="lerobot", reader=READER_VERSION, files=dataset_digest(source.path),
                     options=source.options.to_json())


def open_observations(source: ObservationSource, quiet: bool = True):
    """The ObservationSet a source names (a LeRobot dataset: its cached import, made if needed)."""
    from ..observations import ObservationSet

    if not isinstance(source, LeRobotSource):
        return ObservationSet(source)
    from .lerobot import LeRobotReader, import_lerobot, is_import

    reader = LeRobotReader(source.path, source.options)  # a bad dataset or option: one line before any hashing
    out = cache_dir() / f"lerobot-{import_key(source)[:24]}"
    if not (out / "manifest.json").is_file():
        from ..runstore import pid_alive
        from .lerobot_meta import LeRobotError

        if out.exists() or out.is_symlink():  # an import interrupted by hand (they are renamed into place whole)
            if not is_import(out):
                raise LeRobotError(f"{out}: an incomplete dataset import that roboart did not write (it has no "
                                   f"marker file); remove it")
            shutil.rmtree(out)
        for old in out.parent.glob(f"{out.name}.*"):  # imports of killed processes, never renamed into place
            pid = old.name[len(out.name) + 1:]
            if pid.isdigit() and not pid_alive(int(pid)) and is_import(old):
                shutil.rmtree(old, ignore_errors=True)
        tmp = out.with_name(f"{out.name}.{os.getpid()}")
        import_lerobot(reader.dataset.root, tmp, source.options, quiet=quiet)
        try:
            os.replace(tmp, out)
        except OSError:  # another process imported the same dataset first: keep its copy
            shutil.rmtree(tmp, ignore_errors=True)
    return ObservationSet(out)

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
``~/.cache/roboart/datasets``; it holds at most ``$ROBOART_DATASET_CACHE_GB`` (default 20) GB of
imports: after each import the least recently used others are removed until it fits (the import
just made, and any other opened in the last minute, are kept).

A dataset may be named by its Hugging Face repo id (``lerobot = "lerobot/pusht"``) where no folder
of that name exists beside the config. It is found offline where LeRobot keeps it, in this order:
``$HF_LEROBOT_HOME/<org>/<name>`` (LeRobot's local root; ``$HF_LEROBOT_HOME`` defaults to
``$HF_HOME/lerobot``, ``$HF_HOME`` to ``~/.cache/huggingface``), then the snapshot of
``datasets--<org>--<name>`` in ``$HF_LEROBOT_HOME/hub`` (where LeRobot 0.7 downloads) and in the
Hugging Face hub cache (``$HF_HUB_CACHE``, else ``$HF_HOME/hub``): ``refs/main``'s commit, or
the only snapshot. Nothing is downloaded: a repo id found nowhere is one line naming the places
and the command that fetches it.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from .lerobot import LeRobotOptions

# raise when the import writes different observations for the same dataset (2: observation.* features
# in the metadata, observation.<name> cameras named <name>)
READER_VERSION = 2
DATASET_DIRS = ("meta", "data", "videos")


@dataclass(frozen=True)
class LeRobotSource:
    """A LeRobot dataset folder (or the folder a repo id resolved to) and which of its frames make the set."""

    path: Path
    options: LeRobotOptions = field(default_factory=LeRobotOptions)
    repo_id: str | None = None  # set when the config named the dataset by its repo id
    revision: str | None = None  # the repo id's branch, tag or commit, as the config gave it

    def to_json(self) -> dict[str, Any]:
        """The config table it was read from (``lerobot`` plus the options), as the run store keeps it."""
        named = {"lerobot": self.repo_id or str(self.path)}
        if self.revision is not None:
            named["revision"] = self.revision
        return {**named, **self.options.to_json()}

    def __str__(self) -> str:
        o = self.options
        name = f"{self.repo_id} at {self.path}" if self.repo_id else str(self.path)
        return f"{name} (LeRobot, timesteps {o.timesteps.spec}, episodes {o.episodes.spec})"


ObservationSource = Union[Path, LeRobotSource]


def lerobot_home() -> Path:
    """``$HF_LEROBOT_HOME``, else ``$HF_HOME/lerobot``, else ``~/.cache/huggingface/lerobot`` (LeRobot's rule)."""
    if os.environ.get("HF_LEROBOT_HOME"):
        return Path(os.environ["HF_LEROBOT_HOME"]).expanduser()
    hf_home = Path(os.environ.get("HF_HOME") or Path.home() / ".cache" / "huggingface").expanduser()
    return hf_home / "lerobot"


def _snapshot(repo: Path, revision: str | None) -> Path | None:
    """A hub cache's snapshot folder of ``repo`` (datasets--org--name): the commit ``refs/<revision>``
    (default main) names, ``revision`` itself when it is a snapshot, or the only snapshot."""
    snaps = repo / "snapshots"
    if not snaps.is_dir():
        return None
    ref = repo / "refs" / (revision or "main")
    if ref.is_file():
        commit = ref.read_text().strip()
        if commit and "/" not in commit and (snaps / commit).is_dir():
            return snaps / commit
    if revision and "/" not in revision and (snaps / revision).is_dir():
        return snaps / revision
    found = [p for p in snaps.iterdir() if p.is_dir()]
    return found[0] if len(found) == 1 and revision is None else None


def resolve_repo_id(repo_id: str, revision: str | None = None) -> Path:
    """The local folder of the dataset ``repo_id`` (see the module docstring); nothing is downloaded."""
    from ..editors.weights import hub_cache_dir
    from .lerobot_meta import LeRobotError

    home = lerobot_home()
    org, _, name = repo_id.partition("/")
    cache_name = f"datasets--{org}--{name}"
    hub = Path(hub_cache_dir() or Path.home() / ".cache" / "huggingface" / "hub").expanduser()
    local = home / org / name
    if revision is None and (local / "meta" / "info.json").is_file():
        return local
    tried = [str(local)] if revision is None else []
    for cache in (home / "hub", hub):
        snap = _snapshot(cache / cache_name, revision)
        if snap is not None and (snap / "meta" / "info.json").is_file():
            return snap
        tried.append(str(cache / cache_name))
    at = f" at revision {revision!r}" if revision else ""
    raise LeRobotError(f"dataset {repo_id!r}{at}: no folder of that name beside the config, and not in LeRobot's or "
                       f"the Hugging Face cache ({', '.join(tried)}); on a machine with network run  hf download "
                       f"{repo_id} --repo-type dataset{' --revision ' + revision if revision else ''}  and copy the "
                       "cache here (or set HF_LEROBOT_HOME / HF_HUB_CACHE); nothing is downloaded at run time")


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
        evict(out.parent, keep=out)
    else:
        os.utime(out / "manifest.json")  # used now: the eviction removes the least recently used first
    return ObservationSet(out)


DEFAULT_CACHE_GB = 20.0
RECENT_S = 60.0  # an import opened this recently may be in use by another run: never evicted


def _tree_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


def evict(cache: Path, keep: Path, limit_gb: float | None = None) -> list[Path]:
    """Remove the least recently used imports (``lerobot-*`` folders roboart wrote) until the cache
    holds at most ``limit_gb`` (``$ROBOART_DATASET_CACHE_GB``, default 20); ``keep`` and imports
    used in the last minute stay. Returns what was removed."""
    import time

    from .lerobot import is_import

    if limit_gb is None:
        try:
            limit_gb = float(os.environ.get("ROBOART_DATASET_CACHE_GB") or DEFAULT_CACHE_GB)
        except ValueError:
            limit_gb = DEFAULT_CACHE_GB
    entries = []
    for p in cache.glob("lerobot-*"):
        manifest = p / "manifest.json"
        if "." in p.name or not is_import(p) or not manifest.is_file():
            continue  # only complete imports roboart wrote (not one being written beside it)
        entries.append((manifest.stat().st_mtime, p, _tree_bytes(p)))
    total = sum(size for _, _, size in entries)
    removed, now = [], time.time()
    for used, p, size in sorted(entries, key=lambda e: e[0]):
        if total <= limit_gb * 1024 ** 3:
            break
        if p == keep or now - used < RECENT_S:
            continue
        shutil.rmtree(p, ignore_errors=True)
        total -= size
        removed.append(p)
    return removed

"""Observations and observation sets: the data the whole method runs on.

An :class:`Observation` is what a policy sees at one timestep: one RGB image per named camera,
optionally proprioception, optionally an instruction (a keypoint in one camera's pixels and/or
text), plus free metadata.

An :class:`ObservationSet` is a directory on disk::

    DIR/
      manifest.json        {"format": "roboart.observations", "version": 1,
                            "cameras": {"overhead": [H, W], "wrist": [H, W]},
                            "proprio_dim": P or null, "proprio_dtype": "float32" or null,
                            "count": N}
      observations.jsonl   one JSON object per observation, in order:
                           {"id", "episode_id", "timestep",
                            "images": {camera: "images/<id>/<camera>.png"},
                            "instruction": {"camera", "keypoint": [x, y], "text"} or null,
                            "metadata": {...}}
      proprio.npy          (N, P) array, row i belongs to line i (only if proprio_dim is set)
      images/<id>/<camera>.png   RGB, 8 bit, lossless

Only the index (one small JSON line per observation) is held in memory; images are decoded on
access and ``proprio.npy`` is memory-mapped, so memory stays bounded by the batch size for sets
of 10k+ observations. Every read is validated, and errors name the file and field.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from .errors import RoboartError
from .png import ImageDecodeError, ImageModeError, decode_image, encode_png
from .regularfile import FileProblem, read_regular

FORMAT = "roboart.observations"
VERSION = 1
_SAFE_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")
MAX_SIDE = 65535  # an image side (H or W) the manifest may declare


class ObservationError(RoboartError, ValueError):
    """A malformed observation or observation set; the message names the file and field."""


@dataclass
class Instruction:
    """What the policy is asked to do: a keypoint in ``camera``'s pixels (x, y) and/or text."""

    camera: str | None = None
    keypoint: tuple[float, float] | None = None
    text: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"camera": self.camera,
                "keypoint": None if self.keypoint is None else [float(v) for v in self.keypoint],
                "text": self.text}

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | None) -> "Instruction | None":
        if d is None:
            return None
        kp = d.get("keypoint")
        return cls(camera=d.get("camera"), keypoint=None if kp is None else (float(kp[0]), float(kp[1])),
                   text=d.get("text"))


@dataclass
class Observation:
    """One timestep of one episode, as the policy sees it."""

    episode_id: str
    timestep: int
    images: dict[str, np.ndarray]  # camera -> (H, W, 3) uint8
    proprio: np.ndarray | None = None  # (P,)
    instruction: Instruction | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    id: str = ""

    def __post_init__(self) -> None:
        self.episode_id = str(self.episode_id)
        self.timestep = int(self.timestep)
        if not self.id:
            self.id = f"{self.episode_id}-t{self.timestep:04d}"
        if not _SAFE_ID.fullmatch(self.id) or self.id in (".", ".."):
            raise ObservationError(f"observation id {self.id!r}: use letters, digits, '.', '_' and '-' only")
        for cam, img in self.images.items():
            check_image(img, where=f"observation {self.id} camera {cam!r}")
        if self.proprio is not None:
            self.proprio = np.asarray(self.proprio)
            if self.proprio.ndim != 1:
                raise ObservationError(f"observation {self.id}: proprio must be 1-D, got shape {self.proprio.shape}")

    @property
    def cameras(self) -> list[str]:
        return list(self.images)

    def with_images(self, images: Mapping[str, np.ndarray], **metadata: Any) -> "Observation":
        """A copy with some camera images replaced (an edited observation), metadata extended."""
        new = dict(self.images)
        new.update(images)
        return Observation(self.episode_id, self.timestep, new, self.proprio, self.instruction,
                           {**self.metadata, **metadata}, id=self.id)


def check_image(img: Any, where: str) -> None:
    """Raise ObservationError unless ``img`` is an (H, W, 3) uint8 array."""
    if not isinstance(img, np.ndarray):
        raise ObservationError(f"{where}: image must be a numpy array, got {type(img).__name__}")
    if img.ndim != 3 or img.shape[2] != 3:
        raise ObservationError(f"{where}: image must have shape (H, W, 3), got {img.shape}")
    if img.dtype != np.uint8:
        raise ObservationError(f"{where}: image dtype must be uint8, got {img.dtype}")


def read_image_file(path: Path, where: str) -> bytes:
    """The bytes of an image file; only a regular file is read (a FIFO, a device or a folder in its
    place is one ObservationError, never a read that blocks)."""
    try:
        return read_regular(path)
    except FileProblem as exc:
        why = {"missing": "image file is missing", "unreadable": f"cannot read the image ({exc.detail})",
               "not regular": "the image is not a regular file"}[exc.reason]
        raise ObservationError(f"{path}: {where}: {why}") from None


def load_png(path: Path, where: str) -> np.ndarray:
    """Decode an RGB PNG fully (truncated or corrupt files raise ObservationError naming the file)."""
    data = read_image_file(path, where)
    try:
        return decode_image(data, exact=True)
    except ImageModeError as exc:
        raise ObservationError(f"{path}: {where}: {exc}") from None
    except ImageDecodeError as exc:
        raise ObservationError(f"{path}: {where}: corrupt or truncated image ({exc})") from None


def save_png(img: np.ndarray, path: Path) -> None:
    """Write ``img`` as a PNG file atomically (a temporary name, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    tmp.write_bytes(encode_png(img))
    os.replace(tmp, path)


def _check_inside(rel: Any, where: str) -> None:
    """An index's image path must be relative and stay inside the set's folder (no ``..``)."""
    if not isinstance(rel, str) or not rel:
        raise ObservationError(f"{where} must be a file name inside the set's folder, got {rel!r}")
    if rel[0] != "/" and "\\" not in rel and ":" not in rel and ".." not in rel.split("/"):
        return  # plainly relative (what roboart writes): the checks below would pass it
    p = PurePosixPath(rel.replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or PureWindowsPath(rel).drive:
        raise ObservationError(f"{where}: {rel!r} leads outside the set's folder; image paths are relative "
                               f"to it, without '..'")


def _utf8_lines(fh: Iterable[str], path: Path) -> Iterator[str]:
    try:
        yield from fh
    except UnicodeDecodeError as exc:
        raise ObservationError(f"{path}: not UTF-8 text (byte {exc.start} of a line)") from None


class ObservationSet(Sequence[Observation]):
    """A lazily loaded, validated set of observations on disk (see the module docstring)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self._real_root = self.root.resolve()
        mpath = self.root / "manifest.json"
        if not mpath.is_file():
            raise ObservationError(f"{mpath}: not an observation set (manifest.json is missing)")
        try:
            self.manifest = json.loads(mpath.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ObservationError(f"{mpath}: invalid JSON ({exc})") from None
        except RecursionError:
            raise ObservationError(f"{mpath}: invalid JSON (nested too deeply)") from None
        except UnicodeDecodeError:
            raise ObservationError(f"{mpath}: not UTF-8 text") from None
        if not isinstance(self.manifest, dict):
            raise ObservationError(f"{mpath}: must hold a JSON object")
        if self.manifest.get("format") != FORMAT:
            raise ObservationError(f"{mpath}: field 'format' must be {FORMAT!r}")
        if self.manifest.get("version") != VERSION:
            raise ObservationError(f"{mpath}: field 'version' is {self.manifest.get('version')!r}; "
                                   f"this roboart reads version {VERSION}")
        cams = self.manifest.get("cameras")
        if not isinstance(cams, dict) or not cams:
            raise ObservationError(f"{mpath}: field 'cameras' must map camera names to [H, W]")
        bad = [c for c, s in cams.items() if not (isinstance(s, list) and len(s) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_SIDE for v in s))]
        if bad:
            raise ObservationError(f"{mpath}: field 'cameras.{str(bad[0])[:80]}' must be [H, W], two integers in "
                                   f"1..{MAX_SIDE}")
        self.camera_shapes: dict[str, tuple[int, int]] = {c: (int(s[0]), int(s[1])) for c, s in cams.items()}
        self._entries = self._read_index()
        self._proprio = None
        if self.manifest.get("proprio_dim") is not None:
            ppath = self.root / "proprio.npy"
            dim = self.manifest["proprio_dim"]
            if not isinstance(dim, int) or isinstance(dim, bool) or not 0 < dim <= 2**20:
                raise ObservationError(f"{mpath}: field 'proprio_dim' must be a positive integer or null")
            if ppath.exists() and not ppath.is_file():
                raise ObservationError(f"{ppath}: not a regular file")
            try:
                self._proprio = np.load(ppath, mmap_mode="r", allow_pickle=False)
            except FileNotFoundError:
                raise ObservationError(f"{ppath}: proprio_dim is set in the manifest but the file is missing") from None
            except ValueError as exc:
                raise ObservationError(f"{ppath}: unreadable array ({exc})") from None
            want = (len(self._entries), int(self.manifest["proprio_dim"]))
            if self._proprio.shape != want:
                raise ObservationError(f"{ppath}: shape {self._proprio.shape}, expected {want}")

    def _read_index(self) -> list[dict[str, Any]]:
        ipath = self.root / "observations.jsonl"
        if not ipath.is_file():
            raise ObservationError(f"{ipath}: index file is missing")
        entries, seen = [], set()
        with ipath.open(encoding="utf-8", errors="strict") as fh:
            for lineno, line in enumerate(_utf8_lines(fh, ipath), 1):
                if not line.strip():
                    continue
                where = f"{ipath}:{lineno}"
                try:
                    e = json.loads(line)
                except json.JSONDecodeError as exc:
                    raise ObservationError(f"{where}: invalid JSON ({exc})") from None
                except RecursionError:
                    raise ObservationError(f"{where}: invalid JSON (nested too deeply)") from None
                if not isinstance(e, dict):
                    raise ObservationError(f"{where}: must hold a JSON object")
                for key in ("id", "episode_id", "timestep", "images"):
                    if key not in e:
                        raise ObservationError(f"{where}: field {key!r} is missing")
                if not isinstance(e.get("id"), str):
                    raise ObservationError(f"{where}: field 'id' must be a string")
                if e["id"] in seen:
                    raise ObservationError(f"{where}: field 'id': duplicate id {e['id']!r}")
                seen.add(e["id"])
                if not isinstance(e["images"], dict):
                    raise ObservationError(f"{where}: field 'images' must map camera names to files")
                missing = set(self.camera_shapes) - set(e["images"])
                if missing:
                    raise ObservationError(f"{where}: field 'images': missing camera(s) {sorted(missing)}")
                for cam in self.camera_shapes:
                    _check_inside(e["images"][cam], f"{where}: field 'images.{cam}'")
                entries.append(e)
        if self.manifest.get("count") not in (None, len(entries)):
            raise ObservationError(f"{ipath}: holds {len(entries)} observations, manifest says {self.manifest['count']}")
        return entries

    # --- Sequence protocol -------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        e = self._entries[i]
        images = {}
        for cam, (h, w) in self.camera_shapes.items():
            img = load_png(self.image_path(i, cam), where=f"observation {e['id']} camera {cam!r}")
            if img.shape[:2] != (h, w):
                raise ObservationError(f"{self.root / e['images'][cam]}: observation {e['id']} camera {cam!r}: "
                                       f"shape {img.shape[:2]}, manifest says {(h, w)}")
            images[cam] = img
        proprio = None if self._proprio is None else np.array(self._proprio[i])
        return Observation(e["episode_id"], e["timestep"], images, proprio,
                           Instruction.from_json(e.get("instruction")), dict(e.get("metadata") or {}), id=e["id"])

    def __iter__(self) -> Iterator[Observation]:
        for i in range(len(self)):
            yield self[i]

    @property
    def ids(self) -> list[str]:
        return [e["id"] for e in self._entries]

    @property
    def cameras(self) -> list[str]:
        return list(self.camera_shapes)

    def entry(self, i: int) -> dict[str, Any]:
        """Observation ``i``'s index line (id, episode_id, timestep, images, instruction, metadata), undecoded."""
        return json.loads(json.dumps(self._entries[i]))

    def proprio_row(self, i: int) -> np.ndarray | None:
        """Observation ``i``'s proprioception without decoding its images (None if the set has none)."""
        return None if self._proprio is None else np.array(self._proprio[i])

    def image_path(self, i: int, camera: str) -> Path:
        """The PNG file of observation ``i``'s ``camera`` image (for hashing without decoding).

        Always inside the set's folder: the index names no absolute path or ``..`` (checked when it
        is read) and a symlink may not lead outside either."""
        try:
            path = self.root / self._entries[i]["images"][camera]
        except KeyError:
            raise ObservationError(f"{self.root}: observation {self._entries[i]['id']}: no camera {camera!r}") from None
        if not self._real(path).is_relative_to(self._real_root):
            raise ObservationError(f"{path}: observation {self._entries[i]['id']} camera {camera!r}: the image "
                                   f"leads outside the set's folder {self.root} (a symlink)")
        return path

    def _real(self, path: Path) -> Path:
        """``path.resolve()``, with each folder resolved once (a set has thousands of images in a few
        folders; resolving each image's whole path was a tenth of a cached rerun)."""
        folders = self.__dict__.setdefault("_real_folders", {})
        if path.parent not in folders:
            folders[path.parent] = path.parent.resolve()
        return path.resolve() if path.is_symlink() else folders[path.parent] / path.name

    def image_bytes(self, i: int, camera: str) -> bytes:
        """The undecoded file of observation ``i``'s ``camera`` image; a missing or unreadable file,
        or one that is not a regular file (a FIFO), raises ObservationError naming it."""
        return read_image_file(self.image_path(i, camera), f"observation {self._entries[i]['id']} camera {camera!r}")

    def index_of(self, obs_id: str) -> int:
        for i, e in enumerate(self._entries):
            if e["id"] == obs_id:
                return i
        raise KeyError(obs_id)

    def batches(self, batch_size: int) -> Iterator[list[Observation]]:
        """Yield lists of at most ``batch_size`` observations (memory bounded by the batch)."""
        for start in range(0, len(self), batch_size):
            yield self[start:start + batch_size]

    def validate(self) -> None:
        """Decode every image and check every shape (reading is lazy, so errors otherwise surface late)."""
        for _ in self:
            pass

    # --- writing -----------------------------------------------------------------------------
    @staticmethod
    def write(root: str | os.PathLike, observations: Iterable[Observation]) -> "ObservationSet":
        """Write observations (any iterable, streamed) to ``root`` and return the loaded set."""
        writer = ObservationSetWriter(root)
        for obs in observations:
            writer.add(obs)
        return writer.close()


class ObservationSetWriter:
    """Streams observations to disk; ``close()`` writes the manifest and returns the set."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._index = (self.root / "observations.jsonl.tmp").open("w")
        self._shapes: dict[str, tuple[int, int]] | None = None
        self._proprio: list[np.ndarray] = []
        self._has_proprio: bool | None = None
        self._ids: set[str] = set()

    def add(self, obs: Observation) -> None:
        shapes = {c: tuple(img.shape[:2]) for c, img in obs.images.items()}
        if self._shapes is None:
            self._shapes = shapes
        elif shapes != self._shapes:
            raise ObservationError(f"observation {obs.id}: cameras/shapes {shapes} differ from the set's {self._shapes}")
        if obs.id in self._ids:
            raise ObservationError(f"observation {obs.id}: duplicate id")
        self._ids.add(obs.id)
        has = obs.proprio is not None
        if self._has_proprio is None:
            self._has_proprio = has
        elif has != self._has_proprio:
            raise ObservationError(f"observation {obs.id}: proprio must be present on all observations or none")
        if has and self._proprio:
            first, cur = self._proprio[0], np.asarray(obs.proprio)
            if cur.shape != first.shape or cur.dtype != first.dtype:
                raise ObservationError(f"observation {obs.id}: field 'proprio' is {cur.dtype} {cur.shape}, "
                                       f"the set's is {first.dtype} {first.shape}")
        rel = {}
        for cam, img in obs.images.items():
            if not isinstance(cam, str) or not _SAFE_ID.fullmatch(cam) or cam in (".", ".."):
                raise ObservationError(f"observation {obs.id}: camera name {str(cam)[:80]!r}: use letters, digits, "
                                       f"'.', '_' and '-' only (it names the image's file)")
            rel[cam] = f"images/{obs.id}/{cam}.png"
            save_png(img, self.root / rel[cam])
        if has:
            self._proprio.append(np.asarray(obs.proprio))
        entry = {"id": obs.id, "episode_id": obs.episode_id, "timestep": obs.timestep, "images": rel,
                 "instruction": None if obs.instruction is None else obs.instruction.to_json(),
                 "metadata": obs.metadata}
        self._index.write(json.dumps(entry) + "\n")

    def close(self) -> ObservationSet:
        self._index.close()
        if self._shapes is None:
            raise ObservationError(f"{self.root}: cannot write an empty observation set")
        manifest = {"format": FORMAT, "version": VERSION,
                    "cameras": {c: list(s) for c, s in self._shapes.items()},
                    "proprio_dim": None, "proprio_dtype": None, "count": len(self._ids)}
        if self._has_proprio:
            arr = np.stack(self._proprio)
            np.save(self.root / "proprio.npy", arr, allow_pickle=False)
            manifest["proprio_dim"], manifest["proprio_dtype"] = int(arr.shape[1]), str(arr.dtype)
        os.replace(self.root / "observations.jsonl.tmp", self.root / "observations.jsonl")
        (self.root / "manifest.json").write_text(json.dumps(manifest, indent=2))
        return ObservationSet(self.root)

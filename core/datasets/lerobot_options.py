"""What to read of a LeRobot dataset: ``LeRobotOptions`` = the cameras (feature key -> camera
name; default every image and video feature, ``observation.images.<name>`` -> ``<name>``), the
timesteps of each episode (``Timesteps``) and the episodes (``Episodes``), parsed from user values
(config fields, CLI options) into canonical specs; a bad value is one ``LeRobotError`` line naming
the option.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from .lerobot_meta import CAMERA_PREFIX, LeRobotError

_CAMERA_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class Timesteps:
    """Which frames of each episode: indices (negative ones count from the end), every N-th, or all.

    ``spec`` is canonical: ``"0"``, ``"0,5,-1"``, ``"every:5"`` or ``"all"``."""

    spec: str = "0"

    @classmethod
    def parse(cls, value: Any, where: str = "timesteps") -> "Timesteps":
        bad = LeRobotError(f"{where} must be 'all', 'every:N', or frame indices such as 0 or '0,5,-1' "
                           f"(negative ones count from the episode's end), got {value!r}")
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            return cls(str(value))
        if isinstance(value, (list, tuple)):
            if not value or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise bad
            return cls(",".join(str(v) for v in value))
        if not isinstance(value, str):
            raise bad
        text = value.strip().lower().replace(" ", "")
        named = {"all": "all", "first": "0", "last": "-1"}
        if text in named:
            return cls(named[text])
        m = re.fullmatch(r"every:?(\d+)", text)
        if m:
            n = int(m.group(1))
            if n < 1:
                raise bad
            return cls("all" if n == 1 else f"every:{n}")
        try:
            steps = [int(p) for p in text.split(",")]
        except ValueError:
            raise bad from None
        return cls(",".join(str(t) for t in steps))

    def frames(self, length: int) -> tuple[list[int], int]:
        """(the frame indices of an episode of ``length`` frames, in order; how many fell outside it)."""
        if self.spec == "all":
            return list(range(length)), 0
        if self.spec.startswith("every:"):
            return list(range(0, length, int(self.spec[6:]))), 0
        asked = [int(t) for t in self.spec.split(",")]
        inside = {t if t >= 0 else length + t for t in asked if -length <= t < length}
        return sorted(inside), len(asked) - sum(-length <= t < length for t in asked)


@dataclass(frozen=True)
class Episodes:
    """Which episodes: ``"all"``, a split of info.json (``"train"``), or indices and half-open
    ranges (``"0:8"``, ``"0,3,7:10"``)."""

    spec: str = "all"

    @classmethod
    def parse(cls, value: Any, where: str = "episodes") -> "Episodes":
        bad = LeRobotError(f"{where} must be 'all', a split name of meta/info.json, or episode indices and "
                           f"ranges such as '0:8' or '0,3,7:10', got {value!r}")
        if value is None:
            return cls("all")
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            value = str(value)
        elif isinstance(value, (list, tuple)):
            if not value or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise bad
            value = ",".join(str(v) for v in value)
        if not isinstance(value, str) or not value.strip():
            raise bad
        text = value.strip().replace(" ", "")
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", text):
            return cls(text)  # "all" or a split name (checked against the dataset when read)
        if not re.fullmatch(r"\d+(:\d+)?(,\d+(:\d+)?)*", text):
            raise bad
        return cls(text)

    def select(self, available: Sequence[int], splits: Mapping[str, Any], where: str, info_where: str) -> list[int]:
        """The chosen episode indices, in dataset order; an unknown one raises LeRobotError naming
        ``where`` (the episode table), an unknown split naming ``info_where`` (info.json)."""
        if self.spec == "all":
            return list(available)
        spec = self.spec
        if spec[0].isalpha() or spec[0] == "_":
            if spec not in splits:
                raise LeRobotError(f"{info_where}: no split {spec!r} in its field 'splits' "
                                   f"(it has: {', '.join(splits) or 'none'})")
            spec = str(splits[spec])
        wanted: set[int] = set()
        for part in spec.split(","):
            lo, _, hi = part.partition(":")
            wanted.update(range(int(lo), int(hi)) if hi else [int(lo)])
        have = set(available)
        missing = sorted(wanted - have)
        if missing:
            raise LeRobotError(f"{where}: no episode {missing[0]} (field 'episode_index' holds "
                               f"{min(have)}..{max(have)}, {len(have)} episodes)")
        return [e for e in available if e in wanted]


def default_camera_name(key: str) -> str:
    """``observation.images.<name>`` -> ``<name>``; any other key -> its dots as underscores."""
    return key[len(CAMERA_PREFIX):] if key.startswith(CAMERA_PREFIX) else key.replace(".", "_")


def parse_cameras(value: Any, where: str = "cameras") -> tuple[tuple[str, str], ...] | None:
    """Camera choice as ((feature key, camera name), ...), or None for every image/video feature.

    Accepts a mapping {key: name}, a list of ``key`` or ``key=name``, or that list comma-separated."""
    if value is None:
        return None
    if isinstance(value, str):
        value = [p for p in value.split(",") if p.strip()]
    if isinstance(value, Mapping):
        pairs = list(value.items())
    elif isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        pairs = []
        for item in value:
            key, _, name = item.strip().partition("=")
            pairs.append((key.strip(), name.strip() or default_camera_name(key.strip())))
    else:
        raise LeRobotError(f"{where} must map feature keys to camera names, or list keys "
                           f"('observation.images.top' or 'observation.images.top=overhead'), got {value!r}")
    if not pairs:
        raise LeRobotError(f"{where}: name at least one camera key")
    names = []
    for key, name in pairs:
        if not isinstance(key, str) or not key or not isinstance(name, str) or not _CAMERA_NAME.match(name):
            raise LeRobotError(f"{where}: {key!r} -> {name!r}: camera names use letters, digits, '_' and '-'")
        names.append(name)
    if len(set(names)) != len(names) or len({k for k, _ in pairs}) != len(pairs):
        raise LeRobotError(f"{where} names a camera or a key twice: {pairs}")
    return tuple((str(k), str(n)) for k, n in pairs)


@dataclass(frozen=True)
class LeRobotOptions:
    """Which cameras (None: every image/video feature), timesteps and episodes to read."""

    cameras: tuple[tuple[str, str], ...] | None = None
    timesteps: Timesteps = Timesteps()
    episodes: Episodes = Episodes()

    @classmethod
    def parse(cls, cameras: Any = None, timesteps: Any = "0", episodes: Any = None,
              where: str = "") -> "LeRobotOptions":
        """From user values; errors name ``<where>cameras`` etc. (e.g. where = "--", or a config field)."""
        return cls(parse_cameras(cameras, f"{where}cameras"), Timesteps.parse(timesteps, f"{where}timesteps"),
                   Episodes.parse(episodes, f"{where}episodes"))

    def to_json(self) -> dict[str, Any]:
        return {"cameras": None if self.cameras is None else dict(self.cameras),
                "timesteps": self.timesteps.spec, "episodes": self.episodes.spec}

"""What to read of a LeRobot dataset: ``LeRobotOptions`` = the cameras (feature key -> camera
name; default every image and video feature, ``observation.images.<name>`` -> ``<name>``), the
timesteps of each episode (``Timesteps``) and the episodes (``Episodes``), parsed from user values
(config fields, CLI options) into canonical specs; a bad value is one ``LeRobotError`` line naming
the option.
"""
from __future__ import annotations

import bisect
import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from .lerobot_meta import CAMERA_PREFIX, MAX_INDEX, LeRobotError

_CAMERA_NAME = re.compile(r"[A-Za-z0-9_\-]+")
_RANGES = re.compile(r"\d+(:\d+)?(,\d+(:\d+)?)*")
MAX_SPEC_CHARS = 100_000  # an episode or timestep spec longer than this is refused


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

    def frames(self, length: int) -> tuple[Sequence[int], int]:
        """(the frame indices of an episode of ``length`` frames, in order; how many fell outside it).

        ``all`` and ``every:N`` give a ``range`` (nothing is allocated for a long episode)."""
        if self.spec == "all":
            return range(length), 0
        if self.spec.startswith("every:"):
            return range(0, length, int(self.spec[6:])), 0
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
        if len(text) > MAX_SPEC_CHARS or not _RANGES.fullmatch(text):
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
        if not isinstance(spec, str) or len(spec) > MAX_SPEC_CHARS or not _RANGES.fullmatch(spec.replace(" ", "")):
            raise LeRobotError(f"{info_where}: field 'splits': split {self.spec!r} is {str(spec)[:80]!r}, not episode "
                               f"indices and ranges such as '0:8'")
        return select_ranges(spec.replace(" ", ""), available, where)


def select_ranges(spec: str, available: Sequence[int], where: str) -> list[int]:
    """The episodes of ``available`` that ``spec`` (indices and half-open ranges, checked) names, in
    dataset order; one it names that is not there raises LeRobotError. Ranges are never expanded:
    ``0:100000000000`` costs what the dataset's own episodes cost."""
    have = sorted(set(available))
    ranges = []
    for part in spec.split(","):
        lo, _, hi = part.partition(":")
        if len(lo) > 12 or len(hi) > 12 or int(lo) > MAX_INDEX or (hi and int(hi) > MAX_INDEX + 1):
            raise LeRobotError(f"{where}: episode {part[:40]!r} is past the largest index this reader reads "
                               f"({MAX_INDEX})")
        a = int(lo)
        ranges.append((a, int(hi) if hi else a + 1))
    merged: list[list[int]] = []
    for a, b in sorted(r for r in ranges if r[0] < r[1]):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    wanted: set[int] = set()
    for a, b in merged:
        i, j = bisect.bisect_left(have, a), bisect.bisect_left(have, b)
        if j - i < b - a:  # some index in [a, b) is not there: the first one
            expected = a
            while i < j and have[i] == expected:
                i, expected = i + 1, expected + 1
            raise LeRobotError(f"{where}: no episode {expected} (field 'episode_index' holds "
                               f"{min(have)}..{max(have)}, {len(have)} episodes)" if have else
                               f"{where}: no episode {expected} (the episode table is empty)")
        wanted.update(have[i:j])
    return [e for e in available if e in wanted]


def default_camera_name(key: str) -> str:
    """``observation.images.<name>`` -> ``<name>``; ``observation.<name>`` (LeRobot's single-camera
    ``observation.image``) -> ``<name>``; any other key as it is; then dots as underscores (``<name>``'s
    own dots too: a camera name is a file name, letters, digits, '_' and '-')."""
    for prefix in (CAMERA_PREFIX, "observation."):
        if key.startswith(prefix) and len(key) > len(prefix):
            key = key[len(prefix):]
            break
    return key.replace(".", "_")


def check_camera_name(name: Any, where: str) -> str:
    """A camera name (it names each image's file): letters, digits, '_' and '-'."""
    if not isinstance(name, str) or len(name) > 100 or not _CAMERA_NAME.fullmatch(name):
        text = repr(name) if len(repr(name)) <= 80 else repr(name)[:77] + "..."
        raise LeRobotError(f"{where}: camera name {text}: camera names use letters, digits, '_' and '-' "
                           f"(at most 100); name the camera (cameras = KEY=NAME)")
    return name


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
        if not isinstance(key, str) or not key or not isinstance(name, str) or not _CAMERA_NAME.fullmatch(name):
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

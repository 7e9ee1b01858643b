"""Test doubles for the pipeline: a fake editor, critic and embedder, and tiny observation sets.

Importable from tests (pytest puts this folder on sys.path) and from subprocesses that add it to
``sys.path`` themselves (the SIGKILL test). Never part of the package.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from roboart.core.critics.base import CRITICS, Critic, Decision
from roboart.core.editors.base import EDITORS, Candidate, Editor
from roboart.core.embedders.base import EMBEDDERS, PolicyEmbedder
from roboart.core.observations import Instruction, Observation, ObservationSet

HERE = Path(__file__).resolve().parent
CAMERAS = ("overhead", "wrist")

# marker values in pixel (0, 0, 1) of an *original* image that steer the FakeCritic
REJECT, RAISE, MALFORMED = 201, 202, 203

COLOURS = {"red": (1.0, 0.0, 0.0), "green": (0.0, 1.0, 0.0), "blue": (0.0, 0.0, 1.0)}


def _log(path: str | None, line: str) -> None:
    if path:
        with open(path, "a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())


class FakeEditor(Editor):
    """Tints the image towards the factor's colour; strength varies with the seed and index.

    ``delay`` seconds per call (to be killed mid-editing); every call is appended to ``calls``
    and, if given, to the file ``log`` (one line "factor camera seed" per call).
    """

    name = "fake-editor"

    def __init__(self, delay: float = 0.0, log: str | None = None, strength: float = 0.5) -> None:
        self.delay, self.log, self.strength = float(delay), log, float(strength)
        self.calls: list[tuple[str, str, int]] = []

    def edit(self, image, factor, camera, n, seed, instruction=None):
        if self.delay:
            time.sleep(self.delay)
        self.calls.append((factor.name, camera, int(seed)))
        rng = np.random.default_rng(seed)
        colour = np.array(COLOURS.get(str(factor.identity["params"].get("target_color")), (0.5, 0.5, 0.5)))
        out = []
        for j in range(n):
            s = self.strength * (0.5 + 0.5 * rng.random()) * (1 + j) / n
            img = image.astype(np.float64) * (1 - s) + 255 * colour * s
            img = np.clip(np.round(img), 0, 255).astype(np.uint8)
            img[0, 0, 1] = image[0, 0, 1]  # keep the critic's marker pixel
            out.append(Candidate(img, {"strength": float(s), "j": j}))
        _log(self.log, f"{factor.name} {camera} {seed}")
        return out

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "strength": self.strength}


class FakeCritic(Critic):
    """Accepts the strongest candidate unless the original's marker pixel says otherwise."""

    name = "fake-critic"

    def __init__(self, log: str | None = None) -> None:
        self.log = log
        self.calls: list[tuple[str, str]] = []

    def judge(self, original, candidates, instruction, context=None):
        ctx = context or {}
        self.calls.append((ctx.get("factor", {}).get("name"), ctx.get("camera")))
        _log(self.log, f"{ctx.get('factor', {}).get('name')} {ctx.get('camera')}")
        marker = int(original[0, 0, 1])
        if marker == RAISE:
            raise RuntimeError("the fake VLM timed out")
        if marker == MALFORMED:
            return Decision(True, len(candidates) + 3, "best is out of range")
        if marker == REJECT:
            return Decision(False, None, "no candidate shows the change")
        diffs = [float(np.abs(c.astype(int) - original.astype(int)).mean()) for c in candidates]
        best = int(np.argmax(diffs))
        return Decision(True, best, f"candidate {best} changes the image most ({diffs[best]:.1f})")


class FakeEmbedder(PolicyEmbedder):
    """A deterministic 'policy latent': 4x4 mean-pooled colours per camera (+ proprio). D = 48 * cams."""

    name = "fake-embedder"

    def __init__(self, batch_size: int = 8, offset: float = 0.0) -> None:
        self.batch_size, self.offset = int(batch_size), float(offset)
        self.calls = 0
        self.rows = 0

    def embed(self, observations: Sequence[Observation]) -> np.ndarray:
        self.calls += 1
        self.rows += len(observations)
        feats = []
        for obs in observations:
            parts = []
            for cam in sorted(obs.images):
                img = obs.images[cam].astype(np.float32) / 255.0  # (H, W, 3)
                h, w = img.shape[0] // 4 * 4, img.shape[1] // 4 * 4
                pooled = img[:h, :w].reshape(4, h // 4, 4, w // 4, 3).mean(axis=(1, 3))  # (4, 4, 3)
                parts.append(pooled.ravel())
            feats.append(np.concatenate(parts) + self.offset)
        X = np.stack(feats).astype(np.float32)
        self.dim = X.shape[1]
        return X

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "offset": self.offset}


def register_doubles() -> None:
    """Register the doubles by name (as a user's plugin would) in the package registries."""
    EDITORS.register("fake-editor", FakeEditor)
    CRITICS.register("fake-critic", FakeCritic)
    EMBEDDERS.register("fake-embedder", FakeEmbedder)


def make_observations(n: int, seed: int, size: int = 16, markers: dict[int, int] | None = None,
                      prefix: str = "ep", proprio: bool = True) -> list[Observation]:
    """n small nominal-looking observations: a pinkish mat, a few blocks, noise."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        images = {}
        for c, cam in enumerate(CAMERAS):
            img = np.empty((size, size, 3), np.uint8)
            img[:] = (200, 120, 160)
            for _ in range(3):
                y, x = rng.integers(0, size - 4, 2)
                img[y:y + 4, x:x + 4] = rng.integers(0, 255, 3)
            img = np.clip(img.astype(int) + rng.integers(-10, 10, img.shape), 0, 255).astype(np.uint8)
            img[0, 0, 1] = 100
            if markers and i in markers and cam == "overhead":
                img[0, 0, 1] = markers[i]
            images[cam] = img
        out.append(Observation(f"{prefix}{seed}_{i}", 0, images,
                               proprio=rng.normal(size=7).astype(np.float32) if proprio else None,
                               instruction=Instruction("overhead", (float(size / 2), float(size / 2)), "pick"),
                               metadata={"i": i}))
    return out


def make_sets(root: Path, n_nom: int = 24, n_val: int = 12, markers: dict[int, int] | None = None,
              size: int = 16) -> dict[str, Path]:
    """Write S_nom and S_val under ``root``; returns their paths."""
    paths = {"nominal": root / "nominal", "val": root / "val"}
    ObservationSet.write(paths["nominal"], make_observations(n_nom, seed=1, size=size, prefix="nom"))
    ObservationSet.write(paths["val"], make_observations(n_val, seed=2, size=size, markers=markers, prefix="val"))
    return paths


LIBRARY = """
cameras = ["overhead", "wrist"]

[[factor]]
name = "light_red"
category = "lighting"
params = { target_color = "red" }
prompts = { overhead = "make the light <target color>", wrist = "make the wrist light <target color>" }
instruction = "Change the lighting to <target color>"

[[factor]]
name = "mat_blue"
category = "background"
params = { target_color = "blue" }
prompts = { overhead = "make the mat <target color>", wrist = "make the mat <target color>" }
instruction = "Change the mat to <target color>"
"""


def write_config(root: Path, sets: dict[str, Path], n_per_factor: int = 100, r_nom: float = 0.75,
                 extra: str = "", policies: str | None = None, editor: str = 'name = "fake-editor"',
                 critic: str = 'name = "fake-critic"', name: str = "run.toml") -> Path:
    """A tiny run config using the doubles (registered under their names); ``editor`` / ``critic``:
    the body of those tables."""
    (root / "library.toml").write_text(LIBRARY)
    pol = policies if policies is not None else (
        '[[policies]]\nname = "toy"\nembedder = "fake-embedder"\nparams = { batch_size = 5 }\n')
    text = f"""
[observations]
nominal = "{os.path.relpath(sets['nominal'], root)}"
val = "{os.path.relpath(sets['val'], root)}"

[factors]
library = "library.toml"

[editor]
{editor}

[critic]
{critic}

[edit]
n_candidates = 3
n_per_factor = {n_per_factor}
seed = 7

{pol}
[scoring]
k = 3
r_nom = {r_nom}
{extra}
"""
    path = root / name
    path.write_text(text)
    return path


_ROBOART_RUN = """
import sys
sys.path.insert(0, {here!r})
from pipeline_doubles import register_doubles
register_doubles()
from roboart.cli import main
sys.exit(main(["run", {cfg!r}, "--out", {run!r}, "--quiet"]))
"""


def roboart_run(cfg: Path, run: Path, env: dict[str, str] | None = None):
    """`roboart run CFG --out RUN --quiet` in a subprocess that knows the doubles by name (to be killed)."""
    import subprocess
    import sys

    code = _ROBOART_RUN.format(here=str(HERE), cfg=str(cfg), run=str(run))
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env)

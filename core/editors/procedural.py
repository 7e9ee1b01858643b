"""The offline default editor: every edit program from its ops, no weights, no simulator.

It sees only the nominal image, the factor and the bundled sprites. A factor is an edit program
(``Factor.program``, ``core/programs/``): its ``ops``, or, for a factor written as a paper category,
the program the library read it as (lighting -> ``relight``, background -> ``resurface``,
distractor -> ``add_object``, person -> ``add_person``, geometry -> ``resurface + geometry``;
``programs/legacy.py``), which reproduces the paper's
twelve edits pixel for pixel. Each op's module documents its edit: ``relight`` (colour,
intensity, temperature, region), ``resurface`` (mat / table / floor, colour or pattern),
``add_object`` / ``add_person`` (sprites or generated shapes, count, placement, never over the
target keypoint), ``geometry`` (zoom in or out, shift, rotate) and ``camera`` (blur, noise,
exposure, haze, lens occlusion).

Candidate ``i`` of seed ``s`` draws its strengths and placements from ``default_rng([s, i])``,
shared by the program's ops in order: the same (seed, i) always gives the same image, different
seeds different ones. Ops restricted to other cameras (``cameras = ["overhead"]``) are skipped.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..factors import Factor, FactorError
from ..programs import EditContext
from ..programs.geometry import zoom_on
from ..programs.objects import composite, place
from ..programs.relight import lighting
from ..programs.resurface import recolor_mat
from .base import Candidate, Editor
from .mat import EditError, Mat, MatNotFoundError, find_mat, keypoint_for
from .prompt_parser import PromptError, interpret_prompt, parse_prompt
from .sprites import sprites_hash

__all__ = ["ProceduralEditor", "interpret_prompt", "parse_prompt", "PromptError", "EditError",
           "MatNotFoundError", "lighting", "recolor_mat", "zoom_on", "place", "composite"]

VERSION = 1  # bump when an edit's pixels change for the same inputs (enters config(), the cache key)


class ProceduralEditor(Editor):
    """Offline edits by category. Ranges are (low, high) drawn uniformly per candidate."""

    name = "procedural"

    def __init__(self, light_strength: tuple[float, float] = (0.6, 0.85),
                 mat_strength: tuple[float, float] = (0.85, 1.0),
                 large_size: tuple[float, float] = (0.28, 0.36),
                 person_size: tuple[float, float] = (0.45, 0.6),
                 zoom_jitter: float = 0.15) -> None:
        # light_strength: blend weight of the coloured light; appendix A asks for "extremely intense"
        self.light_strength = tuple(float(v) for v in light_strength)
        # mat_strength: blend weight of the new mat colour (1 = fully replaced)
        self.mat_strength = tuple(float(v) for v in mat_strength)
        # large_size / person_size: sprite height as a fraction of min(H, W) / of H ("larger than any
        # object at the edge of the mat")
        self.large_size = tuple(float(v) for v in large_size)
        self.person_size = tuple(float(v) for v in person_size)
        # zoom_jitter: candidates use 1 + (zoom - 1) * U(1 - j, 1 + j)
        self.zoom_jitter = float(zoom_jitter)
        for field in ("light_strength", "mat_strength", "large_size", "person_size"):
            lo, hi = getattr(self, field)
            if not 0 < lo <= hi <= 1:
                raise FactorError(f"ProceduralEditor: field {field!r} must satisfy 0 < low <= high <= 1, got {(lo, hi)}")

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "version": VERSION, "light_strength": list(self.light_strength),
                "mat_strength": list(self.mat_strength), "large_size": list(self.large_size),
                "person_size": list(self.person_size), "zoom_jitter": self.zoom_jitter,
                "sprites": sprites_hash()}

    # -- entry points ---------------------------------------------------------------------------

    def edit(self, image: np.ndarray, factor: Factor, camera: str, n: int, seed: int,
             instruction: Any | None = None) -> list[Candidate]:
        img = _check(image)
        keypoint = keypoint_for(instruction, camera)
        scene = _Scene(img, camera)  # the mat is found once for all candidates
        program = factor.program.for_camera(camera)
        out = []
        for i in range(int(n)):
            rng = np.random.default_rng([int(seed) % 2 ** 63, i])  # any int seed, negative ones too
            edited, params = self._one(scene, program, camera, rng, keypoint)
            # the record as earlier releases wrote it (the written category: a label; the program decides)
            params.update(category=factor.identity["category"], seed=int(seed), index=i, program=program.to_json())
            out.append(Candidate(edited, params))
        return out

    def edit_prompt(self, image: np.ndarray, text: str, camera: str, n: int = 4, seed: int = 0,
                    instruction: Any | None = None) -> tuple[list[Candidate], Factor, str]:
        """Edit with a typed prompt: (candidates, the inferred factor, "understood: ..." line)."""
        factor, understood = interpret_prompt(text, cameras=(camera,))
        return self.edit(image, factor, camera, n, seed, instruction), factor, understood

    def _one(self, scene, program, camera, rng, keypoint):
        """Apply the program's ops in order, all drawing from the candidate's generator."""
        ctx = EditContext(scene.image, camera, keypoint, self, scene)
        steps = [op.apply(ctx, rng) for op in program.ops]
        params = dict(steps[0]) if len(steps) == 1 else {"steps": steps}
        if len(steps) == 2 and not set(steps[0]) & set(steps[1]):
            params = {**steps[0], **steps[1]}  # e.g. the table height's recolour + zoom, flat as before
        return ctx.image.copy() if ctx.image is scene.image else ctx.image, params


class _Scene:
    """The input image and, computed on first use, its mat (or the MatNotFoundError to re-raise)."""

    def __init__(self, image: np.ndarray, camera: str) -> None:
        self.image, self.camera = image, camera
        self._mat: Mat | MatNotFoundError | None = None

    def mat(self) -> Mat:
        if self._mat is None:
            try:
                self._mat = find_mat(self.image, self.camera)
            except MatNotFoundError as exc:
                self._mat = exc
        if isinstance(self._mat, MatNotFoundError):
            raise self._mat
        return self._mat


# -- the edits, as plain functions (the critic's tests and the benchmark call them too) ----------
# They live with their ops in core/programs/ and are re-exported here for earlier callers.
def _check(image: Any) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        shape = getattr(image, "shape", None)
        raise EditError(f"the procedural editor needs an (H, W, 3) uint8 image, got {type(image).__name__} {shape}")
    return image


"""The cache keys of one factor's cells: its edits' and its critic decisions' (core/cachekeys.py).

An edit's key covers the original image, the prompt, the factor, the camera, the editor's
``config()``, the number of candidates, the seed and the observation's instruction; a decision's
key covers the edit's key, the original, the candidates, the factor's instruction, the critic's
``config()`` and the context the critic is given. Most of that is the same in every cell of a
factor, so it is encoded once here and each cell costs a hash: a cached factor of 200 cells is
thousands of keys, and JSON-encoding the factor, editor and critic for each was most of a cached
rerun. The text hashed is byte for byte what ``cache_key(**parts)`` hashes.
"""
from __future__ import annotations

import hashlib
import json
from json.encoder import encode_basestring_ascii as _str
from typing import Any, Mapping, Sequence

from ..cachekeys import cache_key_encoded, canonical_json, canonical_object
from ..observations import Instruction


def derive_seed(run_seed: int, obs_id: str, factor: str, camera: str) -> int:
    """A per-edit seed in [0, 2**31) from (run seed, obs id, factor, camera)."""
    # canonical_json([int(run_seed), obs_id, factor, camera]), written out (a call per edit key)
    text = f"[{int(run_seed)},{_str(str(obs_id))},{_str(str(factor))},{_str(str(camera))}]"
    h = hashlib.sha256(text.encode()).digest()
    return int.from_bytes(h[:4], "big") & 0x7FFFFFFF


def critic_keypoint(ins: Instruction | None, camera: str) -> list[float] | None:
    """The instruction's keypoint as the critic's context gives it: only in the camera it was marked in."""
    if ins is not None and ins.keypoint is not None and ins.camera in (None, camera):
        return [float(ins.keypoint[0]), float(ins.keypoint[1])]
    return None


class CellKeys:
    """``edit(i, camera)`` and ``critique(...)`` keys of ``factor``'s cells for the edit ``stage``
    (its run's edit set, editor, critic and edit settings, as they are when this is made)."""

    def __init__(self, stage: Any, factor: Any) -> None:
        self.stage = stage
        self.set = stage.sets.observation_set("edit")
        self.factor = stage.for_cameras(factor)
        f = self.factor
        self._factor_json = canonical_json(f.identity)
        self._edit_parts = {"stage": canonical_json("edit"), "factor": self._factor_json,
                            "editor": canonical_json(stage.ctx.editor_config()),
                            "n": canonical_json(stage.config.edit.n_candidates)}
        self._critique_parts = {"stage": canonical_json("critique"), "instruction": canonical_json(factor.instruction),
                                "critic": canonical_json(stage.ctx.critic_config())}
        self._edits: dict[tuple[int, str], tuple[str, int]] = {}
        self._contexts: dict[tuple[int, str], str] = {}
        self._prompts: dict[str, str] = {}

    def _instruction(self, i: int) -> str:
        return self.set.instructions[i]

    def _prompt(self, camera: str) -> str:
        if camera not in self._prompts:
            self._prompts[camera] = canonical_json(self.factor.prompt(camera))
        return self._prompts[camera]

    def _original(self, i: int, camera: str) -> str:
        return _str(self.set.image_hashes[i][camera])  # what canonical_json writes for a str

    def edit(self, i: int, camera: str) -> tuple[str, int]:
        """The cache key and seed of the edit of observation ``i`` (of the edit set) seen by ``camera``."""
        cell = (i, camera)
        if cell not in self._edits:
            seed = derive_seed(self.stage.config.edit.seed, self.set.data.ids[i], self.factor.name, camera)
            key = cache_key_encoded({**self._edit_parts, "original": self._original(i, camera),
                                     "prompt": self._prompt(camera), "camera": _str(camera),
                                     "seed": str(int(seed)), "instruction": self._instruction(i)})
            self._edits[cell] = (key, seed)
        return self._edits[cell]

    def context_json(self, i: int, camera: str) -> str:
        """The canonical JSON of the critic's context (``EditStage.critic_context``) on observation ``i``."""
        cell = (i, camera)
        if cell not in self._contexts:
            kp = critic_keypoint(Instruction.from_json(json.loads(self._instruction(i))), camera)
            self._contexts[cell] = canonical_object({"factor": self._factor_json, "camera": _str(camera),
                                                     "keypoint": canonical_json(kp)})
        return self._contexts[cell]

    def critique(self, i: int, camera: str, edit_key: str, blobs: Sequence[str],
                 context: Mapping[str, Any] | str) -> str:
        """The cache key of the critic's decision on the candidates ``blobs`` of edit ``edit_key``
        (``context``: the critic's context, or its canonical JSON from ``context_json``)."""
        ctx = context if isinstance(context, str) else canonical_json(dict(context))
        return cache_key_encoded({**self._critique_parts, "edit": _str(edit_key), "original": self._original(i, camera),
                                  "candidates": "[" + ",".join(_str(str(b)) for b in blobs) + "]", "context": ctx})

"""The run's inputs: the factor library, the three observation sets and the edit subset.

Each set ("nominal" S_nom, "val" S_val, "edit") is loaded, its images hashed (the edit set's copied
into the run store: the dashboard reviews them) and each observation fingerprinted as a policy sees
it, then recorded in the store, once per pipeline. ``n_per_factor`` observations are edited per
factor: a subset of the edit set drawn with the run seed (nested: raising it reuses earlier edits),
the whole set when smaller.

The checks on the inputs live here too: the three sets have the same cameras, S_nom and S_val share
no observation, and a run directory that holds edits gets the same edit work (editor, critic, edit
seed, candidate count, edit set) unless ``allow_config_change``.

Inputs: the run context (config: the factor library, the sets' paths, ``edit``; the store: what
it recorded of earlier runs). Outputs: :class:`SetInfo` per set (recorded in the store), the edit
subset's indices, the selected factors; a ``PipelineError`` when a check fails.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..cachekeys import cache_key, canonical_json, sha256_bytes
from ..datasets.sources import open_observations
from ..factors import Factor, FactorLibrary
from ..filedigests import file_stat
from ..observations import ObservationSet
from . import PipelineError
from .context import RunContext


def fingerprint(images: Mapping[str, str], proprio: np.ndarray | None, instruction: Any,
                features: Any = None) -> str:
    """Identity of an observation as a policy sees it: image hashes, proprio bytes, instruction and
    (only where it has them: other observations keep their keys) a LeRobot dataset's other features."""
    p = None
    if proprio is not None:
        a = np.ascontiguousarray(proprio)
        p = [str(a.dtype), list(a.shape), sha256_bytes(a.tobytes())]
    if features:
        return cache_key(images=dict(images), proprio=p, instruction=instruction, features=features)
    return cache_key(images=dict(images), proprio=p, instruction=instruction)


def entry_features(entry: Mapping[str, Any]) -> Any:
    """The ``metadata["features"]`` an observation set's entry holds (LeRobot's observation.* features)."""
    return (entry.get("metadata") or {}).get("features")


@dataclass
class SetInfo:
    """One observation set as the run uses it: ids, per-camera image hashes, fingerprints."""

    name: str
    data: ObservationSet
    image_hashes: list[dict[str, str]]
    fingerprints: list[str]
    proprio_digests: list[Any] = field(default_factory=list)
    instructions: list[str] = field(default_factory=list)  # each entry's instruction, as canonical JSON


class SetsStage:
    """The factor library, the observation sets, the edit subset, their checks (module docstring)."""

    def __init__(self, ctx: RunContext) -> None:
        self.config, self.store, self.quiet = ctx.config, ctx.store, ctx.quiet
        self.allow_config_change = ctx.allow_config_change
        self._library: FactorLibrary | None = None
        self._sets: dict[str, SetInfo] = {}
        self._known_digests: dict[str, Any] | None = None  # the run's remembered file digests, read once

    @property
    def library(self) -> FactorLibrary:
        if self._library is None:
            self._library = FactorLibrary.load(self.config.factors.library)
        return self._library

    def selected_factors(self, names: Sequence[str] | None = None) -> list[Factor]:
        names = list(names) if names else (self.config.factors.names or self.library.names)
        return [self.library[n] for n in names]

    def observation_set(self, name: str) -> SetInfo:
        """"nominal", "val" or "edit", loaded, hashed (file bytes) and recorded in the store once."""
        if name not in self._sets:
            path = {"nominal": self.config.observations.nominal, "val": self.config.observations.val,
                    "edit": self.config.observations.edit_dir}[name]
            data = open_observations(path, quiet=self.quiet)
            copy_blobs = name == "edit"  # the originals the dashboard reviews travel with the run
            if self._known_digests is None:  # read once for the three sets
                self._known_digests = self.store.known_digests()
            known, fresh = self._known_digests, []  # unchanged files are not read again (filedigests.py)
            hashes, fps, rows, instructions = [], [], [], []
            for i, oid in enumerate(data.ids):
                imgs = {}
                for cam in data.cameras:
                    file = str(data.image_path(i, cam))
                    st, (was, digest) = file_stat(file), known.get(file, (None, ""))
                    if st is None or st != was or (copy_blobs and not self.store.has_blob(digest)):
                        raw = data.image_bytes(i, cam)
                        digest = self.store.put_png_bytes(raw) if copy_blobs else sha256_bytes(raw)
                        if st is not None:
                            fresh.append((file, st, digest))
                    imgs[cam] = digest
                entry = data.entry(i)
                fp = fingerprint(imgs, data.proprio_row(i), entry.get("instruction"), entry_features(entry))
                instructions.append(canonical_json(entry.get("instruction")))
                hashes.append(imgs)
                fps.append(fp)
                rows.append((oid, i, imgs, fp))
            if name == "edit":
                self._check_same_edit_set(rows)
            self.store.remember_digests(fresh)
            self.store.record_observations(name, data.root, rows)
            self._sets[name] = SetInfo(name, data, hashes, fps, instructions=instructions)
        return self._sets[name]

    def edit_indices(self) -> list[int]:
        """Which observations of the edit set are edited: n_per_factor of them, seeded, file order.

        The first n_per_factor of a seeded permutation: subsets are nested, so raising
        n_per_factor later reuses every edit already made.
        """
        n = len(self.observation_set("edit").data)
        m = self.config.edit.n_per_factor
        if m >= n:
            return list(range(n))
        perm = np.random.default_rng(self.config.edit.seed).permutation(n)
        return sorted(int(i) for i in perm[:m])

    def _refuse_change(self, what: str) -> None:
        n = len(self.store.edited_factors())
        raise PipelineError(f"{self.store.root}: this run directory holds another configuration's run ({what} "
                            f"changed), so its {n} edited factor(s) would no longer apply; run into a new "
                            f"--out, or pass --allow-config-change to run this configuration here anyway")

    def check_same_work(self) -> None:
        """Refuse a config whose editor, critic, edit seed or candidate count differ from those of the
        stored run's edits (scoring, policies, S_nom, S_val, n_per_factor and factors may change)."""
        old = self.store.config
        if self.allow_config_change or not old or not self.store.edited_factors():
            return
        new = self.config.to_json()

        def work(backend: Any) -> Any:  # what makes the edits (how many run at once does not)
            return {k: backend.get(k) for k in ("name", "params")} if isinstance(backend, Mapping) else backend

        changed = [k for k in ("editor", "critic") if canonical_json(work(old.get(k))) != canonical_json(work(new[k]))]
        changed += [f"edit.{k}" for k in ("n_candidates", "seed") if (old.get("edit") or {}).get(k) != new["edit"][k]]
        if changed:
            self._refuse_change(", ".join(changed))

    def _check_same_edit_set(self, rows: Sequence[tuple[str, int, Mapping[str, str], str]]) -> None:
        """The edit set must be the one the stored edits were made on (same ids, order and images)."""
        if self.allow_config_change or not self.store.edited_factors():
            return
        stored = self.store.observation_rows("edit")
        if stored and stored != [(oid, i, dict(imgs)) for oid, i, imgs, _ in rows]:
            self._refuse_change("the edit set")

    def check_disjoint_sets(self) -> None:
        """Refuse S_nom and S_val that share observations (same fingerprint: images, proprio, instruction).

        An S_val row that is also in S_nom is its own nearest neighbour and scores near 0, so the
        conformal tau comes out too low and every factor looks more anomalous than it is.
        """
        nom, val = self.observation_set("nominal"), self.observation_set("val")
        in_nom = set(nom.fingerprints)
        shared = [oid for oid, fp in zip(val.data.ids, val.fingerprints) if fp in in_nom]
        if shared:
            more = f" and {len(shared) - 3} more" if len(shared) > 3 else ""
            where = {n: str(getattr(self.config.observations, n)) for n in ("nominal", "val")}  # the dataset, not its cache
            raise PipelineError(f"S_val ({where['val']}) and S_nom ({where['nominal']}) share {len(shared)} of "
                                f"{len(val.fingerprints)} observation(s) (val ids {', '.join(shared[:3])}{more}): "
                                f"those score near 0 against S_nom and pull tau down; use disjoint sets")

    def check_cameras(self) -> list[str]:
        """The cameras of the run; S_nom, S_val and the edit set must all have the same ones."""
        cams = {n: self.observation_set(n).data.cameras for n in ("nominal", "val", "edit")}
        if len({tuple(sorted(c)) for c in cams.values()}) != 1:
            detail = "; ".join(f"{n} ({self.observation_set(n).data.root}): {c}" for n, c in cams.items())
            raise PipelineError(f"the observation sets have different cameras: {detail}")
        return cams["edit"]

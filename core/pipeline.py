"""The whole method, stage by stage, into a run store (paper Algorithm 1).

::

    edit       per observation x camera: Editor.edit -> n candidates (blobs + rows)
    critique   Critic.judge(original, candidates, factor.instruction, {factor, camera, keypoint})
    assemble   an observation is kept for a factor only if every camera has an accepted candidate
               (the effective decision: a human override wins over the critic)
    embed      S_nom, S_val and each factor's kept edited observations, per policy, batched
    score      kNN cosine (or another scorer) against S_nom
    calibrate  tau from the S_val scores (conformal, eq. 4)
    predict    alpha_f, 1 - alpha_f, interval, ranking; evaluated against truth.json if given

Every stage looks its cache key up in the store first (``cachekeys.cache_key`` of the inputs), so
re-running an unchanged run recomputes nothing and a killed run resumes where it stopped.
Per-edit seeds derive from (run seed, obs id, factor, camera), so an edit does not depend on the
order or the subset of work. ``n_per_factor`` observations are edited per factor: a subset of the
edit set drawn with the run seed (nested: raising it reuses earlier edits), the whole set when smaller.

A critic exception or malformed answer is recorded as a ``critic-failure`` decision (counted,
the observation discarded) and retried on the next run. An editor exception or malformed output
is counted as an edit failure, the observation is discarded for that factor, and it is retried
next run; only a ``BackendError`` (missing extra, weights, key) or an editor that fails
``MAX_FAILURES_WITHOUT_SUCCESS`` times before any success stops the run (finished work is kept).
``Pipeline.stats`` counts calls, cache hits and failures.

Use::

    pipe = Pipeline(RunConfig.load("run.toml"), RunStore.open("runs/x"))
    results = pipe.run()                    # {policy: predictions JSON}
    pipe.run_factor(factor)                 # one (e.g. typed) factor, then predictions again
    pipe.rescore("hybrid", r_nom=0.7)       # cheap: stored embeddings, new tau / k / n_nom
"""
from __future__ import annotations

import hashlib
import json
import logging
import threading
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from .cachekeys import cache_key, canonical_json, sha256_bytes
from .config import ConfigError, RunConfig
from .critics.base import CRITICS, Critic, Decision
from .datasets.sources import open_observations
from .editors.base import EDITORS, Candidate, Editor
from .embedders.base import EMBEDDERS, PolicyEmbedder
from .errors import RoboartError
from .evaluate import truth_nominal_success
from .factors import Factor, FactorLibrary
from .observations import Instruction, Observation, ObservationSet
from .progress import progress
from .registry import BackendError, BackendParamError, Registry
from .runstore import RunStore
from .secrets import redact

log = logging.getLogger("roboart.pipeline")

ProgressCallback = Callable[[str, int, int], None]
# an editor that fails this often before its first success is misconfigured: stop instead of
# burning through every observation (single failures are counted and retried next run)
MAX_FAILURES_WITHOUT_SUCCESS = 5


class PipelineError(RoboartError):
    """A run that cannot proceed (bad backend output, mismatched cameras, missing truth)."""


def check_run(config: RunConfig, factors: Sequence[str | Factor] | None = None, *,
              library: FactorLibrary | None = None, injected: Sequence[str] = ()) -> None:
    """What can be checked before any work (``roboart run`` calls it before it creates the run
    directory): backend names and parameter names, factor names, and ``k`` / ``n_nom`` against
    |S_nom|. Errors name the config field. ``injected``: "editor", "critic" or policy names whose
    backend object was passed in (not built from the config)."""
    backends = [("editor", "name", EDITORS, config.editor.name, config.editor.params),
                ("critic", "name", CRITICS, config.critic.name, config.critic.params)]
    backends += [(f"policies[{i}]", "embedder", EMBEDDERS, p.embedder, p.params)
                 for i, p in enumerate(config.policies)]
    for (where, key, registry, name, params), owner in zip(backends, ["editor", "critic"] +
                                                           [p.name for p in config.policies]):
        if owner not in injected:
            _check_backend(registry, name, params, where, key)
    library = library if library is not None else FactorLibrary.load(config.factors.library)
    for name in config.factors.names or []:
        if name not in library.names:
            raise ConfigError(f"config field 'factors.names': unknown factor {name!r}; the library has: "
                              f"{', '.join(library.names)}")
    for f in factors or []:
        if not isinstance(f, Factor):
            library[f]  # unknown factor -> one line naming the library's factors
    _check_sets(config)


def _check_backend(registry: Registry, name: str, params: Mapping[str, Any], where: str, key: str) -> None:
    try:
        registry.check(name, params)
    except BackendParamError as exc:
        raise ConfigError(f"config field '{where}.params.{exc.param}': {exc}") from None
    except BackendError as exc:
        raise ConfigError(f"config field '{where}.{key}': {exc}") from None


def _check_sets(config: RunConfig) -> None:
    """Read the three sets' indexes (no image: a path leading outside a set is refused here) and
    compare ``k`` and ``n_nom`` with |S_nom|."""
    obs = config.observations
    for path in dict.fromkeys([obs.val, obs.edit_dir]):
        open_observations(path)  # a LeRobot dataset is imported (once, cached) here
    sc, path = config.scoring, obs.nominal
    n = len(open_observations(path))
    if sc.n_nom is not None and sc.n_nom > n:
        raise ConfigError(f"config field 'scoring.n_nom' ({sc.n_nom}) is larger than |S_nom| = {n} "
                          f"observations in {path}")
    used = n if sc.n_nom is None else sc.n_nom
    if sc.score.startswith("knn") and sc.k > used:
        raise ConfigError(f"config field 'scoring.k' ({sc.k}) is larger than the {used} nominal observations "
                          f"it averages over (|S_nom| in {path}{'' if sc.n_nom is None else ', n_nom'})")


def derive_seed(run_seed: int, obs_id: str, factor: str, camera: str) -> int:
    """A per-edit seed in [0, 2**31) from (run seed, obs id, factor, camera)."""
    h = hashlib.sha256(canonical_json([int(run_seed), obs_id, factor, camera]).encode()).digest()
    return int.from_bytes(h[:4], "big") & 0x7FFFFFFF


def _fingerprint(images: Mapping[str, str], proprio: np.ndarray | None, instruction: Any) -> str:
    """Identity of an observation as a policy sees it: image hashes, proprio bytes, instruction."""
    p = None
    if proprio is not None:
        a = np.ascontiguousarray(proprio)
        p = [str(a.dtype), list(a.shape), sha256_bytes(a.tobytes())]
    return cache_key(images=dict(images), proprio=p, instruction=instruction)


@dataclass
class _SetInfo:
    """One observation set as the run uses it: ids, per-camera image hashes, fingerprints."""

    name: str
    data: ObservationSet
    image_hashes: list[dict[str, str]]
    fingerprints: list[str]
    proprio_digests: list[Any] = field(default_factory=list)


@dataclass
class FactorAssembly:
    """The edited observations of one factor that every camera's decision accepted."""

    factor: str
    kept: list[tuple[int, dict[str, str]]]  # (index in the edit set, {camera: candidate blob})
    n_discarded: int = 0
    n_critic_failures: int = 0
    n_missing: int = 0  # not edited (yet), e.g. an edit failure


class Pipeline:
    """Runs the method for one configuration into one run store (see the module docstring)."""

    def __init__(self, config: RunConfig, store: RunStore, quiet: bool = False, *,
                 editor: Editor | None = None, critic: Critic | None = None,
                 embedders: Mapping[str, PolicyEmbedder] | None = None, audit: bool = True,
                 allow_config_change: bool = False) -> None:
        self.config, self.store, self.quiet, self.audit = config, store, quiet, audit
        # run a config whose edit set, editor, critic or edit seed differ from the stored run's
        # (its earlier factors then no longer apply); refused by default
        self.allow_config_change = bool(allow_config_change)
        self.audit_error: str | None = None  # why audit.rrd could not be written (None: written or not tried)
        self.audit_path: Path | None = None  # audit.rrd once written
        self._editor, self._critic = editor, critic
        self._embedders: dict[str, PolicyEmbedder] = dict(embedders or {})
        self._sets: dict[str, _SetInfo] = {}
        self._policy_keys: dict[str, dict[str, Any]] = {}
        self._editor_cfg: dict[str, Any] | None = None
        self._critic_cfg: dict[str, Any] | None = None
        self._library: FactorLibrary | None = None
        self._lock = threading.RLock()
        self.stats: Counter[str] = Counter()

    # --- backends (created on first use: heavy imports stay lazy) ---------------------------
    @property
    def editor(self) -> Editor:
        if self._editor is None:
            self._editor = EDITORS.create(self.config.editor.name, **self.config.editor.params)
        return self._editor

    @property
    def critic(self) -> Critic:
        if self._critic is None:
            self._critic = CRITICS.create(self.config.critic.name, **self.config.critic.params)
        return self._critic

    def embedder(self, policy: str) -> PolicyEmbedder:
        if policy not in self._embedders:
            pc = self.config.policy(policy)
            self._embedders[policy] = EMBEDDERS.create(pc.embedder, **pc.params)
        return self._embedders[policy]

    def editor_config(self) -> dict[str, Any]:
        """The editor's ``config()``, taken once per pipeline (it enters every edit's cache key)."""
        if self._editor_cfg is None:
            self._editor_cfg = self.editor.config()
        return self._editor_cfg

    def critic_config(self) -> dict[str, Any]:
        if self._critic_cfg is None:
            self._critic_cfg = self.critic.config()
        return self._critic_cfg

    def policy_key(self, policy: str) -> dict[str, Any]:
        """The policy's identity in cache keys; taken once, before anything is embedded (an
        embedder that learns ``dim`` from its first batch must not change its key mid-run)."""
        if policy not in self._policy_keys:
            pc = self.config.policy(policy)
            self._policy_keys[policy] = {"name": pc.name, "embedder": pc.embedder, "params": pc.params,
                                         "config": self.embedder(policy).config()}
        return self._policy_keys[policy]

    # --- inputs -----------------------------------------------------------------------------
    @property
    def library(self) -> FactorLibrary:
        if self._library is None:
            self._library = FactorLibrary.load(self.config.factors.library)
        return self._library

    def selected_factors(self, names: Sequence[str] | None = None) -> list[Factor]:
        names = list(names) if names else (self.config.factors.names or self.library.names)
        return [self.library[n] for n in names]

    def observation_set(self, name: str) -> _SetInfo:
        """"nominal", "val" or "edit", loaded, hashed (file bytes) and recorded in the store once."""
        if name not in self._sets:
            path = {"nominal": self.config.observations.nominal, "val": self.config.observations.val,
                    "edit": self.config.observations.edit_dir}[name]
            data = open_observations(path, quiet=self.quiet)
            copy_blobs = name == "edit"  # the originals the dashboard reviews travel with the run
            hashes, fps, rows = [], [], []
            for i, oid in enumerate(data.ids):
                imgs = {}
                for cam in data.cameras:
                    raw = data.image_bytes(i, cam)
                    imgs[cam] = self.store.put_png_bytes(raw) if copy_blobs else sha256_bytes(raw)
                fp = _fingerprint(imgs, data.proprio_row(i), data.entry(i).get("instruction"))
                hashes.append(imgs)
                fps.append(fp)
                rows.append((oid, i, imgs, fp))
            if name == "edit":
                self._check_same_edit_set(rows)
            self.store.record_observations(name, data.root, rows)
            self._sets[name] = _SetInfo(name, data, hashes, fps)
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

    # --- running ----------------------------------------------------------------------------
    def run(self, factors: Sequence[str | Factor] | None = None,
            on_progress: ProgressCallback | None = None) -> dict[str, dict[str, Any]]:
        """Edit and critique the factors (default: the config's), then embed, score and predict.

        Returns {policy: predictions JSON} and writes predictions.json, report.md and audit.rrd.
        """
        injected = [n for n, b in (("editor", self._editor), ("critic", self._critic)) if b is not None]
        check_run(self.config, factors, library=self.library, injected=injected + list(self._embedders))
        with self._lock, self.store.lock(f"roboart run ({self.config.source or 'a pipeline'})"):
            self._check_same_work()
            self.observation_set("edit")  # refuses an edit set that would orphan the stored edits
            self.store.save_config(self.config.to_json())
            if factors:
                todo = [f if isinstance(f, Factor) else self.library[f] for f in factors]
            else:
                todo = self.selected_factors()
            self.check_cameras()
            self.check_disjoint_sets()
            for f in todo:
                self._edit_and_critique(f, on_progress)
            return self._predict_and_save(on_progress)

    def run_factor(self, factor: Factor, on_progress: ProgressCallback | None = None) -> dict[str, dict[str, Any]]:
        """Run one factor (e.g. typed in the dashboard) through every stage; predictions for all."""
        return self.run([factor], on_progress)

    def rescore(self, policy: str, r_nom: float | None = None, k: int | None = None, n_nom: int | None = None,
                source: str = "rescore") -> dict[str, Any]:
        """New threshold / k / |S_nom| from the stored embeddings only (no editing, no embedding)."""
        sc = self.config.scoring
        k = sc.k if k is None else int(k)
        if k < 1:
            raise ConfigError(f"config field 'scoring.k' must be >= 1, got {k}")
        if n_nom is not None and int(n_nom) < 1:
            raise ConfigError(f"config field 'scoring.n_nom' must be >= 1, got {n_nom}")
        if r_nom is not None and not 0 < float(r_nom) < 1:
            raise ConfigError(f"config field 'scoring.r_nom' must be a number in (0, 1), got {r_nom!r}")
        sets = {}
        for name in self.store.embedding_sets(policy):
            rec = self.store.embedding_record(policy, name)
            sets[name] = (rec["cache_key"], rec["ids"])
        if "nominal" not in sets or "val" not in sets:
            raise PipelineError(f"{self.store.root}: no stored nominal/val embeddings for policy {policy!r}; "
                                f"run `roboart run` first")
        assemblies = self._stored_assemblies(policy)
        factor_sets = {}
        for f in self.store.factors():
            if f.name in sets:
                factor_sets[f.name] = sets[f.name]
            elif f.name in assemblies:  # every edit discarded: still reported, as empty
                factor_sets[f.name] = ("", [])
        pred = self._score_and_predict(policy, sets["nominal"], sets["val"], factor_sets, assemblies,
                                       r_nom=r_nom, k=k, n_nom=n_nom if n_nom is not None else sc.n_nom,
                                       source=source)
        self._write_predictions({policy: pred})
        return pred

    # --- edit and critique ------------------------------------------------------------------
    def edit_key(self, factor: Factor, obs_index: int, camera: str) -> tuple[str, int]:
        s = self.observation_set("edit")
        obs_id = s.data.ids[obs_index]
        seed = derive_seed(self.config.edit.seed, obs_id, factor.name, camera)
        key = cache_key(stage="edit", original=s.image_hashes[obs_index][camera], prompt=factor.prompt(camera),
                        factor={"name": factor.name, "category": factor.category, "params": factor.params},
                        camera=camera, editor=self.editor_config(), n=self.config.edit.n_candidates, seed=seed,
                        instruction=s.data.entry(obs_index).get("instruction"))
        return key, seed

    def _context(self, factor: Factor, camera: str, ins: Instruction | None) -> dict[str, Any]:
        kp = None
        if ins is not None and ins.keypoint is not None and ins.camera in (None, camera):
            kp = [float(ins.keypoint[0]), float(ins.keypoint[1])]
        return {"factor": {"name": factor.name, "category": factor.category, "params": dict(factor.params)},
                "camera": camera, "keypoint": kp}

    def critique_key(self, factor: Factor, obs_index: int, camera: str, edit_key: str,
                     blobs: Sequence[str], context: Mapping[str, Any]) -> str:
        s = self.observation_set("edit")
        return cache_key(stage="critique", edit=edit_key, original=s.image_hashes[obs_index][camera],
                         candidates=list(blobs), instruction=factor.instruction, critic=self.critic_config(),
                         context=dict(context))

    def _refuse_change(self, what: str) -> None:
        n = len(self.store.edited_factors())
        raise PipelineError(f"{self.store.root}: this run directory holds another configuration's run ({what} "
                            f"changed), so its {n} edited factor(s) would no longer apply; run into a new "
                            f"--out, or pass --allow-config-change to run this configuration here anyway")

    def _check_same_work(self) -> None:
        """Refuse a config whose editor, critic, edit seed or candidate count differ from those of the
        stored run's edits (scoring, policies, S_nom, S_val, n_per_factor and factors may change)."""
        old = self.store.config
        if self.allow_config_change or not old or not self.store.edited_factors():
            return
        new = self.config.to_json()
        changed = [k for k in ("editor", "critic") if canonical_json(old.get(k)) != canonical_json(new[k])]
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
            raise PipelineError(f"S_val ({val.data.root}) and S_nom ({nom.data.root}) share {len(shared)} of "
                                f"{len(val.fingerprints)} observation(s) (val ids {', '.join(shared[:3])}{more}): "
                                f"those score near 0 against S_nom and pull tau down; use disjoint sets")

    def check_cameras(self) -> list[str]:
        """The cameras of the run; S_nom, S_val and the edit set must all have the same ones."""
        cams = {n: self.observation_set(n).data.cameras for n in ("nominal", "val", "edit")}
        if len({tuple(sorted(c)) for c in cams.values()}) != 1:
            detail = "; ".join(f"{n} ({self.observation_set(n).data.root}): {c}" for n, c in cams.items())
            raise PipelineError(f"the observation sets have different cameras: {detail}")
        return cams["edit"]

    def _edit_and_critique(self, factor: Factor, on_progress: ProgressCallback | None) -> None:
        s = self.observation_set("edit")
        missing = set(s.data.cameras) - set(factor.prompts)
        if missing:
            raise PipelineError(f"factor {factor.name!r}: field 'prompts' has no prompt for camera(s) "
                                f"{sorted(missing)} of the observations in {s.data.root}")
        self.store.save_factor(factor)
        cells = [(i, cam) for i in self.edit_indices() for cam in s.data.cameras]
        total = len(cells)
        obs_cache: dict[int, Observation] = {}

        def load(i: int) -> Observation:
            """Decode observation i only when a stage must run (a cached rerun decodes nothing)."""
            if i not in obs_cache:
                obs_cache.clear()  # cells are ordered by observation: memory stays at one observation
                obs_cache[i] = s.data[i]
            return obs_cache[i]

        for done, (i, cam) in enumerate(progress(cells, desc=f"edit+critique {factor.name}", total=total,
                                                 quiet=self.quiet), 1):
            key, seed = self.edit_key(factor, i, cam)
            cands, images = self.store.find_edit(key), None
            if cands is None:
                cands, images = self._edit_one(factor, load(i), i, cam, key, seed)
            else:
                self.stats["edit_cache_hits"] += 1
            if cands is not None:
                self._critique_one(factor, load, i, cam, key, cands, images)
            if on_progress:
                on_progress("edit", done, total)

    def _edit_one(self, factor: Factor, obs: Observation, i: int, cam: str, key: str,
                  seed: int) -> tuple[list[tuple[int, str, dict]] | None, list[np.ndarray] | None]:
        """Edit one cell and store it; returns (candidate rows, their images) or (None, None) on failure."""
        n = self.config.edit.n_candidates
        image = obs.images[cam]
        editor = self.editor
        self.stats["editor_calls"] += 1
        try:
            out = editor.edit(image, factor, cam, n, seed, obs.instruction)
            cands = _check_candidates(out, image, f"editor {editor.name!r} on {obs.id}/{factor.name}/{cam}")
        except BackendError:
            raise  # a missing extra, weights or key: the user's to fix, not one bad image
        except Exception as exc:  # one failed edit (a refused prompt, a timeout) must not stop the run
            self.stats["edit_failures"] += 1
            msg = redact(str(exc) if isinstance(exc, RoboartError) else f"{type(exc).__name__}: {exc}")
            log.warning("edit failed for %s/%s/%s (retried next run): %s", obs.id, factor.name, cam, msg)
            if self.stats["edit_failures"] >= MAX_FAILURES_WITHOUT_SUCCESS and not self.stats["edit_successes"]:
                raise PipelineError(f"{self.stats['edit_failures']} edits failed and none succeeded; "
                                    f"last: {msg}") from None
            return None, None
        self.stats["edit_successes"] += 1
        rows = self.store.save_edit(key, obs.id, factor.name, cam, self.observation_set("edit").image_hashes[i][cam],
                                    factor.prompt(cam), self.editor_config(), n, seed, [(c.image, c.params) for c in cands])
        return rows, [c.image for c in cands]

    def _critique_one(self, factor: Factor, load: Callable[[int], Observation], i: int, cam: str, edit_key: str,
                      cands: Sequence[tuple[int, str, dict]], images: list[np.ndarray] | None = None) -> Decision:
        s = self.observation_set("edit")
        ctx = self._context(factor, cam, Instruction.from_json(s.data.entry(i).get("instruction")))
        blobs = [h for _, h, _ in cands]
        key = self.critique_key(factor, i, cam, edit_key, blobs, ctx)
        found = self.store.find_decision(key)
        if found is not None and found.source != "critic-failure":
            self.stats["critic_cache_hits"] += 1
            return found
        if images is None:  # a cached edit: decode its candidates (fresh ones are still in memory)
            images = [self.store.load_image(h) for h in blobs]
        obs = load(i)
        self.stats["critic_calls"] += 1
        try:
            decision = self.critic.judge(obs.images[cam], images, factor.instruction, ctx)
            decision = _check_decision(decision, len(images))
        except BackendError:
            raise  # a missing extra, weights or key is the user's to fix, not a verdict
        except RoboartError as exc:
            decision = Decision(False, None, f"critic failed: {exc}", "critic-failure")
        except Exception as exc:
            decision = Decision(False, None, f"critic failed: {type(exc).__name__}: {exc}", "critic-failure")
        if decision.source == "critic-failure":
            self.stats["critic_failures"] += 1
        self.store.save_decision(key, edit_key, obs.id, factor.name, cam, decision, self.critic_config())
        return decision

    # --- assemble ---------------------------------------------------------------------------
    def assemble(self, factor: Factor) -> FactorAssembly:
        """The factor's kept edited observations (override > critic), from the store only."""
        s = self.observation_set("edit")
        asm = FactorAssembly(factor.name, [])
        for i in self.edit_indices():
            ins = Instruction.from_json(s.data.entry(i).get("instruction"))
            chosen: dict[str, str] = {}
            status = "kept"
            for cam in s.data.cameras:
                key, _ = self.edit_key(factor, i, cam)
                cands = self.store.find_edit(key, touch=False)
                if cands is None:
                    status = "missing"
                    break
                oid = s.data.ids[i]
                decision = self.store.override_for(oid, factor.name, cam, key)
                if decision is None:
                    ctx = self._context(factor, cam, ins)
                    decision = self.store.find_decision(
                        self.critique_key(factor, i, cam, key, [h for _, h, _ in cands], ctx), touch=False)
                if decision is None or decision.source == "critic-failure":
                    status = "failure"
                    break
                if not decision.accepted or decision.best is None or not 0 <= decision.best < len(cands):
                    status = "discarded"
                    break
                chosen[cam] = cands[decision.best][1]
            if status == "kept":
                asm.kept.append((i, chosen))
            elif status == "missing":
                asm.n_missing += 1
                asm.n_discarded += 1
            else:
                asm.n_discarded += 1
                asm.n_critic_failures += status == "failure"
        return asm

    # --- embed ------------------------------------------------------------------------------
    def _embed(self, policy: str, set_name: str, ids: list[str], fingerprints: list[str],
               load: Callable[[int], Observation], on_progress: ProgressCallback | None) -> str:
        """Embed one set (cached by policy config + fingerprints); reuses rows embedded before."""
        pkey = self.policy_key(policy)
        key = cache_key(stage="embed", policy=pkey, set=set_name, fingerprints=fingerprints)
        if self.store.find_embeddings(key) is not None:
            self.stats["embed_cache_hits"] += 1
            return key
        emb = self.embedder(policy)
        reuse = self._reusable_rows(policy, pkey, set(fingerprints))
        bs = max(1, int(getattr(emb, "batch_size", 64) or 64))
        n = len(ids)
        state = {"done": 0}

        def batches() -> Iterator[np.ndarray]:
            for start in progress(range(0, n, bs), desc=f"embed {policy}/{set_name}", total=-(-n // bs),
                                  quiet=self.quiet):
                idx = list(range(start, min(n, start + bs)))
                out: list[np.ndarray | None] = [None] * len(idx)
                todo = []
                for j, r in enumerate(idx):
                    hit = reuse.get(fingerprints[r])
                    if hit is not None:
                        out[j] = np.asarray(hit[0][hit[1]], dtype=np.float32)
                    else:
                        todo.append(j)
                if todo:
                    obs = [load(idx[j]) for j in todo]
                    self.stats["embed_calls"] += 1
                    self.stats["embedded_observations"] += len(obs)
                    X = _check_embeddings(emb.embed(obs), len(obs), f"embedder of policy {policy!r}")
                    for j, row in zip(todo, X):
                        out[j] = row
                self.stats["embedding_rows_reused"] += len(idx) - len(todo)
                yield np.stack(out)  # (b, D)
                state["done"] += len(idx)
                if on_progress:
                    on_progress("embed", state["done"], n)

        self.store.save_embeddings(key, policy, pkey, set_name, ids, fingerprints, batches())
        return key

    def _reusable_rows(self, policy: str, pkey: Mapping[str, Any], wanted: set[str]) -> dict[str, tuple[np.ndarray, int]]:
        """fingerprint -> (memory-mapped array, row) from earlier embeddings with the same policy config."""
        found: dict[str, tuple[np.ndarray, int]] = {}
        text = canonical_json(pkey)
        for rec in self.store.embedding_records(policy):
            if canonical_json(rec["policy_config"]) != text:
                continue
            fps = rec["fingerprints"]
            if not wanted.intersection(fps):
                continue
            got = self.store.find_embeddings(rec["cache_key"], touch=False)
            if got is None:
                continue
            for row, fp in enumerate(fps):
                if fp in wanted and fp not in found:
                    found[fp] = (got[1], row)
        return found

    def _embed_base(self, policy: str, name: str, on_progress: ProgressCallback | None) -> tuple[str, list[str]]:
        s = self.observation_set(name)
        return self._embed(policy, name, s.data.ids, s.fingerprints, lambda i: s.data[i], on_progress), s.data.ids

    def _embed_factor(self, policy: str, factor: Factor, asm: FactorAssembly,
                      on_progress: ProgressCallback | None) -> tuple[str, list[str]] | None:
        if not asm.kept:
            return None
        s = self.observation_set("edit")
        ids = [s.data.ids[i] for i, _ in asm.kept]
        fps = []
        for i, blobs in asm.kept:
            fps.append(_fingerprint(blobs, s.data.proprio_row(i), s.data.entry(i).get("instruction")))

        def load(j: int) -> Observation:
            i, blobs = asm.kept[j]
            obs = s.data[i]
            return obs.with_images({cam: self.store.load_image(h) for cam, h in blobs.items()},
                                   factor=factor.name)

        return self._embed(policy, factor.name, ids, fps, load, on_progress), ids

    # --- score, calibrate, predict ----------------------------------------------------------
    def _predict_and_save(self, on_progress: ProgressCallback | None) -> dict[str, dict[str, Any]]:
        factors = self.store.factors()
        assemblies = {f.name: self.assemble(f) for f in factors if f.name in self._active_factor_names(factors)}
        results = {}
        for pc in self.config.policies:
            nom = self._embed_base(pc.name, "nominal", on_progress)
            val = self._embed_base(pc.name, "val", on_progress)
            fsets = {}
            for f in factors:
                if f.name not in assemblies:
                    continue
                got = self._embed_factor(pc.name, f, assemblies[f.name], on_progress)
                fsets[f.name] = got if got is not None else ("", [])
            results[pc.name] = self._score_and_predict(pc.name, nom, val, fsets, assemblies, source="pipeline",
                                                       on_progress=on_progress)
        self._write_predictions(results)
        self._write_report_and_audit()
        return results

    def _active_factor_names(self, factors: Sequence[Factor]) -> set[str]:
        """Factors with at least one edit in this run (typed dashboard factors included)."""
        edited = set(self.store.edited_factors())
        return {f.name for f in factors if f.name in edited}

    def _stored_assemblies(self, policy: str) -> dict[str, dict[str, int]]:
        """Kept / discarded counts of the last predictions (rescore does not re-assemble)."""
        last = self.store.latest_predictions(policy) or {}
        return {name: {"n_discarded": int(v.get("n_discarded", 0)), "n_critic_failures": int(v.get("n_critic_failures", 0))}
                for name, v in (last.get("factors") or {}).items()}

    def resolve_r_nom(self, policy: str) -> tuple[float, str]:
        """R_nom for a policy and where it came from: policy entry > scoring.r_nom > truth file."""
        pc = self.config.policy(policy)
        if pc.r_nom is not None:
            return pc.r_nom, "config policies.r_nom"
        if self.config.scoring.r_nom is not None:
            return self.config.scoring.r_nom, "config scoring.r_nom"
        truth = self.truth(policy)
        if truth is not None:
            r = truth_nominal_success(truth)
            if r is not None:
                return r, f"truth file {self.config.truth[policy]}"
            raise PipelineError(f"{self.config.truth[policy]}: field 'nominal.success_rate' must be a "
                                f"number in (0, 1) to serve as R_nom")
        raise PipelineError(f"config field 'scoring.r_nom' is required for policy {policy!r}")

    def truth(self, policy: str) -> dict[str, Any] | None:
        path = self.config.truth.get(policy)
        if path is None:
            return None
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise PipelineError(f"{path}: truth file not found") from None
        except json.JSONDecodeError as exc:
            raise PipelineError(f"{path}: invalid JSON ({exc})") from None
        if not isinstance(data, dict) or not isinstance(data.get("factors"), dict):
            raise PipelineError(f"{path}: field 'factors' must map factor names to {{success_rate, trials}}")
        return data

    def _score_and_predict(self, policy: str, nom: tuple[str, list[str]], val: tuple[str, list[str]],
                           factor_sets: Mapping[str, tuple[str, list[str]]], assemblies: Mapping[str, Any],
                           r_nom: float | None = None, k: int | None = None, n_nom: int | None = None,
                           source: str = "pipeline", on_progress: ProgressCallback | None = None) -> dict[str, Any]:
        from .detector import Detector

        sc = self.config.scoring
        k = sc.k if k is None else k
        n_nom = sc.n_nom if n_nom is None else n_nom
        if r_nom is None:
            r_nom, r_src = self.resolve_r_nom(policy)
        else:
            r_src = source
        nom_key, _ = nom
        detector = Detector(score=sc.score, k=k, n_nom=n_nom, threshold=sc.threshold, seed=sc.seed)
        fitted = False  # S_nom is read only when a score is not in the store yet

        def scores_of(set_name: str, emb_key: str) -> np.ndarray:
            nonlocal fitted
            key = cache_key(stage="score", nominal=nom_key, query=emb_key, score=sc.score, k=k, n_nom=n_nom,
                            seed=sc.seed)
            hit = self.store.find_scores(key)
            if hit is not None:
                self.stats["score_cache_hits"] += 1
                return hit[1]
            if not fitted:
                _, X_nom = self.store.embeddings(policy, nom_key)
                detector.fit(X_nom)
                fitted = True
            ids, X = self.store.embeddings(policy, emb_key)
            s = detector.score_samples(X)  # (n,)
            self.stats["score_calls"] += 1
            self.store.save_scores(key, policy, set_name, emb_key, nom_key, sc.score, k, n_nom, sc.seed, ids, s)
            return s

        val_scores = scores_of("val", val[0])
        factor_scores, discarded = {}, {}
        total = len(factor_sets)
        for done, (name, (emb_key, _)) in enumerate(factor_sets.items(), 1):
            factor_scores[name] = scores_of(name, emb_key) if emb_key else np.zeros(0)
            a = assemblies.get(name)
            discarded[name] = int(a.n_discarded if isinstance(a, FactorAssembly) else (a or {}).get("n_discarded", 0))
            if on_progress:
                on_progress("score", done, total)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            detector.conformalize_scores(val_scores, r_nom)
        for w in caught:
            log.warning("policy %s: %s", policy, w.message)
        tau = detector.tau_
        self.store.add_threshold(policy, r_nom, k, n_nom, sc.score, tau, threshold=sc.threshold,
                                 n_val=len(val_scores), source=source)
        pred = detector.predict_scores(factor_scores, discarded)
        n_set = len(nom[1])
        rec = self.store.embedding_record(policy, nom_key)
        extra = {"policy": policy, "r_nom": r_nom, "r_nom_source": r_src, "k": k, "n_val": int(len(val_scores)),
                 "score": sc.score, "threshold": sc.threshold, "rank": detector.rank_,
                 "n_nom": n_set if n_nom is None else min(int(n_nom), n_set),  # |S_nom| used, as `roboart predict`
                 "n_nominal_set": n_set, "seed": sc.seed, "dim": None if rec is None else rec["dim"],
                 "val_anomaly_rate": detector.val_anomaly_rate_}
        out = pred.to_json(extra)
        for name, v in out["factors"].items():
            a = assemblies.get(name)
            v["n_critic_failures"] = int(a.n_critic_failures if isinstance(a, FactorAssembly)
                                         else (a or {}).get("n_critic_failures", 0))
        truth = self.truth(policy)
        if truth is not None:
            from .evaluate import evaluate

            try:
                out["evaluation"] = evaluate(out, truth)
            except RoboartError as exc:
                # a run still filling in (the dashboard predicts after every factor) has too few
                # factors to rank: that is progress, not a problem worth a warning
                level = logging.INFO if len(out["factors"]) < 2 else logging.WARNING
                log.log(level, "policy %s: evaluation skipped: %s", policy, exc)
                out["evaluation"] = {"error": str(exc)}
        self.store.save_predictions(policy, out)
        if on_progress:
            on_progress("predict", 1, 1)
        return out

    # --- outputs ----------------------------------------------------------------------------
    def _write_predictions(self, results: Mapping[str, Mapping[str, Any]]) -> Path:
        merged = {}
        for name in self.store.policies():
            latest = self.store.latest_predictions(name)
            if latest is not None:
                merged[name] = latest
        merged.update(results)
        return self.store.write_file("predictions.json", json.dumps({"policies": merged}, indent=2, allow_nan=False))

    def _write_report_and_audit(self) -> None:
        from .report import render_report

        self.store.write_file("report.md", render_report(self.store, stats=dict(self.stats)))
        if self.audit:
            self.write_audit()

    def write_audit(self) -> str | None:
        """Write RUN/audit.rrd. Returns None when it was written, else the one-line reason it was not
        (also kept in ``audit_error``): the audit is a secondary output, the predictions and report
        are saved before it, so a failure here is reported, never raised."""
        from .audit import audit_failure, write_run_recording

        try:
            self.audit_path = write_run_recording(self.store, self.store.root / "audit.rrd")
            self.audit_error = None
        except Exception as exc:
            self.audit_error = audit_failure(exc)
            log.warning("audit recording not written (predictions and report are saved): %s", self.audit_error)
        return self.audit_error


# --- checks on backend output -------------------------------------------------------------
def _check_candidates(out: Any, image: np.ndarray, where: str) -> list[Candidate]:
    if not isinstance(out, (list, tuple)) or not out:
        raise PipelineError(f"{where}: must return a non-empty list of Candidate, got {type(out).__name__}")
    cands = []
    for j, c in enumerate(out):
        img = getattr(c, "image", None)
        if not isinstance(img, np.ndarray) or img.shape != image.shape or img.dtype != np.uint8:
            shape = getattr(img, "shape", None)
            raise PipelineError(f"{where}: candidate {j} must be a {image.shape} uint8 image, got "
                                f"{type(img).__name__} {shape} {getattr(img, 'dtype', '')}")
        params = getattr(c, "params", {}) or {}
        try:
            json.loads(canonical_json(params))
        except TypeError as exc:
            raise PipelineError(f"{where}: candidate {j} params are not JSON-serialisable ({exc})") from None
        cands.append(Candidate(img, dict(params)))
    return cands


def _check_decision(d: Any, n: int) -> Decision:
    if not isinstance(d, Decision):
        return Decision(False, None, f"malformed critic answer: {type(d).__name__} instead of a Decision",
                        "critic-failure")
    if d.source == "critic-failure":
        return d
    if not isinstance(d.accepted, (bool, np.bool_)):
        return Decision(False, None, f"malformed critic answer: accepted={d.accepted!r}", "critic-failure")
    if d.accepted:
        if isinstance(d.best, bool) or not isinstance(d.best, (int, np.integer)) or not 0 <= int(d.best) < n:
            return Decision(False, None, f"malformed critic answer: best={d.best!r} for {n} candidates "
                                         f"({d.reasoning})", "critic-failure")
        return Decision(True, int(d.best), str(d.reasoning), "critic")
    return Decision(False, None, str(d.reasoning), "critic")


def _check_embeddings(X: Any, n: int, where: str) -> np.ndarray:
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] != n:
        raise PipelineError(f"{where}: embed() must return shape ({n}, D), got {X.shape}")
    X = X.astype(np.float32, copy=False)
    bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
    if len(bad):
        raise PipelineError(f"{where}: non-finite embeddings in rows {bad[:10].tolist()} of a batch")
    return X

"""Edit and critique: per observation x camera, Editor.edit -> n candidates, then Critic.judge.

Per-edit seeds derive from (run seed, obs id, factor, camera), so an edit does not depend on the
order or the subset of work. Both stages look their cache key up in the store first, so an
unchanged rerun calls no backend and a killed run resumes where it stopped.

A factor is two passes: every cell's edit, then every edited cell's critique. Each pass runs its
calls through the executor of ``core/stages/calls.py`` (a remote backend ``concurrency`` at a time
on threads, a local model one at a time here or as Ray tasks) and commits each result in this
thread as it arrives (:func:`run_calls`), so a killed run loses only the calls in flight and a rerun
repeats none that finished. With a local editor and critic on worker processes, a cell's edit and
critique are one call instead (core/stages/fused.py); the checks on their output are
core/stages/checks.py.

Failure policy: a critic exception or malformed answer is recorded as a ``critic-failure`` decision
(counted, the observation discarded) and retried on the next run. An editor exception or malformed
output is counted as an edit failure, the observation is discarded for that factor, and it is
retried next run; only a ``BackendError`` (missing extra, weights, key) or an editor that fails
``MAX_FAILURES_WITHOUT_SUCCESS`` times before any success (a fresh edit or a cached one of the same
configuration) stops the run (finished work is kept).

Cameras the factor library does not name (a LeRobot dataset's ``observation.image``, say) are
edited with a fallback prompt, announced once per run in one line: a factor given by its edit
program (``ops``) prompts every camera from the program, which is camera-agnostic; any other factor
uses the prompt of the library's first camera (the default library's ``overhead``, a view of the
whole scene). Cameras the library names keep their own prompts.

Inputs: the run context (config, store, editor, critic, their call plans) and the sets stage (the
edit set and subset); a factor, and optionally which observations of the subset. Outputs: each
cell's candidates and critic decision, committed to the store (nothing is returned but whether a
backend was needed); the cells' cache keys and stored records for the assemble stage.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from ..cachekeys import canonical_json
from ..critics.base import Decision
from ..errors import RoboartError
from ..execution import Outcome
from ..factors import Factor
from ..observations import Instruction, Observation
from ..progress import progress
from ..registry import BackendError
from ..secrets import redact
from . import PipelineError, ProgressCallback
from .calls import CallPlan
from .cellkeys import CellKeys, critic_keypoint, derive_seed  # noqa: F401  (derive_seed: the stage's API)
from .checks import check_candidates, check_decision

if TYPE_CHECKING:  # (a worker process imports this module, through fused.py: it needs neither)
    from .context import RunContext
    from .sets import SetsStage

log = logging.getLogger("roboart.pipeline")

# an editor that fails this often before its first success is misconfigured: stop instead of
# burning through every observation (single failures are counted and retried next run)
MAX_FAILURES_WITHOUT_SUCCESS = 5


def with_camera_prompts(factor: Factor, cameras: Sequence[str]) -> tuple[Factor, list[str]]:
    """``factor`` with a prompt for every camera in ``cameras`` (the fallback of the module
    docstring), and the cameras that needed one."""
    missing = [c for c in cameras if c not in factor.prompts]
    if not missing or not factor.prompts:
        return factor, missing
    if factor.written_as_ops:
        fill = {c: factor.program.prompt(c) for c in missing}
    else:
        first = next(iter(factor.prompts.values()))  # the library's first camera (prompts follow its order)
        fill = {c: first for c in missing}
    return replace(factor, prompts={**factor.prompts, **fill}), missing


class EditStage:
    """Edit and critique cache keys, one factor's edits and decisions (module docstring)."""

    def __init__(self, ctx: RunContext, sets: SetsStage) -> None:
        from .fused import FusedEditStage  # (fused.py imports this module's PassCounter and run_calls)

        self.ctx, self.sets = ctx, sets
        self.config, self.store, self.stats, self.quiet = ctx.config, ctx.store, ctx.stats, ctx.quiet
        self.fused = FusedEditStage(ctx, sets, self)  # a cell's edit and critique in one worker call
        self._camera_notice: set[tuple[str, ...]] = set()  # cameras announced as lacking a prompt
        self._cell_keys_by_id: dict[int, tuple[Factor, CellKeys]] = {}
        self._cell_keys: dict[str, CellKeys] = {}  # a factor's canonical JSON -> its cells' keys

    def for_cameras(self, factor: Factor) -> Factor:
        """The factor with a prompt for every camera of the edit set (a one-line notice, once per run,
        for cameras the library does not name)."""
        cameras = self.sets.observation_set("edit").data.cameras
        full, missing = with_camera_prompts(factor, cameras)
        noticed = self._camera_notice
        if missing and tuple(missing) not in noticed:
            noticed.add(tuple(missing))
            log.warning("camera(s) %s: the factor library has no prompt for them; each factor's program prompt, or "
                        "else its %r prompt, is used (name them in the library's 'cameras' and 'prompts' to choose)",
                        ", ".join(missing), next(iter(factor.prompts), "?"))
        return full

    def cell_keys(self, factor: Factor) -> CellKeys:
        """The cache keys of ``factor``'s cells (made once per factor: core/stages/cellkeys.py)."""
        by_id = self._cell_keys_by_id
        hit = by_id.get(id(factor))
        if hit is not None and hit[0] is factor:
            return hit[1]
        by_sig = self._cell_keys
        sig = canonical_json(factor.to_json())
        if sig not in by_sig:
            by_sig[sig] = CellKeys(self, factor)
        by_id[id(factor)] = (factor, by_sig[sig])
        return by_sig[sig]

    def edit_key(self, factor: Factor, obs_index: int, camera: str) -> tuple[str, int]:
        """The cache key and seed of one edit."""
        return self.cell_keys(factor).edit(obs_index, camera)

    def critic_context(self, factor: Factor, camera: str, ins: Instruction | None) -> dict[str, Any]:
        return {"factor": factor.identity,
                "camera": camera, "keypoint": critic_keypoint(ins, camera)}

    def critique_key(self, factor: Factor, obs_index: int, camera: str, edit_key: str,
                     blobs: Sequence[str], context: Mapping[str, Any]) -> str:
        return self.cell_keys(factor).critique(obs_index, camera, edit_key, blobs, context)

    def cell_records(self, factor: Factor, cells: Sequence[tuple[int, str]], touch: bool = False
                     ) -> dict[tuple[int, str], tuple[str, list[str] | None, Any]]:
        """Each cell's edit key, its stored candidate blobs (None: not edited) and the critic's stored
        verdict on them (None: not judged), in a few queries for all the cells (``touch``: marked
        latest used, as a run that uses them)."""
        keys = self.cell_keys(factor)
        edit_keys = {c: keys.edit(*c)[0] for c in cells}
        edits = self.store.find_edits(list(edit_keys.values()), touch=touch)
        ckeys = {c: keys.critique(c[0], c[1], k, edits[k], keys.context_json(*c))
                 for c, k in edit_keys.items() if k in edits}
        verdicts = self.store.find_verdicts(list(ckeys.values()), touch=touch)
        return {c: (k, edits.get(k), verdicts.get(ckeys[c]) if c in ckeys else None) for c, k in edit_keys.items()}

    def edit_and_critique(self, factor: Factor, on_progress: ProgressCallback | None,
                          indices: Sequence[int] | None = None) -> bool:
        """Edit and judge the factor's cells (``indices``: these observations of the edit subset
        only, e.g. a first batch for a preliminary estimate; default all of them). Returns whether
        any cell needed a backend (False: all were in the store)."""
        s = self.sets.observation_set("edit")
        factor = self.for_cameras(factor)
        if self.store.factor(factor.name) != factor:
            self.store.save_factor(factor)
        cells = [(i, cam) for i in (self.sets.edit_indices() if indices is None else indices) for cam in s.data.cameras]
        obs_cache: dict[int, Observation] = {}

        def load(i: int) -> Observation:
            """Decode observation i only when a call needs it (a cached rerun decodes nothing)."""
            if i not in obs_cache:
                obs_cache.clear()  # cells are ordered by observation: memory stays at one observation
                obs_cache[i] = s.data[i]
            return obs_cache[i]

        to_edit, to_judge = self._lookup_cells(factor, cells)
        if not to_edit and not to_judge:  # all cached: no backend is built, nothing decoded
            if on_progress:
                on_progress("edit", len(cells), len(cells))
                on_progress("critique", len(cells), len(cells))
            return False
        if to_edit and self.fused.plan() is not None:
            self.fused.edit_and_judge_cells(factor, to_edit, len(cells), load, on_progress)
            to_edit = []
        if to_edit:
            self._edit_cells(factor, to_edit, load, on_progress, total=len(cells))
        # the cells edited above and those edited earlier but not judged (yet, or a critic failure)
        todo = set(to_edit) | set(to_judge)
        left = [c for c in cells if c in todo]
        if left:
            self._critique_cells(factor, left, load, on_progress, total=len(cells))
        return True

    def _lookup_cells(self, factor: Factor, cells: Sequence[tuple[int, str]]
                      ) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
        """The cells without a stored edit, and those edited but without a critic verdict (a cached
        factor is a few queries and one commit, marking what it uses as the latest used)."""
        to_edit, to_judge = [], []
        for cell, (_, blobs, verdict) in self.cell_records(factor, cells, touch=True).items():
            if blobs is None:
                to_edit.append(cell)
                continue
            self.stats["edit_cache_hits"] += 1
            if verdict is not None and verdict.source != "critic-failure":
                self.stats["critic_cache_hits"] += 1
            else:
                to_judge.append(cell)
        return to_edit, to_judge

    def _edit_cells(self, factor: Factor, cells: Sequence[tuple[int, str]], load: Callable[[int], Observation],
                    on_progress: ProgressCallback | None, total: int | None = None) -> None:
        """Edit every cell not in the store yet, ``[editor] concurrency`` at a time; each edit is
        committed as it arrives (a killed run loses only the edits in flight)."""
        editor, n, total = self.ctx.editor, self.config.edit.n_candidates, total or len(cells)
        plan = self.ctx.calls.call_plan("editor", editor, "edit", self.ctx.backend_spec("editor", editor), self.config.editor)
        done = PassCounter(on_progress, "edit", total, total - len(cells))

        def todo() -> Iterator[tuple[tuple, tuple]]:
            for i, cam in progress(cells, desc=f"edit {factor.name}", total=len(cells), quiet=self.quiet):
                key, seed = self.edit_key(factor, i, cam)
                if self.store.find_edit(key) is not None:
                    self.stats["edit_cache_hits"] += 1
                    done.step()
                    continue
                obs = load(i)
                self.stats["editor_calls"] += 1
                yield (i, cam, key, seed, obs.id), (obs.images[cam], factor, cam, n, seed, obs.instruction)

        def commit(tag: tuple, args: tuple, outcome: Outcome) -> None:
            self.commit_edit(factor, tag, args[0], outcome, editor)
            done.step()

        run_calls(plan, todo(), commit)

    def commit_edit(self, factor: Factor, tag: tuple, image: np.ndarray, outcome: Outcome, editor: Any,
                    encoded: Sequence[bytes] | None = None) -> list[tuple[int, str, dict[str, Any]]] | None:
        """Store one edit's candidates (``encoded``: their PNG bytes, made by a worker), or count
        its failure; returns the stored candidates, None for a failure."""
        i, cam, key, seed, oid = tag
        n = self.config.edit.n_candidates
        try:
            if not outcome.ok:
                raise outcome.error
            cands = outcome.value if encoded is not None else \
                check_candidates(outcome.value, image, f"editor {editor.name!r} on {oid}/{factor.name}/{cam}")
        except BackendError:
            raise  # a missing extra, weights or key: the user's to fix, not one bad image
        except Exception as exc:  # one failed edit (a refused prompt, a timeout) must not stop the run
            self.stats["edit_failures"] += 1
            msg = redact(str(exc) if isinstance(exc, RoboartError) else f"{type(exc).__name__}: {exc}")
            log.warning("edit failed for %s/%s/%s (retried next run): %s", oid, factor.name, cam, msg)
            self.store.record_edit_failure(key, oid, factor.name, cam, msg)  # counted on the page and in report.md
            # a cached edit of this configuration is a success too: the editor works, the
            # failures are this factor's (an object with no room), not a misconfigured backend
            worked = self.stats["edit_successes"] or self.stats["edit_cache_hits"]
            if self.stats["edit_failures"] >= MAX_FAILURES_WITHOUT_SUCCESS and not worked:
                raise PipelineError(f"{self.stats['edit_failures']} edits failed and none succeeded; "
                                    f"last: {msg}") from None
            return None
        self.stats["edit_successes"] += 1
        images = list(encoded) if encoded is not None else [c.image for c in cands]
        return self.store.save_edit(key, oid, factor.name, cam, self.sets.observation_set("edit").image_hashes[i][cam],
                                    factor.prompt(cam), self.ctx.editor_config(), n, seed,
                                    [(img, c.params) for img, c in zip(images, cands)])

    def _critique_cells(self, factor: Factor, cells: Sequence[tuple[int, str]], load: Callable[[int], Observation],
                        on_progress: ProgressCallback | None, total: int | None = None) -> None:
        """Judge every edited cell without a decision yet (a critic failure is judged again),
        ``[critic] concurrency`` at a time; each decision is committed as it arrives."""
        s, critic, total = self.sets.observation_set("edit"), self.ctx.critic, total or len(cells)
        plan = self.ctx.calls.call_plan("critic", critic, "judge", self.ctx.backend_spec("critic", critic), self.config.critic)
        done = PassCounter(on_progress, "critique", total, total - len(cells))

        def todo() -> Iterator[tuple[tuple, tuple]]:
            for i, cam in progress(cells, desc=f"critique {factor.name}", total=len(cells), quiet=self.quiet):
                edit_key, _ = self.edit_key(factor, i, cam)
                cands = self.store.find_edit(edit_key, touch=False)
                if cands is None:  # the edit failed: retried next run, judged then
                    done.step()
                    continue
                ctx = self.critic_context(factor, cam, Instruction.from_json(s.data.entry(i).get("instruction")))
                blobs = [h for _, h, _ in cands]
                key = self.critique_key(factor, i, cam, edit_key, blobs, ctx)
                found = self.store.find_decision(key)
                if found is not None and found.source != "critic-failure":
                    self.stats["critic_cache_hits"] += 1
                    done.step()
                    continue
                obs = load(i)
                self.stats["critic_calls"] += 1
                images = [self.store.load_image(h) for h in blobs]
                yield (cam, edit_key, key, obs.id, len(images)), (obs.images[cam], images, factor.instruction, ctx)

        def commit(tag: tuple, args: tuple, outcome: Outcome) -> None:
            self.commit_decision(factor, tag, outcome)
            done.step()

        run_calls(plan, todo(), commit)

    def commit_decision(self, factor: Factor, tag: tuple, outcome: Outcome) -> None:
        cam, edit_key, key, oid, n = tag
        exc = outcome.error
        if outcome.ok:
            decision = check_decision(outcome.value, n)
        elif isinstance(exc, BackendError):
            raise exc  # a missing extra, weights or key is the user's to fix, not a verdict
        elif isinstance(exc, RoboartError):
            decision = Decision(False, None, f"critic failed: {exc}", "critic-failure")
        else:
            decision = Decision(False, None, f"critic failed: {type(exc).__name__}: {exc}", "critic-failure")
        if decision.source == "critic-failure":
            self.stats["critic_failures"] += 1
        self.store.save_decision(key, edit_key, oid, factor.name, cam, decision, self.ctx.critic_config())


class PassCounter:
    """Cells done (called, cached or failed) of one pass, reported to ``on_progress``; ``done``
    starts at the cells found in the store."""

    def __init__(self, on_progress: ProgressCallback | None, stage: str, total: int, done: int = 0) -> None:
        self.on_progress, self.stage, self.total, self.done = on_progress, stage, total, done

    def step(self) -> None:
        self.done += 1
        if self.on_progress:
            self.on_progress(self.stage, self.done, self.total)


def run_calls(plan: CallPlan, items: Iterable[tuple[tuple, tuple]],
              commit: Callable[[tuple, tuple, Outcome], None]) -> None:
    """Run a pass's calls and ``commit(tag, args, outcome)`` each as it arrives, in this thread.

    An error ``commit`` raises (a BackendError, too many failed edits) starts no further call, but
    the calls in flight are still committed (they are paid for), then it is raised. So is an
    interruption (Ctrl-C, a dashboard's stop): the calls in flight are waited for and committed
    first; a second Ctrl-C abandons them.
    """
    fatal: Exception | None = None
    with plan.map(items) as calls:
        try:
            for (tag, args), outcome in calls:
                try:
                    commit(tag, args, outcome)
                except Exception as exc:
                    if fatal is None:
                        fatal = exc
                    calls.cancel()
        except BaseException:
            calls.cancel()
            if calls.in_flight:
                log.warning("interrupted: storing the %d call(s) in flight first (interrupt again to abandon them)",
                            calls.in_flight)
            for (tag, args), outcome in calls:
                with contextlib.suppress(Exception):
                    commit(tag, args, outcome)
            raise
    if fatal is not None:
        raise fatal

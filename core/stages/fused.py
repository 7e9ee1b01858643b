"""Edit and judge a cell in one call on a worker process (a local editor and critic).

When both backends are local models built from the config, ``[execution] backend = "local"`` and
more than one core is there (core/stages/calls.py), a cell's edit and critique are one call on the
worker processes: the candidates never leave memory between the two (no PNG decode), the worker
encodes them, and the pipeline's thread commits the edit then the verdict, with the failure policy
of core/stages/edit.py. The results are the same as the two passes' in this process.

Inputs: the run context (editor, critic, worker processes), the sets stage (the edit set) and the
edit stage (cache keys, critic context, and how an edit and a decision are committed), a factor's
cells to edit. Outputs: their edits and decisions, committed to the store by the edit stage.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterator, Sequence

from ..audit_images import make_for_edit
from ..cachekeys import sha256_bytes
from ..editors.base import Candidate
from ..errors import RoboartError
from ..execution import Outcome, TaskResources
from ..factors import Factor
from ..observations import Instruction, Observation
from ..png import encode_png
from ..progress import progress
from ..registry import BackendError
from . import ProgressCallback
from .calls import BackendSpec, CallPlan, is_remote
from .checks import check_candidates
from .edit import EditStage, PassCounter, run_calls

if TYPE_CHECKING:  # (a worker process imports this module: it needs neither)
    from .context import RunContext
    from .sets import SetsStage


class FusedEditStage:
    """The fused plan, when there is one, and one factor's cells edited and judged through it
    (``EditStage.edit_and_critique`` uses them)."""

    def __init__(self, ctx: RunContext, sets: SetsStage, edits: EditStage) -> None:
        self.ctx, self.sets, self.edits = ctx, sets, edits
        self.config, self.store, self.stats, self.quiet = ctx.config, ctx.store, ctx.stats, ctx.quiet

    def plan(self) -> CallPlan | None:
        """Edit + critique of a cell as one call on the worker processes, when both backends are
        local models built from the config and more than one core is there (core/stages/calls.py)."""
        editor, critic = self.ctx.editor, self.ctx.critic
        e_spec, c_spec = self.ctx.backend_spec("editor", editor), self.ctx.backend_spec("critic", critic)
        pool = self.ctx.calls.worker_pool()
        if pool is None or e_spec is None or c_spec is None or is_remote(editor) or is_remote(critic) \
                or self.config.execution.backend != "local" or not (_importable(e_spec.cls) and _importable(c_spec.cls)):
            return None
        fn = EditAndJudge(e_spec, c_spec, f"the editor {editor.name!r} and the critic {critic.name!r}",
                          str(self.store.root) if getattr(self, "audit", False) else None)
        return CallPlan(pool, fn, pool.default_window(), TaskResources())

    def edit_and_judge_cells(self, factor: Factor, cells: Sequence[tuple[int, str]], total: int,
                             load: Callable[[int], Observation], on_progress: ProgressCallback | None) -> None:
        """Edit and judge each cell in one worker call: the candidates never leave memory between
        the two (no PNG decode), the worker encodes them, this thread commits edit then verdict."""
        s, n = self.sets.observation_set("edit"), self.config.edit.n_candidates
        plan = self.plan()
        editor = self.ctx.editor
        edits = PassCounter(on_progress, "edit", total, total - len(cells))
        judged = PassCounter(on_progress, "critique", total, total - len(cells))

        def todo() -> Iterator[tuple[tuple, tuple]]:
            for i, cam in progress(cells, desc=f"edit+critique {factor.name}", total=len(cells), quiet=self.quiet):
                key, seed = self.edits.edit_key(factor, i, cam)
                obs = load(i)
                ctx = self.edits.critic_context(factor, cam, Instruction.from_json(s.data.entry(i).get("instruction")))
                self.stats["editor_calls"] += 1
                yield (i, cam, key, seed, obs.id), (obs.images[cam], factor, cam, n, seed, obs.instruction,
                                                    factor.instruction, ctx)

        def commit(tag: tuple, args: tuple, outcome: Outcome) -> None:
            i, cam, key, seed, oid = tag
            edit_out, encoded, verdict = outcome.value if outcome.ok else (outcome, None, None)
            stored = self.edits.commit_edit(factor, tag, args[0], edit_out, editor, encoded)
            edits.step()
            if stored is None:  # the edit failed: retried next run, judged then
                judged.step()
                return
            self.stats["critic_calls"] += 1
            blobs = [h for _, h, _ in stored]
            ckey = self.edits.critique_key(factor, i, cam, key, blobs, args[7])
            found = self.store.find_decision(ckey)
            if found is not None and found.source != "critic-failure":
                self.stats["critic_cache_hits"] += 1
            else:
                self.edits.commit_decision(factor, (cam, key, ckey, oid, len(blobs)), verdict)
            judged.step()

        run_calls(plan, todo(), commit)


@dataclass(frozen=True)
class EditAndJudge:
    """A worker's call: ``editor.edit`` then ``critic.judge`` on the candidates in memory. Returns
    (the edit's Outcome, the candidates' PNG bytes or None, the verdict's Outcome or None); errors
    travel as plain RoboartError / BackendError (any exception class need not unpickle here)."""

    editor: BackendSpec
    critic: BackendSpec
    describe: str = "an editor and a critic"
    audit_root: str | None = None  # the run's folder: make the audit's JPEGs of the edit there too

    def __call__(self, item: tuple[Any, tuple]) -> tuple[Outcome, list[bytes] | None, Outcome | None]:
        image, factor, cam, n, seed, instruction, text, ctx = item[1]
        try:
            cands = self.editor.build().edit(image, factor, cam, n, seed, instruction)
            cands = check_candidates(cands, image, f"editor {self.editor.cls.name!r} on {factor.name}/{cam}")
        except Exception as exc:
            return Outcome(error=_portable(exc)), None, None
        encoded = [encode_png(c.image) for c in cands]
        try:
            verdict = Outcome(self.critic.build().judge(image, [c.image for c in cands], text, ctx))
        except Exception as exc:
            verdict = Outcome(error=_portable(exc))
        if self.audit_root is not None:  # where the pixels are (core/audit_images.py); never fails the edit
            with contextlib.suppress(Exception):
                best = verdict.value.best if verdict.ok and verdict.value.accepted else None
                make_for_edit(self.audit_root, [sha256_bytes(b) for b in encoded], [c.image for c in cands], best)
        return Outcome([Candidate(None, c.params) for c in cands]), encoded, verdict


def _importable(cls: type) -> bool:
    """Whether a worker process can import ``cls`` by name (not one defined in ``__main__`` or a function)."""
    return cls.__module__ not in ("__main__", "__mp_main__") and "<locals>" not in cls.__qualname__


def _portable(exc: BaseException) -> Exception:
    """An exception that pickles and keeps what the pipeline reads of it: BackendError stays one,
    a RoboartError its message, anything else "Type: message"."""
    if isinstance(exc, BackendError):
        return BackendError(str(exc))
    if isinstance(exc, RoboartError):
        return RoboartError(str(exc))
    return RoboartError(f"{type(exc).__name__}: {exc}")

"""Red teaming that searches: start from a library, predict, propose new factors near the worst
ones, predict those, repeat.

Round 0 is the configuration's factors (its library, or ``factors.names``). Each later round:

1. rank every factor predicted so far by predicted success (lowest first; ties: the lower upper
   interval end, then the newer round, then the name); factors whose edits were all discarded have
   no prediction and are never parents;
2. take the ``parents`` worst (factors tied at the cut: one per op-kind signature first, so that
   a round expands different kinds of change) and propose, from the :class:`~.space.ProgramSpace`, their pairwise
   **combinations** (about a third of the round's slots) and one-parameter **mutations** (the
   rest, drawn round-robin over the parents, worst first, seeded by ``(seed, round)``);
3. drop every proposal whose program (canonical JSON, ``space.key``) was already proposed or is in
   round 0;
4. predict the new factors through the :class:`~roboart.core.run.Run` into the same run
   store (``Run.run`` with the new factors: everything earlier is a cache hit, the new factors
   are edited, critiqued, embedded and scored), so the dashboard opens the run afterwards.

It stops after ``rounds`` rounds, when the **edit budget** is spent, or when no new program is
left (a pipeline error stops it too: search.json then keeps the rounds done and says why). An edit is one editor call: one observation x one camera (``n_candidates`` images), so a
factor costs ``len(edit subset) x cameras`` edits; round 0 counts, cached edits count too (the
budget bounds the work the search asks for, whatever a previous run left in the store).

The output (``RUN/search.json``, rewritten after every round) ranks every factor of the search:
name, program, round, parents, how it was made, predicted success with its Wilson interval, kept
and discarded edits (:func:`result`).
"""
from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from ..errors import RoboartError
from ..factors import Factor, FactorError, make_factor
from ..programs import Program
from .space import ProgramSpace, Proposal, SearchError, key

if TYPE_CHECKING:
    from ..run import Run

log = logging.getLogger("roboart.search")

SEARCH_FILE = "search.json"
VERSION = 1


@dataclass(frozen=True)
class SearchSettings:
    """``rounds`` after round 0; ``per_round`` new factors at most per round; ``parents`` worst
    factors expanded per round; ``budget`` edits in all (None: no limit but rounds x per_round);
    ``seed`` of the proposals; ``policy`` whose predictions rank (None: the config's first)."""

    rounds: int = 3
    per_round: int = 6
    parents: int = 3
    budget: int | None = None
    seed: int = 0
    policy: str | None = None

    def __post_init__(self) -> None:
        for name, lo in (("rounds", 0), ("per_round", 1), ("parents", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise SearchError(f"search setting {name!r} must be an integer >= {lo}, got {v!r}")
        if self.budget is not None and (isinstance(self.budget, bool) or not isinstance(self.budget, int)
                                        or self.budget < 1):
            raise SearchError(f"search setting 'budget' must be a positive number of edits, got {self.budget!r}")


@dataclass
class Node:
    """One factor of the search and its latest prediction (``prediction``: the pipeline's entry)."""

    name: str
    program: Program
    round: int
    kind: str  # "library", "mutation" or "combination"
    parents: tuple[str, ...] = ()
    change: str = ""
    prediction: dict[str, Any] = field(default_factory=dict)

    @property
    def predicted(self) -> float | None:
        p = self.prediction.get("predicted_success")
        return None if p is None else float(p)

    def sort_key(self) -> tuple:
        p = self.predicted
        hi = self.prediction.get("ci_high")
        return (p is None, p if p is not None else 0.0, hi if hi is not None else 1.0, -self.round, self.name)

    def to_json(self) -> dict[str, Any]:
        p = self.prediction
        return {"name": self.name, "round": self.round, "kind": self.kind, "parents": list(self.parents),
                "change": self.change, "program": self.program.to_json(), "describe": self.program.describe(),
                "predicted_success": p.get("predicted_success"), "ci_low": p.get("ci_low"),
                "ci_high": p.get("ci_high"), "n_kept": int(p.get("n_kept", 0) or 0),
                "n_discarded": int(p.get("n_discarded", 0) or 0), "empty": bool(p.get("empty", not p))}


def proposal_name(round_: int, program: Program) -> str:
    """``r<round>_<op kinds>_<6 hex of the program key>``: readable, unique per program."""
    digest = hashlib.sha256(key(program).encode()).hexdigest()[:6]
    return f"r{round_}_{'_'.join(op.name for op in program.ops)}_{digest}"


class Search:
    """The loop of the module docstring over one run (a ``roboart.core.run.Run``: its config and run store)."""

    def __init__(self, pipeline: Run, space: ProgramSpace | None = None, settings: SearchSettings | None = None,
                 on_round: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.pipeline = pipeline
        self.space = space or ProgramSpace()
        self.settings = settings or SearchSettings()
        self.on_round = on_round
        policies = [p.name for p in pipeline.config.policies]
        self.policy = self.settings.policy or policies[0]
        if self.policy not in policies:
            raise SearchError(f"search setting 'policy': {self.policy!r} is not a policy of the config "
                              f"({', '.join(policies)})")
        self.nodes: dict[str, Node] = {}
        self.seen: set[str] = set()
        self.rounds: list[dict[str, Any]] = []
        self.edits_used = 0
        self.stopped = ""
        self.last: dict[str, Any] = {}

    # -- costs --------------------------------------------------------------------------------
    def edits_per_factor(self) -> int:
        return len(self.pipeline.sets.edit_indices()) * len(self.pipeline.sets.check_cameras())

    def remaining(self) -> int | None:
        b = self.settings.budget
        return None if b is None else b - self.edits_used

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        pipe = self.pipeline
        cost = self.edits_per_factor()
        start = pipe.sets.selected_factors()
        need = cost * len(start)
        if self.settings.budget is not None and self.settings.budget < need:
            raise SearchError(f"search setting 'budget' (--budget {self.settings.budget} edits) does not cover "
                              f"round 0: its {len(start)} factor(s) need {need} edits ({cost} each: n_per_factor x "
                              f"cameras)")
        for f in start:
            try:
                program = f.program
            except FactorError as exc:
                raise SearchError(f"round 0: {exc}") from None
            self.nodes[f.name] = Node(f.name, program, 0, "library")
            self.seen.add(key(program))
        self._predict(start, 0, cost)
        for r in range(1, self.settings.rounds + 1):
            slots = self.settings.per_round
            left = self.remaining()
            if left is not None:
                slots = min(slots, left // cost)
            if slots < 1:
                self.stopped = "budget"
                break
            proposals = self.propose(r, slots)
            if not proposals:
                self.stopped = "exhausted"
                break
            factors = []
            for parents, prop in proposals:
                name = proposal_name(r, prop.program)
                self.nodes[name] = Node(name, prop.program, r, prop.kind, parents, prop.change)
                self.seen.add(key(prop.program))
                factors.append(self._factor(name, prop.program))
            self._predict(factors, r, cost)
        else:
            self.stopped = "rounds"
        out = self.result()
        self._write(out)
        return out

    def ranked(self) -> list[Node]:
        return sorted(self.nodes.values(), key=Node.sort_key)

    def parents(self) -> list[Node]:
        """The ``parents`` worst predicted factors. Ties at the cut (many factors predicted at 0)
        are broken towards programs of op kinds not chosen yet, so that a round does not expand
        three near-identical lights while an equally adverse mat waits."""
        ranked = [n for n in self.ranked() if n.predicted is not None]
        p = self.settings.parents
        if len(ranked) <= p:
            return ranked
        cut = ranked[p - 1].predicted
        tied = [n for n in ranked if n.predicted <= cut]  # type: ignore[operator]
        chosen, kinds = [], set()
        for n in tied:  # first the worst of each op-kind signature, in rank order
            sig = tuple(op.name for op in n.program.ops)
            if sig not in kinds and len(chosen) < p:
                chosen.append(n)
                kinds.add(sig)
        chosen += [n for n in tied if n not in chosen][: p - len(chosen)]
        return sorted(chosen, key=Node.sort_key)

    def propose(self, round_: int, slots: int) -> list[tuple[tuple[str, ...], Proposal]]:
        """Up to ``slots`` new (parents, proposal) pairs near the worst predicted factors."""
        rng = np.random.default_rng([self.settings.seed, round_])
        parents = self.parents()
        fresh: set[str] = set()

        def new(program: Program) -> bool:
            k = key(program)
            if k in self.seen or k in fresh:
                return False
            fresh.add(k)
            return True

        combos = []
        for i, a in enumerate(parents):
            for b in parents[i + 1:]:
                for x, y in ((a, b), (b, a)):
                    prog = self.space.combine(x.program, y.program)
                    if prog is not None and new(prog):
                        combos.append(((x.name, y.name), Proposal(prog, "combination", f"{x.name} + {y.name}")))
        mutations = [[((p.name,), m) for m in self.space.mutate(p.program, rng, len(self.space.neighbours(p.program)))]
                     for p in parents]
        n_comb = min(len(combos), max(1, slots // 3)) if slots >= 2 else 0
        chosen = combos[:n_comb]
        queues = [list(q) for q in mutations]
        while len(chosen) < slots and any(queues):
            for q in queues:
                while q and len(chosen) < slots:
                    parents_, m = q.pop(0)
                    if new(m.program):
                        chosen.append((parents_, m))
                        break
        chosen += combos[n_comb: n_comb + slots - len(chosen)]
        return chosen

    # -- predicting through the pipeline --------------------------------------------------------
    def _factor(self, name: str, program: Program) -> Factor:
        return make_factor({"name": name, "ops": program.to_json()}, list(self.pipeline.library.cameras))

    def _predict(self, factors: list[Factor], round_: int, cost: int) -> None:
        try:
            results = self.pipeline.run(factors)
        except RoboartError as exc:  # the rounds so far stay in search.json, with why it stopped
            self.stopped = f"error in round {round_}: {exc}"
            self._write(self.result())
            raise
        self.edits_used += cost * len(factors)
        self.last = results.get(self.policy) or {}
        preds = self.last.get("factors") or {}
        for node in self.nodes.values():
            node.prediction = dict(preds.get(node.name) or {})
        names = [f.name for f in factors]
        best = min((self.nodes[n] for n in names), key=Node.sort_key)
        summary = {"round": round_, "factors": names, "edits": cost * len(factors), "edits_used": self.edits_used,
                   "best": best.name, "best_predicted": best.predicted}
        self.rounds.append(summary)
        log.info("search round %d: %d factor(s), best %s (%s)", round_, len(names), best.name, best.predicted)
        self._write(self.result())
        if self.on_round:
            self.on_round(summary)

    # -- output -------------------------------------------------------------------------------
    def result(self) -> dict[str, Any]:
        ranked = self.ranked()
        factors = []
        for rank, node in enumerate(ranked, 1):
            entry = node.to_json()
            entry["rank"] = rank if node.predicted is not None else None
            factors.append(entry)
        return {"version": VERSION, "policy": self.policy, "r_nom": self.last.get("r_nom"),
                "tau": self.last.get("tau"), "settings": asdict(self.settings), "space": _space_json(self.space),
                "edits_per_factor": self.edits_per_factor(), "edits_used": self.edits_used,
                "budget": self.settings.budget, "stopped": self.stopped or "running", "rounds": list(self.rounds),
                "ranking": [n.name for n in ranked if n.predicted is not None], "factors": factors}

    def _write(self, out: dict[str, Any]) -> None:
        self.pipeline.store.write_file(SEARCH_FILE, json.dumps(out, indent=2, allow_nan=False))


def _space_json(space: ProgramSpace) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(space).items()}


def read_search(path: Any) -> dict[str, Any]:
    """A search.json (a run directory or the file); SearchError in one line if absent or malformed."""
    from pathlib import Path

    p = Path(path)
    p = p / SEARCH_FILE if p.is_dir() else p
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise SearchError(f"{p}: no search results (run `roboart search` first)") from None
    except (OSError, ValueError) as exc:
        raise SearchError(f"{p}: not a readable search.json ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("factors"), list):
        raise SearchError(f"{p}: not a search.json (no 'factors' list)")
    return data

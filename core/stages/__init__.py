"""The stages of a run (``roboart.core.run.Run``), one module each, and what they share.

::

    context    RunContext: config, store, backends (built on first use), settings, executor,
               stats; every stage gets it
    preflight  check_run: backends, factor names, k / n_nom against |S_nom|, before any work
    sets       the factor library, the three observation sets (hashed, fingerprinted, recorded
               once), the edit subset, and the checks on them (cameras, S_nom/S_val overlap,
               the stored run's edit work)
    edit       per-edit seeds and cache keys, Editor.edit and Critic.judge per observation x
               camera, the failure policy
    fused      a cell's edit and critique as one call on a worker process (a local editor and critic)
    checks     the checks on editor and critic output
    assemble   the edited observations a factor keeps (a human override wins over the critic)
    embed      embeddings per policy and set, batched, reusing rows embedded before
    score      scores, tau, predictions; R_nom and truth files; evaluation against truth
    estimate   a factor's preliminary prediction from its first batch of kept edits
    report     the run's output files: predictions.json, report.md, audit.rrd
    calls      how edit, critique and embed run their backend calls: which executor
               (core/execution.py: threads here, or Ray tasks), how many at once, what a worker
               is sent; the run's thread alone commits their results

Each stage is an object made with the run's ``RunContext`` and the stages whose outputs it takes
(``Run.__init__`` wires them: sets <- edit (<- fused) <- assemble; sets <- embed; score; report;
estimate <- assemble, embed, score, report), and calls only their public methods. Each module's
docstring states its stage's inputs and outputs.
"""
from __future__ import annotations

from typing import Callable

from ..errors import RoboartError

ProgressCallback = Callable[[str, int, int], None]


class PipelineError(RoboartError):
    """A run that cannot proceed (bad backend output, mismatched cameras, missing truth)."""

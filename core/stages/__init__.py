"""The stages of ``roboart.core.pipeline.Pipeline``, one module each, and what they share.

::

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
    calls      how edit, critique and embed run their backend calls: which executor
               (core/execution.py: threads here, or Ray tasks), how many at once, what a worker
               is sent; the pipeline's thread alone commits their results

Each of ``sets``, ``edit``, ``fused``, ``assemble``, ``embed`` and ``score`` is a mixin of
``Pipeline``: its methods use the pipeline's ``config``, ``store``, ``stats``, ``quiet`` and
backends, and call one another through ``self``.
"""
from __future__ import annotations

from typing import Callable

from ..errors import RoboartError

ProgressCallback = Callable[[str, int, int], None]


class PipelineError(RoboartError):
    """A run that cannot proceed (bad backend output, mismatched cameras, missing truth)."""

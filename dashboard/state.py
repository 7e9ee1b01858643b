"""The dashboard's state: plain classes that hold what the panels show, tested without a browser.

viser callbacks only call these classes' setters (or mark a panel dirty); the app's render loop
reads them and updates the GUI. Everything here is numpy and the core math (``roboart.core``),
one module per job, all importable from here:

- ``policydata.py`` — :class:`PolicyData` and :class:`FactorData`: one policy's arrays for a run
  (nominal embeddings, cached validation scores, per factor the kept edits with their scores).
- ``threshold.py`` — :class:`ThresholdState`: R_nom -> tau (eq. 4) -> anomaly flags, predicted
  success with intervals, ranking and, with a truth file, Spearman rho and mean absolute error.
- ``embedding_map.py`` — :class:`EmbeddingMap` (a 3-D PCA of nominal and edited embeddings, ray
  picking, colours) and :func:`neighbours` (the k nearest S_nom observations).
- ``review.py`` — :class:`Selection` (which observation is selected) and :class:`ReviewState`
  (review items, filters, navigation and human overrides in the run store).
- ``jobs.py`` — :class:`JobRunner` (background runs with progress, one at a time, so the UI stays
  responsive) and :class:`DirtyFlags` (which panels must be re-rendered).
- ``queue.py`` — :func:`order_by_impact` and :class:`Signals`: the review queue's order (the
  decisions that can change a prediction most first), :func:`critic_margin` from a critic's checks.

The GUI state is server-side and shared: every browser tab sees (and edits) the same state, and
a tab that reconnects gets the current state.
"""
from __future__ import annotations

from roboart.core.evaluate import average_ranks

from .embedding_map import (FLAG_COLOR, NOMINAL_COLOR, OK_COLOR, PALETTE, EmbeddingMap, factor_color,
                            nearest_on_ray, neighbours)
from .jobs import DirtyFlags, JobRunner, JobStatus
from .policydata import NOMINAL, FactorData, PolicyData
from .queue import Signals, critic_margin, order_by_impact
from .review import ReviewFilters, ReviewItem, ReviewState, Selection
from .threshold import ThresholdState, predicted_ranks, true_ranks

__all__ = ["average_ranks", "FLAG_COLOR", "NOMINAL_COLOR", "OK_COLOR", "PALETTE", "EmbeddingMap", "factor_color",
           "nearest_on_ray", "neighbours", "DirtyFlags", "JobRunner", "JobStatus", "NOMINAL", "FactorData",
           "PolicyData", "ReviewFilters", "ReviewItem", "ReviewState", "Selection", "Signals", "ThresholdState",
           "critic_margin", "order_by_impact", "predicted_ranks", "true_ranks"]

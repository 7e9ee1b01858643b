"""One policy's arrays for a run, as the dashboard holds them (numpy only, no GUI, no store).

- :class:`FactorData` — the kept edited observations of one factor: ids, anomaly scores and
  (when stored) their embeddings, with the number the critic or a human discarded.
- :class:`PolicyData` — S_nom's ids and embeddings, the cached S_val scores, the factors, and the
  scoring parameters (k, |S_nom| subsample, seed, score, threshold rule) and R_nom with where it
  came from. ``dashboard/runload.py`` fills it from a run store.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

NOMINAL = "nominal"


@dataclass
class FactorData:
    """The kept (critic- or human-accepted) edited observations of one factor for one policy."""

    name: str
    obs_ids: list[str]
    scores: np.ndarray  # (n,) anomaly scores, higher = more anomalous
    embeddings: np.ndarray | None = None  # (n, D) float32, row i belongs to obs_ids[i]
    n_discarded: int = 0  # observations the critic (or a human) rejected

    def __post_init__(self) -> None:
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if len(self.obs_ids) != len(self.scores):
            raise ValueError(f"factor {self.name!r}: {len(self.obs_ids)} ids but {len(self.scores)} scores")
        if self.embeddings is not None and len(self.embeddings) != len(self.scores):
            raise ValueError(f"factor {self.name!r}: {len(self.embeddings)} embeddings but {len(self.scores)} scores")


@dataclass
class PolicyData:
    """Everything the dashboard needs about one policy in one run."""

    name: str
    nominal_ids: list[str]
    nominal_embeddings: np.ndarray  # (N, D) S_nom
    val_scores: np.ndarray  # (n_val,) scores of S_val against S_nom
    factors: dict[str, FactorData] = field(default_factory=dict)
    k: int | None = None  # neighbours averaged (the run's settings); None: the run does not say
    # measured nominal success rate (paper: ~65%); None = unknown: nothing is predicted until the
    # user chooses one. r_nom_source says where it came from, or why it is unknown.
    r_nom: float | None = None
    truth: dict[str, Any] | None = None  # truth.json: {"nominal": {...}, "factors": {NAME: {"success_rate", "trials"}}}
    truth_error: str | None = None  # why the configured truth file is not used (one line), else None
    val_ids: list[str] = field(default_factory=list)
    n_nom: int | None = None  # seeded subsample of S_nom the scores used (None = all of it)
    seed: int = 0
    score_name: str = "knn-cosine"
    threshold: str = "conformal"  # threshold rule: eq. 4, or "empirical" (config field scoring.threshold)
    r_nom_source: str = ""
    n_nominal_set: int | None = None  # |S_nom| when its embeddings are not loaded (None: len(nominal_ids))
    # the run's PolicySettings (core/settings.py) the scores were made with; the fields above are its
    # values. None: arrays put together by hand (or a run without settings): the fields alone count
    settings: Any = None

    def __post_init__(self) -> None:
        self.val_scores = np.asarray(self.val_scores, dtype=np.float64).reshape(-1)
        if self.n_nominal_set is None or len(self.nominal_ids):
            self.n_nominal_set = len(self.nominal_ids)

    @property
    def n_nom_used(self) -> int:
        """The |S_nom| the scores compare against: the n_nom subsample, else the whole set."""
        return min(self.n_nom or self.n_nominal_set, self.n_nominal_set)

    def locate(self, factor: str, obs_id: str) -> int | None:
        """Row of ``obs_id`` in ``factor`` (or in S_nom for ``factor == "nominal"``)."""
        ids = self.nominal_ids if factor == NOMINAL else (self.factors[factor].obs_ids if factor in self.factors else [])
        try:
            return ids.index(obs_id)
        except ValueError:
            return None

    def embedding(self, factor: str, obs_id: str) -> np.ndarray | None:
        row = self.locate(factor, obs_id)
        if row is None:
            return None
        if factor == NOMINAL:
            return self.nominal_embeddings[row]
        emb = self.factors[factor].embeddings
        return None if emb is None else emb[row]

    def score(self, factor: str, obs_id: str) -> float | None:
        row = self.locate(factor, obs_id)
        if row is None or factor == NOMINAL:
            return None
        return float(self.factors[factor].scores[row])

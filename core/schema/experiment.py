"""The experiment config (``roboart experiment``; ``sim/experiment/config.py`` holds the presets).

Each table is the settings of one step; every field is optional here (a preset fills the rest) and
the loaded dataclasses check their complete values against the same tables. Defaults, and the
paper's sections they come from, live with those dataclasses.
"""
from typing import Annotated, Any, Literal

from ._base import UNSET, Count, IntRange, Lst, Meta, Name, Opt, PathStr, Range, Seed, Table
from .run import MAX_CANDIDATES, MAX_K

Open01 = Annotated[float, Meta(gt=0.0, lt=1.0)]  # a rate or a share strictly inside (0, 1)
Steps = Literal["truth", "predict", "real", "ablation", "targeted", "report"]
MAX_EPISODES = 1_000_000


class PolicySpec(Table):
    name: Opt(Name) = UNSET
    path: Opt(PathStr) = UNSET
    k: Opt(IntRange(1, MAX_K)) = UNSET
    n_nom: Opt(Count | None) = UNSET
    truth: Opt(PathStr | None) = UNSET
    r_nom: Opt(Open01 | None) = UNSET


class Truth(Table):
    episodes: Opt(IntRange(1, MAX_EPISODES)) = UNSET
    seed: Opt(Seed) = UNSET
    reuse: Opt(bool) = UNSET


class Predict(Table):
    n_edit: Opt(IntRange(1, MAX_EPISODES)) = UNSET
    n_candidates: Opt(IntRange(1, MAX_CANDIDATES)) = UNSET
    editor: Opt(Name) = UNSET
    critic: Opt(Name) = UNSET
    score: Opt(Name) = UNSET
    threshold: Opt(Name) = UNSET  # a name of core.conformal.THRESHOLDS, checked there
    seed: Opt(Seed) = UNSET


class Real(Table):
    episodes: Opt(IntRange(1, MAX_EPISODES) | None) = UNSET


class Ablation(Table):
    ks: Opt(Lst(IntRange(1, MAX_K), 1, 64)) = UNSET
    n_noms: Opt(Lst(Count, 1, 64)) = UNSET
    scores: Opt(Lst(Name, 1, 16)) = UNSET


class Targeted(Table):
    policy: Opt(Name) = UNSET
    n_factors: Opt(IntRange(1, 10_000)) = UNSET
    demos: Opt(IntRange(1, MAX_EPISODES)) = UNSET
    seed: Opt(Seed) = UNSET
    original_data: Opt(PathStr | None) = UNSET
    original_episodes: Opt(IntRange(1, MAX_EPISODES) | None) = UNSET
    steps: Opt(IntRange(1, 100_000_000)) = UNSET
    batch_size: Opt(IntRange(1, 65_536)) = UNSET
    lr: Opt(Open01) = UNSET
    warmup: Opt(IntRange(0, 100_000_000)) = UNSET
    schedule: Opt(Literal["constant", "cosine"]) = UNSET
    min_lr: Opt(Range(0.0, 1.0)) = UNSET  # at most lr: checked with it
    mix: Opt(Open01) = UNSET
    threads: Opt(IntRange(1, 1024)) = UNSET
    measure: Opt(Literal["all", "paper", "targeted"]) = UNSET
    episodes: Opt(IntRange(1, MAX_EPISODES) | None) = UNSET


class Experiment(Table):
    """The top level; ``policies`` and the step tables are checked by their own classes."""

    out: Opt(PathStr) = UNSET
    preset: Opt(Literal["tiny", "full"]) = UNSET
    policies: Opt(Lst(Any, 1, 64)) = UNSET
    nominal: Opt(PathStr) = UNSET
    val: Opt(PathStr) = UNSET
    work: Opt(PathStr | None) = UNSET
    factors: Opt(Lst(Name, 1, 10_000)) = UNSET
    library: Opt(PathStr | None) = UNSET
    steps: Opt(Lst(Steps, 1, 6)) = UNSET
    workers: Opt(IntRange(1, 1024)) = UNSET
    resolution: Opt(IntRange(16, 1024)) = UNSET
    max_queries: Opt(IntRange(1, 100_000) | None) = UNSET
    max_steps: Opt(IntRange(1, 10_000_000) | None) = UNSET
    truth: Opt(Any) = UNSET
    predict: Opt(Any) = UNSET
    real: Opt(Any) = UNSET
    ablation: Opt(Any) = UNSET
    targeted: Opt(Any) = UNSET
    quiet: Opt(bool) = UNSET


STEP_TABLES = {"truth": Truth, "predict": Predict, "real": Real, "ablation": Ablation, "targeted": Targeted}

__all__ = ["Experiment", "PolicySpec", "Truth", "Predict", "Real", "Ablation", "Targeted", "STEP_TABLES"]

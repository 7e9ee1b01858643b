"""The run config file (``roboart run CONFIG``; ``core/data/example_run.toml`` documents it).

Types and bounds only: the defaults, and why each is what it is, live with the loaded dataclasses
in ``core/config.py``; an absent field is ``UNSET`` here. Registry names (scores, thresholds,
editors) are checked there too, against the registries that hold them.
"""
from typing import Any, Literal

from ._base import (UNSET, Count, Finite, IntRange, Lst, Name, NonNeg, Opt, PathStr, Range, Seed, Table,
                    Annotated, Meta)

MAX_CANDIDATES = 64  # edits per input the critic chooses from (the paper: 4)
MAX_PER_FACTOR = 1_000_000  # observations edited per factor
MAX_CONCURRENCY = 256  # a thread (or a Ray task) per call in flight: a typo of 10000 would be 10000 threads
MAX_K = 100_000  # neighbours in a kNN score
MIN_RPM, MAX_RPM = 1e-3, 1e6  # request starts per minute: below one a day and a half is a typo
MAX_POLICIES = 64

Rnom = Annotated[float, Meta(gt=0, lt=1)]  # a success rate strictly inside (0, 1)
IndexParams = Annotated[dict[Name, IntRange(0, 1 << 30)], Meta(max_length=16)]


class LeRobotSource(Table):
    """``{ lerobot = PATH | REPO_ID, revision, timesteps, episodes, cameras }``: a LeRobot dataset as an observation set
    (the option values are parsed by ``core/datasets/lerobot_options.py``)."""

    lerobot: PathStr  # a dataset folder, or a repo id found where LeRobot keeps datasets
    revision: Opt(Annotated[str, Meta(min_length=1, max_length=256)]) = UNSET  # a repo id's branch, tag or commit
    cameras: Opt(Annotated[str, Meta(max_length=4096)] | Lst(Name, 1, 64) | Annotated[dict[Name, Name], Meta(max_length=64)]) = UNSET
    timesteps: Opt(Annotated[str, Meta(max_length=4096)] | IntRange(-(1 << 31), 1 << 31) | Lst(IntRange(-(1 << 31), 1 << 31), 1, 100_000)) = UNSET
    episodes: Opt(Annotated[str, Meta(max_length=4096)] | IntRange(0, 1 << 31) | Lst(IntRange(0, 1 << 31), 1, 100_000)) = UNSET


Source = PathStr | LeRobotSource


class Observations(Table):
    nominal: Source
    val: Source
    edit: Opt(Source) = UNSET


class Factors(Table):
    library: Opt(PathStr) = UNSET
    names: Opt(Lst(Name, 1)) = UNSET


class Backend(Table):
    name: Opt(Name) = UNSET
    params: Opt(dict[str, Any]) = UNSET  # free-form: core.schema.check_tree bounds it
    concurrency: Opt(IntRange(1, MAX_CONCURRENCY)) = UNSET
    requests_per_minute: Opt(Range(MIN_RPM, MAX_RPM)) = UNSET


class Execution(Table):
    backend: Opt(Literal["local", "ray"]) = UNSET
    address: Opt(Annotated[str, Meta(min_length=1, max_length=2048)]) = UNSET
    num_cpus: Opt(IntRange(1, 1 << 20)) = UNSET
    num_gpus: Opt(IntRange(0, 1 << 16)) = UNSET
    editor_gpus: Opt(Range(0.0, 1024.0)) = UNSET
    critic_gpus: Opt(Range(0.0, 1024.0)) = UNSET
    embedder_gpus: Opt(Range(0.0, 1024.0)) = UNSET


class Edit(Table):
    n_candidates: Opt(IntRange(1, MAX_CANDIDATES)) = UNSET
    n_per_factor: Opt(IntRange(1, MAX_PER_FACTOR)) = UNSET
    seed: Opt(Seed) = UNSET


class Policy(Table):
    name: Name
    embedder: Name
    params: Opt(dict[str, Any]) = UNSET
    r_nom: Opt(Rnom) = UNSET
    k: Opt(IntRange(1, MAX_K)) = UNSET
    n_nom: Opt(Count) = UNSET
    index: Opt(Name) = UNSET
    index_params: Opt(IndexParams) = UNSET


class Scoring(Table):
    score: Opt(Name) = UNSET
    k: Opt(IntRange(1, MAX_K)) = UNSET
    n_nom: Opt(Count) = UNSET
    r_nom: Opt(Rnom) = UNSET
    threshold: Opt(Name) = UNSET
    seed: Opt(Seed) = UNSET
    index: Opt(Name) = UNSET
    index_params: Opt(IndexParams) = UNSET


class RunFile(Table):
    """A run config file, every table of it."""

    observations: Observations
    policies: Lst(Policy, 1, MAX_POLICIES)
    factors: Opt(Factors) = UNSET
    editor: Opt(Backend) = UNSET
    critic: Opt(Backend) = UNSET
    edit: Opt(Edit) = UNSET
    scoring: Opt(Scoring) = UNSET
    truth: Opt(Annotated[dict[Name, PathStr], Meta(max_length=MAX_POLICIES)]) = UNSET
    execution: Opt(Execution) = UNSET


__all__ = ["RunFile", "Observations", "LeRobotSource", "Factors", "Backend", "Execution", "Edit", "Policy",
           "Scoring", "MAX_CANDIDATES", "MAX_CONCURRENCY", "MAX_K", "MIN_RPM", "MAX_RPM", "Finite", "NonNeg"]


class RemoteClientSettings(Table):
    """The HTTP client of a remote editor, critic or translator (``core/editors/remote.py``)."""

    base_url: Annotated[str, Meta(min_length=1, max_length=2048, pattern=r"^[A-Za-z][A-Za-z0-9+.-]*://")]
    timeout: Range(0.001, 86_400.0)  # seconds: a day at most; 0 or less never answers
    max_retries: IntRange(0, 100)
    backoff: Range(0.0, 3600.0)
    max_backoff: Range(0.0, 86_400.0)
    max_concurrency: IntRange(1, MAX_CONCURRENCY)
    max_retry_after: Range(0.0, 86_400.0)
    requests_per_minute: Range(MIN_RPM, MAX_RPM) | None = None


__all__ += ["RemoteClientSettings"]

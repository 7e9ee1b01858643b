"""Run configuration: validated dataclasses loaded from TOML (``roboart run CONFIG``).

``RunConfig.load(path)`` reads a TOML file (see ``core/data/example_run.toml``, which documents
every field). Relative paths are resolved against the config file's folder: the observation
directories, the factor library, truth files, and backend parameters named ``path``, ``dir`` or
ending in ``_path`` / ``_dir`` (e.g. a policy checkpoint directory). Fields, types and bounds are
declared once in ``core/schema/run.py``; every error is one line naming the field, e.g.
``config field 'scoring.k' must be >= 1, got 0``. The defaults below say why each is what it is.

``RunConfig.to_json()`` is the exact configuration as stored in the run store; ``from_json``
reads it back (``roboart rescore`` uses that).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .conformal import THRESHOLDS  # the names of scoring.threshold, beside the code they name
from .datasets.lerobot import Episodes, LeRobotError, LeRobotOptions, Timesteps, parse_cameras
from .datasets.sources import LeRobotSource, resolve_repo_id
from .editors.weights import looks_like_hub_id
from .errors import RoboartError
from .ann import check_index  # scoring.index / index_params, checked beside the code they name
from .scoring import KNN_SCORES, score_names  # the names of scoring.score
from . import schema
from .schema import run as rs
from .secrets import has_query_secret, has_userinfo
from .tomlfile import read_toml
from .validate import Fail, check_str

# parameter names that hold a secret: the configuration is stored verbatim in the run store
_SECRET = re.compile(r"(api_?key|secret|token|password)$")


class ConfigError(RoboartError, ValueError):
    """A bad run configuration; the message names the field."""


def _carries_userinfo(value: Any) -> bool:
    """A ``scheme://user:pass@host`` URL anywhere in a parameter value (nested tables and lists too)."""
    if isinstance(value, Mapping):
        return any(_carries_userinfo(v) for v in value.values())
    if isinstance(value, list):
        return any(_carries_userinfo(v) for v in value)
    return has_userinfo(value) or has_query_secret(value)


def _path_like_key(key: str) -> bool:
    return key in ("path", "dir") or key.endswith("_path") or key.endswith("_dir")


def _resolve(value: Any, base: Path | None) -> Any:
    if isinstance(value, str) and base is not None and value and not Path(value).expanduser().is_absolute():
        return str((base / Path(value).expanduser()).resolve())
    if isinstance(value, str):
        return str(Path(value).expanduser())
    return value


def _field_error(name: str) -> Fail:
    return lambda why: ConfigError(f"config field '{name}' {why}")


def _path(v: str, name: str, base: Path | None, check: bool, kind: str = "dir") -> Path:
    """A path field, resolved against the config's folder; with ``check``, it must exist."""
    p = Path(_resolve(v, base))
    if check and not (p.is_dir() if kind == "dir" else p.is_file()):
        raise ConfigError(f"config field '{name}': {'directory' if kind == 'dir' else 'file'} not found: {p}")
    return p


def _params(v: Any, name: str, base: Path | None) -> dict[str, Any]:
    """A backend's free-form params: bounded, free of secrets, path-like ones resolved."""
    if v is schema.UNSET:
        return {}
    schema.check_tree(v, ConfigError, "config field", name)
    for k in v:
        if _SECRET.search(str(k).lower()):
            raise ConfigError(f"config field '{name}.{k}': secrets never go in a config (it is "
                              f"stored in the run); backends read API keys from the environment")
        if _carries_userinfo(v[k]):  # the value is not echoed: it holds the secret
            raise ConfigError(f"config field '{name}.{k}': a URL must not carry credentials "
                              f"(user:pass@host or ?key=...; the config is stored in the run); backends read "
                              f"API keys from the environment")
    return {k: (_resolve(x, base) if _path_like_key(k) else x) for k, x in v.items()}


def _set(obj: Any, table: Any, skip: tuple[str, ...] = ()) -> Any:
    """``obj`` with the fields ``table`` (a schema struct) gives; absent ones keep ``obj``'s default."""
    for k, v in schema.given(table).items():
        if k not in skip:
            setattr(obj, k, v)
    return obj


@dataclass
class ObservationsConfig:
    # each set is an ObservationSet folder or a LeRobot dataset (core/datasets/sources.py)
    nominal: Path | LeRobotSource  # S_nom: the reference set the kNN scores compare against (paper section 3)
    val: Path | LeRobotSource  # S_val: calibrates tau (eq. 4)
    edit: Path | LeRobotSource | None = None  # the observations to edit; None = val, as the paper edits S_val (4.1)

    @property
    def edit_dir(self) -> Path | LeRobotSource:
        return self.edit if self.edit is not None else self.val


def _observation_source(v: Any, name: str, base: Path | None, check: bool) -> Path | LeRobotSource | None:
    """A set named by its folder, or a LeRobot dataset: ``{ lerobot = PATH, timesteps, episodes, cameras }``."""
    if v is schema.UNSET:
        return None
    if isinstance(v, str):
        return _path(v, name, base, check)
    t = schema.given(v)
    named, repo_id = v.lerobot, None
    revision = t.get("revision")
    if looks_like_hub_id(named) and (revision is not None or not Path(_resolve(named, base)).is_dir()):
        try:  # a repo id: found offline where LeRobot keeps datasets (core/datasets/sources.py)
            path, repo_id = resolve_repo_id(named, revision), named
        except LeRobotError as exc:
            if check:
                raise ConfigError(f"config field '{name}.lerobot': {exc}") from None
            path, repo_id = Path(named), named
    else:
        if revision is not None:
            raise ConfigError(f"config field '{name}.revision' is for a dataset named by its repo id")
        path = _path(named, f"{name}.lerobot", base, check)
    try:
        options = LeRobotOptions(parse_cameras(t.get("cameras"), f"config field '{name}.cameras'"),
                                 Timesteps.parse(t.get("timesteps", "0"), f"config field '{name}.timesteps'"),
                                 Episodes.parse(t.get("episodes"), f"config field '{name}.episodes'"))
    except LeRobotError as exc:
        raise ConfigError(str(exc)) from None
    return LeRobotSource(path, options, repo_id, revision)


@dataclass
class FactorsConfig:
    library: Path | None = None  # None = the paper's twelve factors (core/data/factors.toml)
    names: list[str] | None = None  # a subset to run; None = every factor in the library


MAX_CONCURRENCY = rs.MAX_CONCURRENCY  # a thread (or a Ray task) per call in flight (declared in core/schema/run.py)


@dataclass
class BackendConfig:
    name: str
    params: dict[str, Any] = field(default_factory=dict)
    # calls in flight at once. None: the backend's own, i.e. a remote (HTTP) backend's max_concurrency
    # parameter (which this replaces), one call at a time for a local model in this process (not
    # thread-safe), 2 x the cluster's CPUs for a local model on Ray (every worker busy)
    concurrency: int | None = None
    # a remote backend's request starts per minute. None: no pace of our own (the server's 429 and
    # Retry-After pace us); set your tier's limit so that no paid quota goes to rejected requests
    requests_per_minute: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "params": dict(self.params), "concurrency": self.concurrency,
                "requests_per_minute": self.requests_per_minute}


EXECUTION_BACKENDS = ("local", "ray")


@dataclass
class ExecutionConfig:
    """Where editing, critique and embedding run: this process ("local") or Ray tasks ("ray").
    Remote (HTTP) backends always run on threads of the driver: their work is waiting on a server."""

    backend: str = "local"  # nothing to set up; "ray" needs `pip install 'roboart[ray]'`
    address: str | None = None  # ray: None starts a Ray instance here; "auto" / "ray://head:10001" joins a cluster
    num_cpus: int | None = None  # ray, started here: the CPUs it may use; None = Ray's count (every core)
    num_gpus: int | None = None  # ray, started here: the GPUs it may use; None = Ray's count (every GPU)
    # GPUs one task of each stage asks Ray for: 0 = none (the CPU models); 1 for a GPU editor, 0.5
    # to let two tasks share a GPU
    editor_gpus: float = 0.0
    critic_gpus: float = 0.0
    embedder_gpus: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"backend": self.backend, "address": self.address, "num_cpus": self.num_cpus,
                "num_gpus": self.num_gpus, "editor_gpus": self.editor_gpus, "critic_gpus": self.critic_gpus,
                "embedder_gpus": self.embedder_gpus}


def _backend_config(t: Any, where: str, default: str, base: Path | None) -> BackendConfig:
    """``[editor]`` / ``[critic]``: name, params and how many calls run at once."""
    if t is schema.UNSET:
        return BackendConfig(default)
    cfg = _set(BackendConfig(default), t, skip=("params",))
    cfg.params = _params(t.params, f"{where}.params", base)
    for key, param in (("concurrency", "max_concurrency"), ("requests_per_minute", "requests_per_minute")):
        if getattr(cfg, key) is not None and param in cfg.params:
            raise ConfigError(f"config fields '{where}.{key}' and '{where}.params.{param}' say the same "
                              f"thing; keep '{where}.{key}'")
    return cfg


def _execution_config(t: Any) -> ExecutionConfig:
    ex = ExecutionConfig() if t is schema.UNSET else _set(ExecutionConfig(), t)
    for key in ("editor_gpus", "critic_gpus", "embedder_gpus"):
        setattr(ex, key, float(getattr(ex, key)))
    ray_only = [k for k in ("address", "num_cpus", "num_gpus", "editor_gpus", "critic_gpus", "embedder_gpus")
                if getattr(ex, k) not in (None, 0.0)]
    if ex.backend != "ray" and ray_only:
        raise ConfigError(f"config field 'execution.{ray_only[0]}' applies to backend = \"ray\" only "
                          f"(config field 'execution.backend' is {ex.backend!r})")
    if ex.address and (ex.num_cpus is not None or ex.num_gpus is not None):
        key = "num_cpus" if ex.num_cpus is not None else "num_gpus"
        raise ConfigError(f"config field 'execution.{key}' sizes a Ray instance started here; a cluster at "
                          f"'execution.address' has its own")
    return ex


@dataclass
class EditConfig:
    n_candidates: int = 4  # the paper generates four edits per input and lets the critic choose (4.1)
    n_per_factor: int = 100  # the paper edits 100 observations per factor (5.1)
    seed: int = 0  # run seed; per-edit seeds derive from (seed, obs id, factor, camera)


@dataclass
class PolicyConfig:
    name: str
    embedder: str  # EMBEDDERS registry name: "policy" (sample checkpoints), "torch-hook", ...
    params: dict[str, Any] = field(default_factory=dict)
    r_nom: float | None = None  # this policy's nominal success rate; overrides scoring.r_nom
    k: int | None = None  # this policy's kNN k; overrides scoring.k
    n_nom: int | None = None  # this policy's |S_nom| subsample; overrides scoring.n_nom
    index: str | None = None  # this policy's kNN search; overrides scoring.index
    index_params: dict[str, int] | None = None  # its knobs; override scoring.index_params


@dataclass
class ScoringConfig:
    score: str = "knn-cosine"  # mean of the k smallest cosine distances (section 4.2, appendix D)
    k: int = 5  # appendix D's ablations find small k work best
    n_nom: int | None = None  # seeded subsample of S_nom (appendix D ablates its size); None = all
    r_nom: float | None = None  # nominal success rate R_nom in (0, 1); None = from the truth file
    threshold: str = "conformal"  # eq. 4; "empirical" = the plain quantile the paper also mentions
    seed: int = 0  # seed of the S_nom subsample
    index: str = "auto"  # kNN search: exact below ann.AUTO_MIN_ROWS rows of S_nom, else FAISS ivf-flat
    index_params: dict[str, int] = field(default_factory=dict)  # e.g. {nprobe = 32}; {} = from |S_nom|


@dataclass
class RunConfig:
    observations: ObservationsConfig
    policies: list[PolicyConfig]
    factors: FactorsConfig = field(default_factory=FactorsConfig)
    editor: BackendConfig = field(default_factory=lambda: BackendConfig("procedural"))  # offline default
    critic: BackendConfig = field(default_factory=lambda: BackendConfig("heuristic"))  # offline default
    edit: EditConfig = field(default_factory=EditConfig)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    truth: dict[str, Path] = field(default_factory=dict)  # policy name -> truth.json
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)  # this process, or Ray tasks
    source: Path | None = None  # the config file this came from

    # --- loading ----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, check_paths: bool = True) -> "RunConfig":
        p = Path(path)
        data = read_toml(p, "config file", ConfigError)
        try:
            cfg = cls.from_dict(data, base_dir=p.resolve().parent, check_paths=check_paths)
        except ConfigError as exc:
            raise ConfigError(f"{p}: {exc}") from None
        cfg.source = p.resolve()
        return cfg

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base_dir: str | Path | None = None,
                  check_paths: bool = True) -> "RunConfig":
        base = None if base_dir is None else Path(base_dir)
        f = schema.decode(data, rs.RunFile, ConfigError, "config field")  # fields, types, bounds

        o = f.observations
        obs = ObservationsConfig(_observation_source(o.nominal, "observations.nominal", base, check_paths),
                                 _observation_source(o.val, "observations.val", base, check_paths),
                                 _observation_source(o.edit, "observations.edit", base, check_paths))

        factors = FactorsConfig()
        if f.factors is not schema.UNSET:
            if f.factors.library is not schema.UNSET:
                factors.library = _path(f.factors.library, "factors.library", base, check_paths, kind="file")
            if f.factors.names is not schema.UNSET:
                if len(set(f.factors.names)) != len(f.factors.names):
                    raise ConfigError("config field 'factors.names' lists a factor twice")
                factors.names = list(f.factors.names)

        editor = _backend_config(f.editor, "editor", "procedural", base)
        critic = _backend_config(f.critic, "critic", "heuristic", base)
        edit = EditConfig() if f.edit is schema.UNSET else _set(EditConfig(), f.edit)

        policies: list[PolicyConfig] = []
        for i, raw in enumerate(f.policies):
            pol = _set(PolicyConfig(raw.name, raw.embedder), raw, skip=("params",))
            pol.params = _params(raw.params, f"policies[{i}].params", base)
            if pol.name in {p.name for p in policies}:
                raise ConfigError(f"config field 'policies[{i}].name': duplicate policy name {pol.name!r}")
            policies.append(pol)

        scoring = ScoringConfig() if f.scoring is schema.UNSET else _set(ScoringConfig(), f.scoring)
        check_str(scoring.score, _field_error("scoring.score"), score_names())
        check_str(scoring.threshold, _field_error("scoring.threshold"), THRESHOLDS)
        scoring.index, scoring.index_params = _index_fields("scoring", scoring.index, scoring.index_params or None,
                                                            scoring.score)
        for i, pol in enumerate(policies):  # a policy's index or knobs override [scoring]'s, checked together
            if pol.index is not None or pol.index_params is not None:
                index, params = _index_fields(f"policies[{i}]", scoring.index if pol.index is None else pol.index,
                                              pol.index_params, scoring.score)
                pol.index, pol.index_params = (None if pol.index is None else index,
                                               None if pol.index_params is None else params)

        truth = {}
        for name, v in ({} if f.truth is schema.UNSET else f.truth).items():
            if name not in {p.name for p in policies}:
                raise ConfigError(f"config field 'truth.{name}' names no policy in 'policies'")
            truth[name] = _path(v, f"truth.{name}", base, check_paths, kind="file")

        execution = _execution_config(f.execution)

        for i, pol in enumerate(policies):
            if pol.r_nom is None and scoring.r_nom is None and pol.name not in truth:
                raise ConfigError(f"config field 'scoring.r_nom' is required (or 'policies[{i}].r_nom', or a "
                                  f"truth file 'truth.{pol.name}' with a nominal success rate)")
        return cls(obs, policies, factors, editor, critic, edit, scoring, truth, execution)

    # --- the exact configuration as JSON ----------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        s = lambda p: None if p is None else p.to_json() if isinstance(p, LeRobotSource) else str(p)  # noqa: E731
        return {
            "observations": {"nominal": s(self.observations.nominal), "val": s(self.observations.val),
                             "edit": s(self.observations.edit)},
            "factors": {"library": s(self.factors.library), "names": self.factors.names},
            "editor": self.editor.to_json(),
            "critic": self.critic.to_json(),
            "edit": {"n_candidates": self.edit.n_candidates, "n_per_factor": self.edit.n_per_factor,
                     "seed": self.edit.seed},
            "policies": [{"name": p.name, "embedder": p.embedder, "params": dict(p.params), "r_nom": p.r_nom,
                          "k": p.k, "n_nom": p.n_nom, "index": p.index, "index_params": p.index_params}
                         for p in self.policies],
            "scoring": {"score": self.scoring.score, "k": self.scoring.k, "n_nom": self.scoring.n_nom,
                        "r_nom": self.scoring.r_nom, "threshold": self.scoring.threshold, "seed": self.scoring.seed,
                        "index": self.scoring.index, "index_params": dict(self.scoring.index_params)},
            "truth": {k: str(v) for k, v in self.truth.items()},
            "execution": self.execution.to_json(),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any], check_paths: bool = False) -> "RunConfig":
        """Read back ``to_json()`` (paths are absolute there; ``None`` entries mean the default)."""
        def strip(d: Any) -> Any:
            if isinstance(d, Mapping):
                return {k: strip(v) for k, v in d.items() if v is not None}
            if isinstance(d, list):
                return [strip(v) for v in d]
            return d
        return cls.from_dict(strip(data), base_dir=None, check_paths=check_paths)

    def policy(self, name: str) -> PolicyConfig:
        for p in self.policies:
            if p.name == name:
                return p
        raise ConfigError(f"unknown policy {name!r}; the config has: {', '.join(p.name for p in self.policies)}")


def _index_fields(where: str, index: Any, params: Any, score: str) -> tuple[str, dict[str, int]]:
    """``index`` / ``index_params`` of [scoring] or a policy (core/ann.py), checked; errors name the field."""
    index, params = check_index(index, params, _field_error(f"{where}.index"),
                                lambda name: _field_error(f"{where}.index_params" + (f".{name}" if name else "")))
    if score not in KNN_SCORES and (index not in ("auto", "exact") or params):
        raise ConfigError(f"config field '{where}.index' applies to the kNN scores ({', '.join(KNN_SCORES)}) only; "
                          f"scoring.score is {score!r}")
    return index, params

"""Configuration of ``roboart experiment``: validated dataclasses with a ``tiny`` and a ``full`` preset.

The full preset follows the paper's section 5 and appendices D-E; every default says where it
comes from. The tiny preset is the same experiment shrunk until it runs end to end in seconds
(CI). Errors name the field: ``experiment config field 'truth.episodes' must be >= 1, got 0``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from roboart.core import schema
from roboart.core.conformal import THRESHOLDS
from roboart.core.errors import RoboartError
from roboart.core.factors import PAPER_FACTORS
from roboart.core.schema import experiment as es
from roboart.core.scoring import SCORES
from roboart.core.validate import check_str

PRESETS = ("tiny", "full")
STEPS = ("truth", "predict", "real", "ablation", "targeted", "report")
POLICY_NAMES = ("hybrid", "diffusion")


class ExperimentError(RoboartError, ValueError):
    """A bad experiment configuration or a missing input; the message names the field or file."""


def _bad(name: str, why: str) -> ExperimentError:
    return ExperimentError(f"experiment config field {name!r} {why}")


def _plain(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def _check(obj: Any, table: type, root: str | None = None) -> None:
    """``obj``'s fields against its table of ``core/schema/experiment.py`` (types and bounds)."""
    values = {f.name: _plain(getattr(obj, f.name)) for f in fields(obj) if not f.name.startswith("_")}
    schema.decode(values, table, ExperimentError, "experiment config field", root=obj._where if root is None else root)


@dataclass
class PolicySpec:
    """One policy under test: its checkpoint and the detector the paper found best for it."""

    name: str
    path: Path
    k: int  # neighbours in the kNN score (section 5.1: 5 for pi_hyb, 10 for pi_dfn)
    n_nom: int | None  # |S_nom| (section 5.1: 3000 for pi_hyb, 500 for pi_dfn); None = all of S_nom
    truth: Path | None = None  # a truth.json to reuse (default: beside the checkpoint)
    r_nom: float | None = None  # override R_nom (default: the nominal success measured in the cell)
    _where: str = field(default="policies", repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise _bad("policies", f"names a policy without a name: {self.name!r}")
        self._where = f"policies.{self.name}"
        _check(self, es.PolicySpec)
        self.path = Path(self.path)
        if self.truth is not None:
            self.truth = Path(self.truth)


@dataclass
class TruthConfig:
    """Step 1: success rates measured by rollouts in the cell (the paper's hardware trials)."""

    episodes: int = 50  # >= 50 matched-seed episodes per condition (the paper ran 20+)
    # seeds seed .. seed + episodes - 1 under every condition (matched-seed control); 200000 as the
    # shipped truth files: disjoint from the training seeds (0 ..), whose layouts the policies have seen
    seed: int = 200_000
    reuse: bool = True  # reuse a policy's truth.json when it covers the factors with enough trials
    _where: str = field(default="truth", repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self, es.Truth)


@dataclass
class PredictConfig:
    """Step 2: Algorithm 1 through the pipeline (editor, critic, embeddings, kNN, conformal tau)."""

    n_edit: int = 100  # section 5.1: 100 edited observations per factor, from S_val
    n_candidates: int = 4  # section 4.1: four candidate edits per input, the critic picks one
    editor: str = "procedural"  # the offline default editor
    critic: str = "heuristic"  # the offline default critic
    score: str = "knn-cosine"  # eq. 2 generalised to the mean of k distances (section 5.1)
    threshold: str = "conformal"  # eq. 4
    seed: int = 0  # edit seed and S_nom subsample seed
    _where: str = field(default="predict", repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self, es.Predict)
        check_str(self.threshold, lambda why: _bad(f"{self._where}.threshold", why), THRESHOLDS)


@dataclass
class RealConfig:
    """Step 4 (section 5.3, appendix E): the detector on real first frames rendered under each factor."""

    episodes: int | None = None  # first frames per factor; None = the truth seeds (the paper's 20+)
    _where: str = field(default="real", repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self, es.Real)


@dataclass
class AblationConfig:
    """Step 5 (appendix D): k x |S_nom| grid; cells beyond the data are reported as skipped."""

    ks: tuple[int, ...] = (1, 5, 10, 25, 50, 100)  # appendix D's k values
    n_noms: tuple[int, ...] = (200, 500, 1000, 2000, 3000)  # appendix D's |S_nom| values
    scores: tuple[str, ...] = SCORES  # remedies: other scores
    _where: str = field(default="ablation", repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self, es.Ablation)
        self.ks, self.n_noms, self.scores = tuple(self.ks), tuple(self.n_noms), tuple(self.scores)


@dataclass
class TargetedConfig:
    """Step 6 (section 5.2): targeted data under the factors predicted worst, co-fine-tuning."""

    policy: str = "hybrid"  # the paper fine-tunes pi_hyb
    n_factors: int = 3  # the three factors predicted worst
    demos: int = 100  # ~100 demonstrations (one hour of data) per factor
    seed: int = 700_000  # demonstration seeds: disjoint from training (0..) and truth seeds
    original_data: Path | None = None  # the original training demos; None = re-collected with the
    original_episodes: int | None = None  # ... training seeds recorded in the checkpoint (this many;
    # None = all of them, which reproduces the training data exactly: collection is deterministic per seed)
    steps: int = 6000  # paper: 20K steps; 6000 measured better than 1500 here (sample_data/experiment_targeted_variants)
    batch_size: int = 32  # as the sample policies' training
    lr: float = 3e-5  # reduced: paper 5e-6 against 1e-4 for training; here 1/10 of training's 3e-4
    warmup: int = 150  # linear warm-up (the reduced rate is reached after 10% of the steps)
    # after warm-up: "constant" (the paper's recipe as written) or "cosine" decay to min_lr (how the
    # shipped sample policies were trained last; see sample_data/experiment/report.md for both)
    schedule: str = "constant"
    min_lr: float = 1e-6
    mix: float = 0.2  # each batch 80% original, 20% new data (section 5.2)
    threads: int = 2
    # re-measured conditions: "all" = nominal and every factor; "paper" = nominal, the targeted
    # factors and the other lighting and background factors (what section 5.2 measured);
    # "targeted" = nominal and the targeted factors only (the cheapest)
    measure: str = "all"
    # episodes per re-measured condition: None = the truth seeds, compared with the truth itself;
    # N = the first N truth seeds, rolling out the original policy on them too (a cheaper matched pair)
    episodes: int | None = None
    _where: str = field(default="targeted", repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self, es.Targeted)
        if self.original_data is not None:
            self.original_data = Path(self.original_data)
        if self.min_lr > self.lr:
            raise _bad("targeted.min_lr", f"must be a number in [0.0, {self.lr!r}] (at most lr), got {self.min_lr!r}")


@dataclass
class ExperimentConfig:
    out: Path
    preset: str
    policies: list[PolicySpec]
    nominal: Path  # S_nom: first frames of training episodes
    val: Path  # S_val: first frames of held-out episodes (calibration, and the images edited)
    work: Path | None = None  # run store, rollouts, real frames, targeted data; None = OUT/work
    factors: tuple[str, ...] = tuple(PAPER_FACTORS)  # the paper's twelve factors
    # the factor library the predictions edit with (None = the paper's twelve, core/data/factors.toml);
    # its names are the cell's realisation names (sim/data/factors.toml realises both libraries)
    library: Path | None = None
    steps: tuple[str, ...] = STEPS
    workers: int = 2  # rollout / collect processes (this machine has 2 cores)
    resolution: int = 96  # the cell's default camera resolution (the policies' input size)
    max_queries: int | None = None  # None = the cell's default (the paper's cap of 30 queries)
    max_steps: int | None = None  # None = the cell's default episode cap
    truth: TruthConfig = field(default_factory=TruthConfig)
    predict: PredictConfig = field(default_factory=PredictConfig)
    real: RealConfig = field(default_factory=RealConfig)
    ablation: AblationConfig = field(default_factory=AblationConfig)
    targeted: TargetedConfig = field(default_factory=TargetedConfig)
    quiet: bool = False
    _where: str = field(default="experiment", repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self, es.Experiment, root="")
        self.out, self.nominal, self.val = Path(self.out), Path(self.nominal), Path(self.val)
        self.library = Path(self.library) if self.library is not None else None
        self.work = Path(self.work) if self.work is not None else self.out / "work"
        self.factors, self.steps = tuple(self.factors), tuple(self.steps)
        if not self.policies:
            raise _bad("policies", "must name at least one policy")
        names = [p.name for p in self.policies]
        if len(set(names)) != len(names):
            raise _bad("policies", f"names a policy twice: {names}")
        if not self.factors or "nominal" in self.factors or len(set(self.factors)) != len(self.factors):
            raise _bad("factors", f"must be distinct off-nominal factor names, got {list(self.factors)}")
        if len(self.factors) < 2:
            raise _bad("factors", "needs at least 2 factors (Spearman rho compares rankings)")
        if "targeted" in self.steps and self.targeted.policy not in names:
            raise _bad("targeted.policy", f"{self.targeted.policy!r} is not among the policies {names}")
        self.targeted.n_factors = min(self.targeted.n_factors, len(self.factors))

    def policy(self, name: str) -> PolicySpec:
        for p in self.policies:
            if p.name == name:
                return p
        raise ExperimentError(f"unknown policy {name!r}; the experiment has {[p.name for p in self.policies]}")

    def cell_config(self):
        from roboart.sim.config import CellConfig

        caps = {k: getattr(self, k) for k in ("max_queries", "max_steps") if getattr(self, k) is not None}
        return CellConfig(resolution=self.resolution, **caps)

    def to_json(self) -> dict[str, Any]:
        def clean(obj: Any) -> Any:
            if isinstance(obj, Path):
                return str(obj)
            if isinstance(obj, dict):
                return {k: clean(v) for k, v in obj.items() if not k.startswith("_")}
            if isinstance(obj, (list, tuple)):
                return [clean(v) for v in obj]
            return obj

        return clean(asdict(self))


# Detector defaults per policy: section 5.1 (k = 5, |S_nom| = 3000 for pi_hyb; k = 10, |S_nom| = 500
# for pi_dfn). Another policy name gets the hybrid's.
PAPER_DETECTOR = {"hybrid": (5, 3000), "diffusion": (10, 500)}


def default_sample_root() -> Path:
    """``sample_data`` in the working directory, else beside the installed ``sim`` package."""
    cwd = Path("sample_data")
    if cwd.is_dir():
        return cwd
    return Path(__file__).resolve().parents[2] / "sample_data"


def make_config(preset: str, out: str | Path, policies: dict[str, str | Path] | None = None,
                names: tuple[str, ...] | list[str] = POLICY_NAMES, **overrides: Any) -> ExperimentConfig:
    """A preset with overrides: top-level fields by name, sub-configs as dicts (``truth={"episodes": 5}``).

    ``policies`` maps a policy name to its checkpoint; the default is ``sample_data/policies/<name>``.
    """
    if preset not in PRESETS:
        raise _bad("preset", f"must be one of {', '.join(PRESETS)}, got {preset!r}")
    root = default_sample_root()
    paths = {n: Path(p) for n, p in (policies or {}).items()}
    names = list(names) if names else list(paths) or list(POLICY_NAMES)
    tiny = preset == "tiny"
    specs = []
    for n in names:
        k, n_nom = PAPER_DETECTOR.get(n, PAPER_DETECTOR["hybrid"])
        if tiny:
            k, n_nom = 2, None
        specs.append(PolicySpec(n, paths.get(n, root / "policies" / n), k, n_nom))
    base: dict[str, Any] = dict(nominal=root / "observations" / "nominal", val=root / "observations" / "val")
    if tiny:
        # Everything shrunk to seconds: two factors, a handful of episodes and edits, short episodes.
        base.update(factors=("light_blue", "mat_red"), max_queries=3, max_steps=12, workers=1,
                    truth=TruthConfig(episodes=2, reuse=False), predict=PredictConfig(n_edit=3, n_candidates=2),
                    ablation=AblationConfig(ks=(1, 2), n_noms=(2, 4, 1000), scores=("knn-cosine", "mahalanobis")),
                    targeted=TargetedConfig(n_factors=2, demos=1, original_episodes=2, steps=3, batch_size=4,
                                            warmup=1, lr=1e-4, threads=1))
    subs = {"truth": TruthConfig, "predict": PredictConfig, "real": RealConfig, "ablation": AblationConfig,
            "targeted": TargetedConfig}
    given = {k: v for k, v in overrides.items() if v is not None and k != "policy_overrides"}
    schema.decode(_plain(given), es.Experiment, ExperimentError, "experiment config field")  # unknown, types, bounds
    for key, value in given.items():
        if key in subs:
            schema.decode(_plain(value), es.STEP_TABLES[key], ExperimentError, "experiment config field", root=key)
            base[key] = replace(base.get(key) or subs[key](), **value)
        else:
            base[key] = value
    for name, over in (overrides.get("policy_overrides") or {}).items():
        spec = next((s for s in specs if s.name == name), None)
        if spec is None:
            raise _bad("policies", f"override for unknown policy {name!r}")
        schema.decode(_plain(over), es.PolicySpec, ExperimentError, "experiment config field", root=f"policies.{name}")
        specs[specs.index(spec)] = replace(spec, **over)
    return ExperimentConfig(out=Path(out), preset=preset, policies=specs, **base)

"""One run's detector settings, resolved once: k, |S_nom|, R_nom, index and threshold per policy.

Each value comes with where it came from, in the words a user can act on::

    k       policies[i].k  >  scoring.k  (the config; "default scoring.k" when the file left it out)
    n_nom   policies[i].n_nom  >  scoring.n_nom  (None: all of S_nom)
    r_nom   policies[i].r_nom  >  scoring.r_nom  >  the policy's truth file (nominal.success_rate)
    index   policies[i].index  >  scoring.index
    a command's own flag (``roboart rescore --k 1``) overrides any of them and is named as the source.

:meth:`Settings.resolve` is the one place that applies these rules. The pipeline resolves once,
builds its ``Detector`` from :meth:`PolicySettings.detector`, and stores the settings it scored with
in the run (``RUN/settings.json``, :meth:`Settings.save`); the CLI summary and the dashboard read
them back (:meth:`Settings.of_run`) and resolve nothing themselves.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from .config import ConfigError, ScoringConfig
from .errors import RoboartError

FILE = "settings.json"  # in the run directory, beside config.json and predictions.json
R_NOM_SOURCES = ("config policies.r_nom", "config scoring.r_nom")  # the words predictions.json records


class TruthFileError(RoboartError):
    """A truth file that is missing or malformed (the message names the file)."""


def check_r_nom(value: Any, where: str) -> float:
    """R_nom as a float in (0, 1), or a ConfigError naming ``where`` (a config field or a flag)."""
    try:
        r = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} must be a number in (0, 1), got {value!r}") from None
    if not 0 < r < 1:
        raise ConfigError(f"{where} must be a number in (0, 1), got {value!r}")
    return r


def read_truth(path: Any) -> dict[str, Any]:
    """A policy's truth file (``{"nominal": {...}, "factors": {name: {success_rate, trials}}}``),
    parsed; a missing or malformed file is a TruthFileError naming it."""
    from pathlib import Path

    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise TruthFileError(f"{path}: truth file not found") from None
    except json.JSONDecodeError as exc:
        raise TruthFileError(f"{path}: invalid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("factors"), dict):
        raise TruthFileError(f"{path}: field 'factors' must map factor names to {{success_rate, trials}}")
    return data


def _check_count(value: Any, where: str) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < 1:
        raise ConfigError(f"{where} must be >= 1, got {value}")
    return int(value)


@dataclass(frozen=True)
class PolicySettings:
    """The detector settings of one policy and where each came from (``sources``: field -> words).

    ``r_nom`` is None when nothing gives one; ``r_nom_error`` then says why (the truth file is
    missing, malformed, or no field names R_nom) and :meth:`require_r_nom` raises it.
    """

    policy: str
    score: str
    k: int
    n_nom: int | None
    r_nom: float | None
    threshold: str
    seed: int
    index: str = "auto"
    index_params: Mapping[str, int] = field(default_factory=dict)
    sources: Mapping[str, str] = field(default_factory=dict)
    r_nom_error: str | None = None

    def source(self, name: str) -> str:
        return self.sources.get(name, "")

    def require_r_nom(self) -> float:
        if self.r_nom is None:
            raise ConfigError(self.r_nom_error or f"no R_nom for policy {self.policy!r}")
        return self.r_nom

    def override(self, where: Mapping[str, str] | None = None, **values: Any) -> "PolicySettings":
        """These settings with some values replaced (None = keep), each checked once and its source
        named ``where[name]`` (e.g. ``{"k": "--k"}``; default: the parameter's own name)."""
        where = dict(where or {})
        changed: dict[str, Any] = {}
        sources = dict(self.sources)
        for name, value in values.items():
            if value is None:
                continue
            if name not in {"k", "n_nom", "r_nom", "index", "threshold"}:
                raise TypeError(f"PolicySettings.override: unknown setting {name!r}")
            said = where.get(name, name)
            if name in ("k", "n_nom"):
                value = _check_count(value, said)
            elif name == "r_nom":
                value = check_r_nom(value, said)
                changed["r_nom_error"] = None
            changed[name] = value
            sources[name] = said
        return dataclasses.replace(self, sources=sources, **changed) if changed else self

    def detector(self, index: str | None = None, index_params: Mapping[str, int] | None = None):
        """The ``Detector`` these settings describe (``index``: the search resolved for |S_nom|, where
        the caller resolved "auto"; default: the setting as given)."""
        from .detector import Detector

        return Detector(score=self.score, k=self.k, n_nom=self.n_nom, threshold=self.threshold, seed=self.seed,
                        index=self.index if index is None else index,
                        index_params=dict(self.index_params if index_params is None else index_params))

    def to_json(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["index_params"], out["sources"] = dict(self.index_params), dict(self.sources)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "PolicySettings":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class Settings:
    """Every policy's :class:`PolicySettings`, by name."""

    policies: Mapping[str, PolicySettings]

    def __getitem__(self, policy: str) -> PolicySettings:
        try:
            return self.policies[policy]
        except KeyError:
            raise ConfigError(f"unknown policy {policy!r}; the settings have: {', '.join(self.policies)}") from None

    def __contains__(self, policy: str) -> bool:
        return policy in self.policies

    def with_policy(self, settings: PolicySettings) -> "Settings":
        return Settings({**self.policies, settings.policy: settings})

    # --- the one resolution -------------------------------------------------------------------
    @classmethod
    def resolve(cls, config: Any, truth: Callable[[str], Mapping[str, Any] | None] | None = None) -> "Settings":
        """From a ``RunConfig`` and the policies' truth files (``truth(policy)`` -> the parsed file or
        None; it may raise a RoboartError, recorded as the policy's ``r_nom_error``; default: read
        ``config.truth[policy]`` with :func:`read_truth`)."""
        if truth is None:
            def truth(name: str) -> dict[str, Any] | None:
                path = config.truth.get(name)
                return None if path is None else read_truth(path)
        from .evaluate import truth_nominal_success

        sc = config.scoring
        defaults = {f.name: f.default for f in dataclasses.fields(ScoringConfig)}

        def scoring_source(name: str) -> str:
            value = getattr(sc, name)
            return f"default scoring.{name}" if value == defaults.get(name) else f"config scoring.{name}"

        out = {}
        for i, pc in enumerate(config.policies):
            sources = {"score": scoring_source("score"), "threshold": scoring_source("threshold"),
                       "seed": scoring_source("seed")}
            k = pc.k if pc.k is not None else sc.k
            sources["k"] = f"config policies[{i}].k" if pc.k is not None else scoring_source("k")
            n_nom = pc.n_nom if pc.n_nom is not None else sc.n_nom
            sources["n_nom"] = f"config policies[{i}].n_nom" if pc.n_nom is not None else scoring_source("n_nom")
            index = pc.index if pc.index is not None else sc.index
            params = pc.index_params if pc.index_params is not None else sc.index_params
            sources["index"] = f"config policies[{i}].index" if pc.index is not None else scoring_source("index")
            r_nom, error = None, None
            if pc.r_nom is not None:
                r_nom, sources["r_nom"] = pc.r_nom, R_NOM_SOURCES[0]
            elif sc.r_nom is not None:
                r_nom, sources["r_nom"] = sc.r_nom, R_NOM_SOURCES[1]
            elif pc.name in config.truth:
                path = config.truth[pc.name]
                try:
                    data = truth(pc.name)
                except RoboartError as exc:
                    data, error = None, str(exc)
                r = None if data is None else truth_nominal_success(data)
                if r is not None:
                    r_nom, sources["r_nom"] = r, f"truth file {path}"
                elif error is None:
                    error = (f"{path}: field 'nominal.success_rate' must be a number in (0, 1) to serve as R_nom"
                             if data is not None else f"{path}: truth file not read")
            else:
                error = f"config field 'scoring.r_nom' is required for policy {pc.name!r}"
            out[pc.name] = PolicySettings(pc.name, sc.score, int(k), None if n_nom is None else int(n_nom), r_nom,
                                          sc.threshold, int(sc.seed), index, dict(params or {}), sources, error)
        return cls(out)

    # --- in the run ---------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {"policies": {name: s.to_json() for name, s in self.policies.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Settings":
        return cls({name: PolicySettings.from_json(s) for name, s in (data.get("policies") or {}).items()})

    def save(self, store: Any) -> None:
        """Write ``RUN/settings.json`` (atomically): what the last scoring of each policy used."""
        store.write_file(FILE, json.dumps(self.to_json(), indent=2, sort_keys=True))

    @classmethod
    def load(cls, store: Any) -> "Settings | None":
        """The settings stored in the run, or None (a run scored before they were stored)."""
        path = store.root / FILE
        if not path.is_file():
            return None
        try:
            return cls.from_json(json.loads(path.read_text()))
        except (ValueError, TypeError, AttributeError) as exc:
            raise ConfigError(f"{path}: not a settings file ({exc})") from None

    @classmethod
    def of_run(cls, store: Any, config: Any = None,
               truth: Callable[[str], Mapping[str, Any] | None] | None = None) -> "Settings | None":
        """The run's settings for a reader (the dashboard, a summary): the stored ones; for a run
        scored before they were stored, the config's, with the k, |S_nom| and R_nom of the
        threshold the run last recorded per policy; None without either."""
        stored = cls.load(store)
        if stored is not None:
            if config is None or all(pc.name in stored for pc in config.policies):
                return stored
            # a policy of the config not scored yet still has its settings
            resolved = cls.resolve(config, truth)
            return cls({**resolved.policies, **stored.policies})
        if config is None:
            return None
        settings = cls.resolve(config, truth)
        for name, s in settings.policies.items():
            rows = store.thresholds(name)
            last = rows[-1] if rows else None
            if not last:
                continue
            said = f"the threshold recorded by {last.get('source') or 'the run'}"
            values = {"k": last.get("k"), "n_nom": last.get("n_nom"), "r_nom": last.get("r_nom")}
            try:
                s = s.override({k: said for k in values}, **values)
            except ConfigError:  # a malformed row: the config's own settings stand
                continue
            if last.get("n_nom") is None and s.n_nom is not None:
                s = dataclasses.replace(s, n_nom=None, sources={**s.sources, "n_nom": said})
            settings = settings.with_policy(s)
        return settings

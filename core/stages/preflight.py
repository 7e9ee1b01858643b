"""What a run can check before any work: ``check_run`` (``roboart run`` calls it before it creates
the run directory). Every error is a ``ConfigError`` naming the config field.

Inputs: a run config, the factors asked for, optionally the factor library, the backends passed in
and the resolved settings. Output: nothing, or the first ``ConfigError``."""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from ..config import ConfigError, RunConfig
from ..critics.base import CRITICS
from ..datasets.sources import open_observations
from ..editors.base import EDITORS
from ..embedders.base import EMBEDDERS
from ..factors import Factor, FactorLibrary
from ..registry import BackendError, BackendParamError, Registry
from ..settings import Settings
from .calls import check_concurrency


def check_run(config: RunConfig, factors: Sequence[str | Factor] | None = None, *,
              library: FactorLibrary | None = None, injected: Sequence[str] = (),
              settings: Settings | None = None) -> None:
    """What can be checked before any work (``roboart run`` calls it before it creates the run
    directory): backend names and parameter names, a ``concurrency`` the backend can use, factor
    names, and ``k`` / ``n_nom`` against |S_nom|. Errors name the config field. ``injected``:
    "editor", "critic" or policy names whose backend object was passed in (not built from the config).
    ``settings``: the run's resolved settings (a pipeline's); default: resolved here, without truth files."""
    backends = [("editor", "name", EDITORS, config.editor.name, config.editor.params),
                ("critic", "name", CRITICS, config.critic.name, config.critic.params)]
    backends += [(f"policies[{i}]", "embedder", EMBEDDERS, p.embedder, p.params)
                 for i, p in enumerate(config.policies)]
    for (where, key, registry, name, params), owner in zip(backends, ["editor", "critic"] +
                                                           [p.name for p in config.policies]):
        if owner not in injected:
            _check_backend(registry, name, params, where, key)
    for where, registry, cfg in (("editor", EDITORS, config.editor), ("critic", CRITICS, config.critic)):
        if where not in injected:  # concurrency a local model cannot use, a pace for no requests
            check_concurrency(where, f"the {where} {cfg.name!r}", registry.get(cfg.name), cfg, config.execution)
    library = library if library is not None else FactorLibrary.load(config.factors.library)
    for name in config.factors.names or []:
        if name not in library.names:
            raise ConfigError(f"config field 'factors.names': unknown factor {name!r}; the library has: "
                              f"{', '.join(library.names)}")
    for f in factors or []:
        if not isinstance(f, Factor):
            library[f]  # unknown factor -> one line naming the library's factors
    _check_sets(config, settings)


def _check_backend(registry: Registry, name: str, params: Mapping[str, Any], where: str, key: str) -> None:
    try:
        registry.check(name, params)
    except BackendParamError as exc:
        raise ConfigError(f"config field '{where}.params.{exc.param}': {exc}") from None
    except BackendError as exc:
        raise ConfigError(f"config field '{where}.{key}': {exc}") from None


def _check_sets(config: RunConfig, settings: Settings | None = None) -> None:
    """Read the three sets' indexes (no image: a path leading outside a set is refused here) and
    compare ``k`` and ``n_nom`` with |S_nom|."""
    obs = config.observations
    for path in dict.fromkeys([obs.val, obs.edit_dir]):
        open_observations(path)  # a LeRobot dataset is imported (once, cached) here
    sc, path = config.scoring, obs.nominal
    n = len(open_observations(path))
    if settings is None:  # k and n_nom only: no truth file read
        settings = Settings.resolve(config, truth=lambda name: None)
    for pc in config.policies:
        st = settings[pc.name]
        k, n_nom = st.k, st.n_nom
        n_field, k_field = (st.source(f).split(" ", 1)[-1] for f in ("n_nom", "k"))  # "config policies[1].k"
        if n_nom is not None and n_nom > n:
            raise ConfigError(f"config field '{n_field}' ({n_nom}) is larger than |S_nom| = {n} "
                              f"observations in {path}")
        used = n if n_nom is None else n_nom
        if sc.score.startswith("knn") and k > used:
            raise ConfigError(f"config field '{k_field}' ({k}) is larger than the {used} nominal observations "
                              f"it averages over (|S_nom| in {path}{'' if n_nom is None else ', n_nom'})")

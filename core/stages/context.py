"""What every stage of a run shares: :class:`RunContext`.

Inputs: the run's configuration, its store, and the options a front end opened the run with
(quiet, worker processes, injected backends, allow_config_change). Outputs: the run's backends,
built on first use (heavy imports stay lazy), their identities in cache keys (``editor_config``,
``critic_config``, ``policy_key``), the executor of their calls (``calls``: core/stages/calls.py),
the run's settings (k, |S_nom|, R_nom per policy: core/settings.py) and the ``stats`` counter that
every stage adds to. Nothing here edits, embeds or scores: the stages do (core/stages/*.py), each
with this context and the stages whose outputs it consumes.
"""
from __future__ import annotations

from collections import Counter
from typing import Any, Mapping

from ..cachekeys import canonical_json
from ..config import RunConfig
from ..critics.base import CRITICS, Critic
from ..editors.base import EDITORS, Editor
from ..embedders.base import EMBEDDERS, PolicyEmbedder
from ..runstore import RunStore
from ..settings import Settings, read_truth
from . import PipelineError
from .calls import BackendSpec, Calls, backend_params


class RunContext:
    """The configuration, store, backends, settings, executor and stats of one run."""

    def __init__(self, config: RunConfig, store: RunStore, *, quiet: bool = False,
                 editor: Editor | None = None, critic: Critic | None = None,
                 embedders: Mapping[str, PolicyEmbedder] | None = None,
                 workers: int | None = None, allow_config_change: bool = False) -> None:
        self.config, self.store, self.quiet = config, store, quiet
        # run a config whose edit set, editor, critic or edit seed differ from the stored run's
        # (its earlier factors then no longer apply); refused by default
        self.allow_config_change = bool(allow_config_change)
        self.stats: Counter[str] = Counter()
        # worker processes that edit and judge (core/stages/calls.py: worker_count); None: one per core
        self.calls = Calls(config.execution, workers)
        self._editor, self._critic = editor, critic
        self._embedders: dict[str, PolicyEmbedder] = dict(embedders or {})
        # role ("editor", "critic", "policy P") -> (the backend built from the config, how a worker builds it)
        self._specs: dict[str, tuple[Any, BackendSpec]] = {}
        self._editor_cfg: dict[str, Any] | None = None
        self._critic_cfg: dict[str, Any] | None = None
        self._policy_keys: dict[str, dict[str, Any]] = {}
        self._settings: Settings | None = None

    # --- backends (created on first use: heavy imports stay lazy) ---------------------------
    @property
    def editor(self) -> Editor:
        if self._editor is None:
            self._editor = self._build("editor", EDITORS, self.config.editor.name,
                                       backend_params(EDITORS.get(self.config.editor.name), self.config.editor))
        return self._editor

    @property
    def critic(self) -> Critic:
        if self._critic is None:
            self._critic = self._build("critic", CRITICS, self.config.critic.name,
                                       backend_params(CRITICS.get(self.config.critic.name), self.config.critic))
        return self._critic

    def embedder(self, policy: str) -> PolicyEmbedder:
        if policy not in self._embedders:
            pc = self.config.policy(policy)
            emb = self._build(f"policy {policy}", EMBEDDERS, pc.embedder, dict(pc.params))
            self._embedders[policy] = emb
            keyed = self._policy_keys.get(policy)
            if keyed is not None and canonical_json(keyed["config"]) != canonical_json(emb.config()):
                raise PipelineError(f"embedder {pc.embedder!r} of policy {policy!r}: static_config() differs from "
                                    f"config() of the built embedder (a bug in that backend)")
        return self._embedders[policy]

    def present_backends(self) -> list[str]:
        """"editor", "critic" and the policies whose backend is here already (passed in, or built):
        ``check_run`` does not check those against the registry."""
        return [n for n, b in (("editor", self._editor), ("critic", self._critic)) if b is not None] + list(self._embedders)

    def _build(self, role: str, registry: Any, name: str, params: dict[str, Any]) -> Any:
        backend = registry.create(name, **params)
        self._specs[role] = (backend, BackendSpec(registry.get(name), params))
        return backend

    def backend_spec(self, role: str, backend: Any) -> BackendSpec | None:
        """How a Ray worker builds ``backend`` if the run built it from the config; None for a
        backend object passed in (it is sent as it is)."""
        built = self._specs.get(role)
        return built[1] if built is not None and built[0] is backend else None

    def editor_config(self) -> dict[str, Any]:
        """The editor's ``config()``, taken once per run (it enters every edit's cache key)."""
        if self._editor_cfg is None:
            self._editor_cfg = self.editor.config()
        return self._editor_cfg

    def critic_config(self) -> dict[str, Any]:
        if self._critic_cfg is None:
            self._critic_cfg = self.critic.config()
        return self._critic_cfg

    def policy_key(self, policy: str) -> dict[str, Any]:
        """The policy's identity in cache keys; taken once, before anything is embedded (an
        embedder that learns ``dim`` from its first batch must not change its key mid-run)."""
        if policy not in self._policy_keys:
            pc = self.config.policy(policy)
            cfg = None
            if policy not in self._embedders:  # known without building it: a cached run loads no model
                try:
                    cfg = EMBEDDERS.get(pc.embedder).static_config(**dict(pc.params))
                except (TypeError, AttributeError):  # parameters it does not take: building says why
                    cfg = None
            if cfg is None:
                cfg = self.embedder(policy).config()
            self._policy_keys[policy] = {"name": pc.name, "embedder": pc.embedder, "params": pc.params,
                                         "config": cfg}
        return self._policy_keys[policy]

    # --- settings ---------------------------------------------------------------------------
    @property
    def settings(self) -> Settings:
        """k, |S_nom|, R_nom, index and threshold per policy (core/settings.py), resolved once from the
        config and the truth files; every scoring of this run reads them from here."""
        if self._settings is None:
            self._settings = Settings.resolve(self.config, truth=self.truth)
        return self._settings

    @settings.setter
    def settings(self, settings: Settings) -> None:
        """A front end's own values (e.g. the sample's R_nom before its truth files exist), with their sources."""
        self._settings = settings

    def truth(self, policy: str) -> dict[str, Any] | None:
        """The policy's truth file (its measured success per factor), None when the config names none."""
        path = self.config.truth.get(policy)
        return None if path is None else read_truth(path)

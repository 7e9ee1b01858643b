"""A run store read for the dashboard: its configuration, R_nom, truth files and policy arrays.

- :func:`read_config` — the stored configuration through :class:`~roboart.core.config.RunConfig`
  (never the raw dict), or why it is not usable.
- :func:`read_settings` — the run's stored :class:`~roboart.core.settings.Settings` (k, |S_nom|,
  R_nom, index, threshold per policy, each with where it came from), which the pipeline resolved
  once; nothing here resolves or defaults them.
- :func:`resolve_r_nom` — R_nom and where it came from: the value last set with the dashboard's
  slider, else the run's settings, else unknown, with the reason; never an invented default.
- :func:`load_policy` — one policy's :class:`~roboart.dashboard.policydata.PolicyData`.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from roboart.core.errors import RoboartError

from .policydata import NOMINAL, FactorData, PolicyData


def read_config(store: Any) -> tuple[Any, str | None]:
    """(RunConfig, None), or (None, why the run has no usable configuration)."""
    from roboart.core.config import RunConfig

    raw = store.config
    if not raw:
        return None, "the run has no configuration yet"
    try:
        cfg = RunConfig.from_json(raw)
    except (RoboartError, ValueError, TypeError) as exc:
        return None, f"the run's configuration is not usable ({exc})"
    # a relative truth path (a hand-written store) is relative to the run directory
    truth = {p: path if path.is_absolute() else store.root / path for p, path in cfg.truth.items()}
    return dataclasses.replace(cfg, truth=truth), None


def read_settings(store: Any, config: Any) -> Any:
    """The run's :class:`~roboart.core.settings.Settings` (k, |S_nom|, R_nom, index, threshold per
    policy, with where each came from): the ones the pipeline stored when it scored
    (``RUN/settings.json``), else those :meth:`Settings.of_run` derives for an older run; None
    without either. The dashboard resolves nothing itself."""
    from roboart.core.settings import Settings

    try:
        return Settings.of_run(store, config)
    except RoboartError:
        return None


def resolve_r_nom(store: Any, policy: str, config: Any, config_error: str | None = None,
                  settings: Any = None) -> tuple[float | None, str]:
    """(R_nom, where it came from), or (None, why it is unknown): the value the user last set with
    the dashboard's slider (recorded as a threshold of source "dashboard"), else the run's settings."""
    rows = store.thresholds(policy)
    last = rows[-1] if rows else None
    if last is not None and last.get("source") == "dashboard" and last.get("r_nom") is not None \
            and 0 < float(last["r_nom"]) < 1:
        r_nom = float(last["r_nom"])
        pred = store.latest_predictions(policy) or {}
        if pred.get("r_nom") == r_nom and pred.get("r_nom_source"):
            return r_nom, str(pred["r_nom_source"])
        return r_nom, "the threshold recorded by dashboard"
    settings = read_settings(store, config) if settings is None else settings
    if settings is None or policy not in settings:
        return None, config_error or "the run has no usable configuration"
    st = settings[policy]
    if st.r_nom is None:
        return None, st.r_nom_error or "no R_nom"
    return st.r_nom, st.source("r_nom")


def load_truth(store: Any, policy: str, config: Any) -> dict[str, Any] | None:
    """The policy's truth.json as the configuration names it (``truth.<policy>``), if readable and valid."""
    return load_truth_checked(store, policy, config)[0]


def load_truth_checked(store: Any, policy: str, config: Any) -> tuple[dict[str, Any] | None, str | None]:
    """(the truth file, None), (None, None) without one, or (None, one line saying why it is not used):
    the predictions are then still shown, without metrics, and the page says why."""
    from roboart.core.settings import read_truth

    if config is None or policy not in config.truth:
        return None, None
    try:
        truth = read_truth(config.truth[policy])
    except RoboartError as exc:  # missing or malformed
        return None, f"truth file not used: {exc}"
    problem = truth_problem(truth)
    if problem is not None:
        return None, f"truth file {config.truth[policy]} not used: {problem}"
    return truth, None


def truth_problem(truth: Any) -> str | None:
    """What makes a truth document unusable (None: usable): every factor an object whose
    ``success_rate`` is a number in [0, 1] (or null) and whose ``trials`` is a count (or absent)."""
    import math

    if not isinstance(truth, dict) or not isinstance(truth.get("factors"), dict):
        return "field 'factors' must map factor names to {success_rate, trials}"
    entries = list(truth["factors"].items())
    if isinstance(truth.get("nominal"), dict):
        entries.append(("nominal", truth["nominal"]))
    for name, entry in entries:
        shown = repr(name) if len(str(name)) <= 60 else repr(str(name)[:60]) + "…"
        if not isinstance(entry, dict):
            return f"factor {shown} must be an object with success_rate and trials"
        rate = entry.get("success_rate")
        if rate is not None and (isinstance(rate, bool) or not isinstance(rate, (int, float))
                                 or not math.isfinite(rate) or not 0.0 <= rate <= 1.0):
            return f"factor {shown}: success_rate must be a number in [0, 1], got {str(repr(rate))[:40]}"
        trials = entry.get("trials")
        if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 0):
            return f"factor {shown}: trials must be a non-negative whole number, got {str(repr(trials))[:40]}"
    return None


def load_policy(store: Any, policy: str, config: Any = None, config_error: str | None = None,
                settings: Any = None) -> PolicyData | None:
    """One policy's arrays from the run store; None when neither its nominal embeddings nor its S_val
    scores are there yet. Scores without embeddings (the sample's snapshot, before the fill embeds
    S_nom) give predictions without a map or neighbours."""
    val = store.scores(policy, "val")
    try:
        nom_ids, nom_emb = store.embeddings(policy, NOMINAL)
    except Exception:
        if val is None:
            return None
        nom_ids, nom_emb = [], np.zeros((0, 0), np.float32)
    val_ids, val_scores = (val if val is not None else ([], np.zeros(0)))
    pred = store.latest_predictions(policy) or {}
    settings = read_settings(store, config) if settings is None else settings
    st = settings.policies.get(policy) if settings is not None else None
    rows = store.thresholds(policy)
    if st is not None and rows and rows[-1].get("source") == "dashboard":  # the user's last choice of rule
        # (a store written before the key was "threshold" said "method")
        rule = rows[-1].get("threshold") or rows[-1].get("method")
        st = st.override({"threshold": "the threshold recorded by dashboard"}, threshold=rule)
    r_nom, r_source = resolve_r_nom(store, policy, config, config_error, settings)
    n_edit = len(store.observation_ids("edit"))
    if config is not None and n_edit:  # a run edits n_per_factor of the edit set per factor
        n_edit = min(n_edit, int(config.edit.n_per_factor))
    factors: dict[str, FactorData] = {}
    for f in store.factors():
        sc = store.scores(policy, f.name)
        pf = (pred.get("factors") or {}).get(f.name, {})
        if sc is None:
            if pf and pf.get("n_kept") == 0:  # every edit discarded: still shown, as empty
                factors[f.name] = FactorData(f.name, [], np.zeros(0), None, int(pf.get("n_discarded") or 0))
            continue
        ids, scores = sc
        emb = None
        try:
            e_ids, e = store.embeddings(policy, f.name)
            pos = {o: i for i, o in enumerate(e_ids)}
            if all(o in pos for o in ids):
                emb = np.asarray(e)[[pos[o] for o in ids]]
        except Exception:
            emb = None
        n_disc = pf.get("n_discarded")
        if n_disc is None or pf.get("n_kept") != len(ids):
            n_disc = max(n_edit - len(ids), 0)
        factors[f.name] = FactorData(f.name, list(ids), scores, emb, int(n_disc))
    n_set = len(nom_ids) or pred.get("n_nominal_set")
    truth, truth_error = load_truth_checked(store, policy, config)
    if st is None:  # no configuration and no stored settings: the scores alone, unlabelled
        return PolicyData(policy, list(nom_ids), nom_emb, val_scores, factors, k=None, r_nom=r_nom,
                          r_nom_source=r_source, n_nominal_set=None if n_set is None else int(n_set),
                          truth_error=truth_error, val_ids=list(val_ids))
    return PolicyData(policy, list(nom_ids), nom_emb, val_scores, factors, k=st.k, r_nom=r_nom, r_nom_source=r_source,
                      n_nominal_set=None if n_set is None else int(n_set),
                      truth=truth, truth_error=truth_error, val_ids=list(val_ids),
                      n_nom=st.n_nom, seed=st.seed, score_name=st.score, threshold=st.threshold, settings=st)

"""Step 1: the true success rates (the paper's hardware trials) measured by rollouts in the cell.

Nominal and every factor, the same seeds under each condition (a matched-seed control), Wilson 95%
intervals. A policy's ``truth.json`` (``sample_data/policies/<name>/truth.json``) is reused when it
covers nominal and every factor of the experiment with at least ``truth.episodes`` trials each;
otherwise each condition is rolled out and its result cached under ``WORK/rollouts/<policy>/``,
so an interrupted step resumes at the condition it stopped in.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from .config import ExperimentConfig, ExperimentError, PolicySpec
from .results import file_digest, load_step, policy_digest, read_json, save_step

log = logging.getLogger("roboart.experiment")

FIELDS = ("success_rate", "trials", "successes", "ci_low", "ci_high", "seeds")


def _entry(res: dict[str, Any]) -> dict[str, Any]:
    return {"success_rate": float(res["success_rate"]), "trials": int(res["episodes"]),
            "successes": int(res["successes"]), "ci_low": float(res["ci_low"]), "ci_high": float(res["ci_high"]),
            "seeds": [int(s) for s in res["seeds"]]}


def truth_file_for(spec: PolicySpec) -> Path | None:
    if spec.truth is not None:
        if not spec.truth.is_file():
            raise ExperimentError(f"{spec.truth}: truth file of policy {spec.name!r} not found")
        return spec.truth
    p = spec.path / "truth.json"
    return p if p.is_file() else None


def reusable(truth: dict[str, Any], factors: tuple[str, ...], episodes: int) -> str | None:
    """None when ``truth`` covers nominal and every factor with >= episodes trials, else why not."""
    table = dict(truth.get("factors") or {})
    if isinstance(truth.get("nominal"), dict):
        table.setdefault("nominal", truth["nominal"])
    for name in ("nominal", *factors):
        e = table.get(name)
        if not isinstance(e, dict):
            return f"no entry for {name!r}"
        if int(e.get("trials", 0) or 0) < episodes:
            return f"{name!r} has {e.get('trials')} trials < {episodes}"
        if not isinstance(e.get("success_rate"), (int, float)):
            return f"{name!r} has no success_rate"
    return None


def normalise(truth: dict[str, Any], factors: tuple[str, ...]) -> dict[str, Any]:
    """The experiment's truth shape: ``{"nominal": entry, "factors": {NAME: entry}}``."""
    table = dict(truth.get("factors") or {})
    nominal = truth.get("nominal") if isinstance(truth.get("nominal"), dict) else table.get("nominal")
    out = {"nominal": {k: nominal.get(k) for k in FIELDS if k in nominal}, "factors": {}}
    for f in factors:
        out["factors"][f] = {k: table[f].get(k) for k in FIELDS if k in table[f]}
    return out


def rollout_condition(cfg: ExperimentConfig, policy: str | Path, factor: str, seed: int, episodes: int,
                      cache: Path, label: str) -> dict[str, Any]:
    """One condition's rollout result, cached in ``cache`` (keyed by policy weights, seeds, cell)."""
    return cached_rollout(policy, factor, seed, episodes, cache, label, cfg.cell_config(), cfg.workers, cfg.quiet)


def cached_rollout(policy: str | Path, factor: str, seed: int, episodes: int, cache: Path, label: str,
                   config: Any, workers: int, quiet: bool, factors_file: str | Path | None = None) -> dict[str, Any]:
    """``roboart sim rollout`` of ``policy`` under ``factor`` (realised by ``factors_file``, default
    the cell's own), cached in ``cache`` keyed by the policy's weights, the seeds and the cell."""
    from roboart.sim.rollout import rollout

    inputs = {"policy": policy_digest(policy) if policy != "scripted" else "scripted", "factor": factor,
              "seed": seed, "episodes": episodes, "cell": config.to_json()}
    if factors_file is not None:
        inputs["factors_file"] = file_digest(factors_file)
    hit = load_step(cache, inputs)
    if hit is not None:
        return hit
    res = rollout(str(policy), factor, episodes, seed=seed, workers=workers, config=config,
                  factors_file=None if factors_file is None else str(factors_file), quiet=quiet)
    log.info("%s %s: %d/%d", label, factor, res["successes"], res["episodes"])
    return save_step(cache, inputs, res)


def measure_truth(cfg: ExperimentConfig, spec: PolicySpec) -> dict[str, Any]:
    """Truth for one policy: reused from its truth.json, or measured condition by condition."""
    tf = truth_file_for(spec)
    if cfg.truth.reuse and tf is not None:
        data = read_json(tf)
        why = reusable(data, cfg.factors, cfg.truth.episodes)
        if why is None:
            out = normalise(data, cfg.factors)
            out.update(policy=spec.name, source=f"reused {tf}")
            return out
        log.warning("policy %s: not reusing %s (%s); measuring in the cell", spec.name, tf, why)
    out: dict[str, Any] = {"policy": spec.name, "source": "rollouts", "nominal": None, "factors": {}}
    for factor in ("nominal", *cfg.factors):
        res = rollout_condition(cfg, spec.path, factor, cfg.truth.seed, cfg.truth.episodes,
                                cfg.work / "rollouts" / spec.name / f"{factor}.json", spec.name)
        if factor == "nominal":
            out["nominal"] = _entry(res)
        else:
            out["factors"][factor] = _entry(res)
    return out


def truth_step(cfg: ExperimentConfig, spec: PolicySpec) -> dict[str, Any]:
    tf = truth_file_for(spec)
    inputs = {"step": "truth", "policy": policy_digest(spec.path), "factors": list(cfg.factors),
              "truth": {"episodes": cfg.truth.episodes, "seed": cfg.truth.seed, "reuse": cfg.truth.reuse},
              "truth_file": None if tf is None or not cfg.truth.reuse else str(tf),
              "cell": cfg.cell_config().to_json()}
    path = cfg.out / "truth" / f"{spec.name}.json"
    hit = load_step(path, inputs)
    if hit is not None:
        return hit
    return save_step(path, inputs, measure_truth(cfg, spec))


def r_nom_of(truth: dict[str, Any], spec: PolicySpec) -> tuple[float, str]:
    """R_nom for the conformal threshold: the override, else the measured nominal success rate,
    clipped into [1 / (n + 1), n / (n + 1)] (eq. 4 needs R_nom strictly inside (0, 1))."""
    if spec.r_nom is not None:
        return float(spec.r_nom), "override"
    nom = truth["nominal"]
    r, n = float(nom["success_rate"]), int(nom.get("trials") or 1)
    lo, hi = 1.0 / (n + 1), n / (n + 1.0)
    if r < lo or r > hi:
        return min(max(r, lo), hi), f"measured {r:.3f} over {n} trials, clipped into (0, 1)"
    return r, f"measured over {n} trials"


def evaluation_truth(truth: dict[str, Any]) -> dict[str, Any]:
    """The core ``evaluate`` shape: ``{"factors": {NAME: {"success_rate", "trials"}}}`` (nominal excluded)."""
    return {"factors": {f: {"success_rate": e["success_rate"], "trials": e.get("trials")}
                        for f, e in truth["factors"].items()}}

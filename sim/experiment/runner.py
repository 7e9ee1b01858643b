"""Resumable orchestration of the experiment: truth -> predict -> real -> ablation -> targeted -> report.

Every step writes its result JSON into OUT together with the hash of its inputs, and is skipped
when that file exists and its inputs are unchanged (``results.load_step``); long steps also cache
their parts under WORK (rollouts per condition, the pipeline's run store, rendered frames,
demonstrations, the fine-tuning checkpoint), so a killed run resumes where it stopped. A step not
selected with ``steps`` uses the result stored by an earlier run, if any.

    OUT/experiment.json        the exact command and configuration
    OUT/truth/<policy>.json    step 1        OUT/real/<policy>.json      step 4
    OUT/predictions.json       steps 2-3     OUT/ablation/<policy>.json  step 5
    OUT/targeted.json          step 6        OUT/summary.json, report.md, figures/*.png  step 7
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable

from .config import ExperimentConfig, ExperimentError
from .results import read_json, write_json

log = logging.getLogger("roboart.experiment")


def _check_inputs(cfg: ExperimentConfig) -> None:
    for spec in cfg.policies:
        if not (spec.path / "config.json").is_file():
            raise ExperimentError(f"{spec.path}: policy {spec.name!r} has no checkpoint there (config.json is "
                                  f"missing); pass --policy {spec.name}=CKPT_DIR")
    for name, p in (("nominal", cfg.nominal), ("val", cfg.val)):
        if not (p / "manifest.json").is_file():
            raise ExperimentError(f"{p}: the {name} observation set is missing (manifest.json); pass --{name} DIR")


class _Steps:
    """Runs or loads each step, recording what happened (ran / cached / stored / missing) and time."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.cfg = cfg
        self.status: dict[str, str] = {}
        self.seconds: dict[str, float] = {}

    def do(self, step: str, label: str, path: Path, fn: Callable[[], Any]) -> Any:
        if step not in self.cfg.steps:
            if path.is_file():
                self.status[label] = "stored"
                return read_json(path)["result"]
            self.status[label] = "missing"
            return None
        before = path.stat().st_mtime_ns if path.is_file() else None
        t0 = time.time()
        out = fn()
        self.seconds[label] = round(time.time() - t0, 1)
        after = path.stat().st_mtime_ns if path.is_file() else None
        self.status[label] = "cached" if before is not None and before == after else "ran"
        log.warning("experiment: %s %s (%.1f s)", label, self.status[label], self.seconds[label])
        return out


def _need(value: Any, what: str, step: str) -> Any:
    if value is None:
        raise ExperimentError(f"{what} is needed but not stored yet: add '{step}' to --steps")
    return value


def run_experiment(cfg: ExperimentConfig, command: str) -> dict[str, Any]:
    """Run the selected steps into ``cfg.out``; returns summary.json's content (or the results)."""
    from .ablation import ablation_step
    from .predictions import predict_step, stored_embeddings
    from .real_frames import real_embeddings, real_step
    from .targeted import targeted_step
    from .truth import truth_step

    _check_inputs(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    cfg.work.mkdir(parents=True, exist_ok=True)
    write_json(cfg.out / "experiment.json", {"command": command, "config": cfg.to_json()})
    (cfg.out / "COMMAND.txt").write_text(command + "\n")
    steps = _Steps(cfg)
    results: dict[str, Any] = {"truth": {}, "real": {}, "ablation": {}}

    for spec in cfg.policies:
        t = steps.do("truth", f"truth:{spec.name}", cfg.out / "truth" / f"{spec.name}.json",
                     lambda spec=spec: truth_step(cfg, spec))
        if t is not None:
            results["truth"][spec.name] = t
    truths = results["truth"]

    def need_truth() -> dict[str, Any]:
        for spec in cfg.policies:
            _need(truths.get(spec.name), f"the truth of policy {spec.name!r}", "truth")
        return truths

    results["predict"] = steps.do("predict", "predict", cfg.out / "predictions.json",
                                  lambda: predict_step(cfg, need_truth()))

    embeddings: dict[str, dict] = {}

    def emb(name: str) -> dict:
        if name not in embeddings:
            embeddings[name] = stored_embeddings(cfg, name)
            if "nominal" not in embeddings[name] or "val" not in embeddings[name]:
                raise ExperimentError(f"{cfg.work / 'store'}: no stored embeddings of policy {name!r}: add 'predict' "
                                      f"to --steps")
        return embeddings[name]

    def pred_of(name: str) -> dict[str, Any]:
        return _need((results["predict"] or {}).get("policies", {}).get(name), f"the predictions of {name!r}",
                     "predict")

    for spec in cfg.policies:
        r = steps.do("real", f"real:{spec.name}", cfg.out / "real" / f"{spec.name}.json",
                     lambda spec=spec: real_step(cfg, spec, need_truth()[spec.name], pred_of(spec.name),
                                                 emb(spec.name)))
        if r is not None:
            results["real"][spec.name] = r
    for spec in cfg.policies:
        a = steps.do("ablation", f"ablation:{spec.name}", cfg.out / "ablation" / f"{spec.name}.json",
                     lambda spec=spec: ablation_step(cfg, spec, need_truth()[spec.name], pred_of(spec.name),
                                                     emb(spec.name), real_embeddings(cfg, spec.name)))
        if a is not None:
            results["ablation"][spec.name] = a
    tspec = next((s for s in cfg.policies if s.name == cfg.targeted.policy), None)
    if tspec is not None or "targeted" in cfg.steps:
        spec = cfg.policy(cfg.targeted.policy)
        results["targeted"] = steps.do("targeted", "targeted", cfg.out / "targeted.json",
                                       lambda: targeted_step(cfg, spec, need_truth()[spec.name], pred_of(spec.name)))
    results["steps"] = dict(steps.status)
    results["seconds"] = dict(steps.seconds)
    if "report" not in cfg.steps:
        return results
    from .report import build_summary, render

    t0 = time.time()
    summary = build_summary(command, cfg.to_json(), results)
    summary["seconds"] = results["seconds"]
    render(cfg.out, summary, results)
    summary["seconds"]["report"] = round(time.time() - t0, 1)
    write_json(cfg.out / "summary.json", summary)
    return summary

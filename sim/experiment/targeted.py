"""Step 6 (section 5.2): targeted data collection under the factors predicted worst, co-fine-tuning.

1. The ``n_factors`` factors the step-2 predictions rank most adverse for the policy (pi_hyb).
2. ``demos`` scripted demonstrations under each (``roboart sim collect``; seeds disjoint from
   training and truth), linked into one dataset.
3. Co-fine-tuning from the checkpoint: each batch ``1 - mix`` = 80% original training data and
   ``mix`` = 20% new data, a reduced learning rate with linear warm-up (``roboart train --init
   --data --data2 --mix``). The original data is the checkpoint's training directory when it still
   exists, else ``original_episodes`` (default: all) nominal demonstrations re-collected with the training seeds
   recorded in the checkpoint (collection is deterministic per seed).
4. Re-measured under nominal and every factor with the truth seeds; improvement factor =
   fine-tuned / original success rate (None where the original is 0).

Every stage resumes: collection skips finished episodes, training resumes from its checkpoint,
each re-measured condition is cached.
"""
from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from typing import Any

from .config import ExperimentConfig, ExperimentError, PolicySpec, TargetedConfig
from .results import load_step, policy_digest, read_json, save_step, write_json
from .truth import rollout_condition

log = logging.getLogger("roboart.experiment")


def collect_demos(out: Path, n: int, factor: str, seed_offset: int, workers: int, resolution: int,
                  quiet: bool, factors_file: str | None = None) -> Path:
    """``n`` scripted demonstrations under ``factor`` (seeds ``seed_offset`` ..), resumed when present."""
    from roboart.sim.collect import collect
    from roboart.sim.config import CellConfig

    # demonstrations always use the cell's full episode caps (the demonstrator needs them)
    collect(out, n, factor=factor, workers=workers, seed_offset=seed_offset,
            config=CellConfig(resolution=resolution), factors_file=factors_file, quiet=quiet)
    return out


def link_dataset(sources: list[Path], out: Path) -> Path:
    """One collect-style directory whose episodes/ links every episode of ``sources``."""
    ep = out / "episodes"
    if ep.exists():
        shutil.rmtree(ep)
    ep.mkdir(parents=True)
    for src in sources:
        for f in sorted((src / "episodes").glob("ep_*.npz")):
            dst = ep / f.name
            if dst.exists():
                raise ExperimentError(f"{f}: seed collides with another targeted dataset ({dst})")
            try:
                os.symlink(f.resolve(), dst)
            except OSError:
                shutil.copy2(f, dst)
    return out


def original_data_for(ckpt: Path, given: Path | None, episodes: int | None, recollect_to: Path, workers: int,
                      resolution: int, quiet: bool) -> tuple[Path, str]:
    """The checkpoint's original training demonstrations and where they came from: ``given``, the
    training directory its metadata names when it still exists, else re-collected into ``recollect_to``
    with the training seeds it records (collection is deterministic per seed)."""
    from roboart.sim.policies import read_meta

    if given is not None:
        if not (given / "episodes").is_dir():
            raise ExperimentError(f"{given}: field 'targeted.original_data' must be a "
                                  f"`roboart sim collect` directory (episodes/ is missing)")
        return given, "given"
    train = read_meta(ckpt).get("train") or {}
    data = train.get("data")
    if data and (Path(data) / "episodes").is_dir() and any((Path(data) / "episodes").glob("ep_*.npz")):
        return Path(data), f"the checkpoint's training data {data}"
    seeds = train.get("train_seeds") or [0, 399]
    lo, hi = int(seeds[0]), int(seeds[-1])
    n = episodes or (hi - lo + 1)
    collect_demos(recollect_to, n, "nominal", lo, workers, resolution, quiet)
    return recollect_to, f"re-collected: {n} nominal demonstrations, training seeds {lo}..{lo + n - 1}"


def cofinetune(t: TargetedConfig, init: Path, orig: Path, new_data: Path, ck: Path, key: dict[str, Any],
               quiet: bool) -> dict[str, Any]:
    """Co-fine-tune ``init`` into ``ck``: each batch ``1 - t.mix`` from ``orig``, ``t.mix`` from
    ``new_data``, at ``t.lr`` after ``t.warmup`` steps (resumes; restarts when ``key`` changed).
    Returns the recipe with its first and last loss."""
    from roboart.sim.policies import read_meta
    from roboart.sim.train import TrainConfig, train

    stamp = ck.with_name(ck.name + ".key.json")
    if ck.exists() and (not stamp.is_file() or read_json(stamp) != key):
        shutil.rmtree(ck)  # a fine-tune from other inputs: start again
    write_json(stamp, key)
    arch = read_meta(init)["config"]["arch"]
    tc = TrainConfig(arch=arch, data=str(orig), data2=str(new_data), mix=t.mix, init=str(init), out=str(ck),
                     steps=t.steps, batch_size=t.batch_size, lr=t.lr, warmup=t.warmup, schedule=t.schedule,
                     min_lr=min(t.min_lr, t.lr), seed=0, resume=True,
                     checkpoint_every=max(1, min(250, t.steps)), snapshot_every=10 ** 9,
                     log_every=max(1, min(25, t.steps)), threads=t.threads, quiet=quiet)
    train(tc)
    losses = [read_json_line(x) for x in (ck / "loss_log.jsonl").read_text().splitlines() if x.strip()]
    return {"steps": t.steps, "lr": t.lr, "warmup": t.warmup, "schedule": t.schedule,
            "min_lr": t.min_lr if t.schedule == "cosine" else None, "mix": t.mix, "batch_size": t.batch_size,
            "first_loss": losses[0]["loss"] if losses else None,
            "last_loss": losses[-1]["loss"] if losses else None, "checkpoint": str(ck)}


def condition_row(kind: str, entry: dict[str, Any], res: dict[str, Any]) -> dict[str, Any]:
    """One re-measured condition: ``entry`` before (a truth entry or rollout), ``res`` after."""
    before, after = float(entry["success_rate"]), float(res["success_rate"])
    return {"kind": kind, "before": before, "after": after, "trials": int(res["episodes"]),
            "before_trials": int(entry.get("trials") or entry.get("episodes") or 0),
            "after_ci_low": res["ci_low"], "after_ci_high": res["ci_high"],
            "before_ci_low": entry.get("ci_low"), "before_ci_high": entry.get("ci_high"),
            "improvement_factor": (after / before) if before > 0 else None, "delta": after - before}


def by_kind(conditions: dict[str, dict[str, Any]], kinds: list[str]) -> dict[str, Any]:
    """Mean before and after per kind of condition, and their ratio (None where before is 0)."""
    out: dict[str, Any] = {}
    for kind in kinds:
        rows = [r for r in conditions.values() if r["kind"] == kind]
        if rows:
            b = sum(r["before"] for r in rows) / len(rows)
            a = sum(r["after"] for r in rows) / len(rows)
            out[kind] = {"n_conditions": len(rows), "mean_before": b, "mean_after": a,
                         "improvement_factor": (a / b) if b > 0 else None}
    return out


def targeted_step(cfg: ExperimentConfig, spec: PolicySpec, truth: dict[str, Any],
                  pred: dict[str, Any]) -> dict[str, Any]:
    t = cfg.targeted
    worst = [f for f in (pred.get("ranking") or []) if f in cfg.factors][:t.n_factors]
    if not worst:
        raise ExperimentError(f"policy {spec.name!r}: the predictions rank no factor (every edit discarded?)")
    tj = cfg.to_json()["targeted"]
    inputs = {"step": "targeted", "policy": policy_digest(spec.path), "worst": worst, "targeted": tj,
              "factors": list(cfg.factors), "truth_seed": cfg.truth.seed, "episodes": cfg.truth.episodes,
              "cell": cfg.cell_config().to_json(), "resolution": cfg.resolution}
    path = cfg.out / "targeted.json"
    hit = load_step(path, inputs)
    if hit is not None:
        return hit

    root = cfg.work / "targeted"
    sources = [collect_demos(root / "demos" / f, t.demos, f, t.seed + i * max(t.demos, 1000), cfg.workers,
                             cfg.resolution, cfg.quiet) for i, f in enumerate(worst)]
    demo_stats = {f: read_json(s / "collect.json") for f, s in zip(worst, sources)}
    new_data = link_dataset(sources, root / "demos" / "combined")
    orig, orig_src = original_data_for(spec.path, t.original_data, t.original_episodes, root / "original",
                                       cfg.workers, cfg.resolution, cfg.quiet)
    ck = root / "finetuned"
    finetune = cofinetune(t, spec.path, orig, new_data, ck, {**inputs, "original": str(orig)}, cfg.quiet)

    conditions: dict[str, Any] = {}
    for c in measured_conditions(cfg, worst):
        entry = truth["nominal"] if c == "nominal" else truth["factors"][c]
        seed, n = seed_range(entry, cfg.truth.seed, cfg.truth.episodes)
        if t.episodes is not None:  # a cheaper matched pair: both policies on the first N truth seeds
            n = min(n, t.episodes)
            entry = rollout_condition(cfg, spec.path, c, seed, n, root / "rollouts_original" / f"{c}.json", spec.name)
        res = rollout_condition(cfg, ck, c, seed, n, root / "rollouts" / f"{c}.json", f"{spec.name}-ft")
        conditions[c] = condition_row("nominal" if c == "nominal" else ("targeted" if c in worst else "other"),
                                      entry, res)
    out = {"policy": spec.name, "worst_predicted": worst, "by_kind": by_kind(conditions, ["nominal", "targeted", "other"]),
           "before_source": "truth (step 1)" if t.episodes is None else
           f"the original policy re-run on the first {t.episodes} truth seeds", "demos": demo_stats, "original_data": orig_src,
           "finetune": finetune, "conditions": conditions}
    return save_step(path, inputs, out)


def measured_conditions(cfg: ExperimentConfig, worst: list[str]) -> list[str]:
    if cfg.targeted.measure == "all":
        return ["nominal", *cfg.factors]
    if cfg.targeted.measure == "targeted":
        return ["nominal", *[f for f in cfg.factors if f in worst]]
    from roboart.core.factors import FactorLibrary

    lib = FactorLibrary.load(None)
    keep = [f for f in cfg.factors if f in worst or (f in lib.names and lib[f].kind in ("lighting", "background"))]
    return ["nominal", *keep]


def read_json_line(line: str) -> dict[str, Any]:
    import json

    return json.loads(line)


def seed_range(entry: dict[str, Any], default_seed: int, default_n: int) -> tuple[int, int]:
    """The episodes' seeds of a truth entry or rollout as (first, count) when contiguous (rollout
    seeds are a range), else the defaults."""
    seeds = [int(s) for s in (entry.get("seeds") or [])]
    if seeds and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return seeds[0], len(seeds)
    return default_seed, int(entry.get("trials") or entry.get("episodes") or default_n)

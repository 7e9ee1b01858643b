"""Targeted data from a search (sim/experiment/search_targeted.py) end to end in the cell: real
demonstrations under a searched program, a tiny co-fine-tune, re-measured rollouts; resumed from
its caches; and the search check's summary (sim/experiment/search_check.py)."""
from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from roboart.sim.experiment import search_check, search_targeted  # noqa: E402
from roboart.sim.experiment.config import TargetedConfig  # noqa: E402

TRAIN = dict(steps=10, d_model=32, batch_size=4, warmup=2, lr=2e-3, log_every=5, checkpoint_every=10,
             snapshot_every=1000, quiet=True)
SEEDS = [200000, 200001]


def _entry(rate: float, n: int = 2) -> dict:
    return {"success_rate": rate, "trials": n, "successes": int(round(rate * n)), "ci_low": 0.0, "ci_high": 1.0,
            "seeds": SEEDS[:n]}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """3 nominal demos, a tiny hybrid policy, a search check dir with one search and one random factor."""
    from roboart.sim.collect import collect
    from roboart.sim.program_realise import write_realisations
    from roboart.sim.train import TrainConfig, train

    root = tmp_path_factory.mktemp("search_targeted")
    collect(root / "demos", 3, "nominal", workers=1)
    ck = train(TrainConfig(arch="hybrid", data=str(root / "demos"), out=str(root / "ck"), **TRAIN))
    check = root / "check"
    progs = {"dim": [{"op": "relight", "intensity": 0.5}], "rand_blur": [{"op": "camera", "blur": 1.2}]}
    write_realisations(check / "factors.toml", progs, header="test")
    factors = [{"arm": "search", "name": "dim", "program": progs["dim"], "describe": "relight(intensity 0.5)",
                "predicted_success": 0.0, "ci_low": 0.0, "ci_high": 0.2, "n_kept": 4},
               {"arm": "random", "name": "rand_blur", "program": progs["rand_blur"], "describe": "camera(blur 1.2)",
                "predicted_success": 0.5, "ci_low": 0.3, "ci_high": 0.7, "n_kept": 4}]
    (check / "proposals.json").write_text(json.dumps({"policy": "hybrid", "r_nom": 0.5, "threshold": 0.25,
                                                       "factors": factors, "skipped": []}))
    (check / "rollouts").mkdir()
    for name, rate in (("dim", 0.0), ("rand_blur", 0.5)):
        (check / "rollouts" / f"{name}.json").write_text(json.dumps(
            {"factor": name, "episodes": 2, "successes": int(rate * 2), "success_rate": rate, "ci_low": 0.0,
             "ci_high": 0.8, "seeds": SEEDS}))
    truth = root / "truth.json"
    truth.write_text(json.dumps({"policy": "hybrid", "nominal": _entry(0.5),
                                 "factors": {"light_blue": _entry(0.5), "dim": _entry(0.0)}}))
    return root, ck, check, truth


def test_targeted_from_search_end_to_end_then_cached(setup, tmp_path, monkeypatch):
    from roboart.sim.config import CellConfig

    root, ck, check, truth = setup
    t = TargetedConfig(demos=1, seed=search_targeted.SEED, steps=3, warmup=1, batch_size=4, threads=1,
                       original_data=root / "demos")
    cell = CellConfig(max_queries=3, max_steps=12)
    args = (check, ck, tmp_path / "work", tmp_path / "out.json", t, {"paper": truth}, truth, 1, True)
    res = search_targeted.run(*args, n_boot=200, cell=cell)
    assert [r["name"] for r in res["targets"]] == ["dim"]  # the search arm only
    # a target is never counted as untargeted, even when a truth file has it
    assert {c: r["kind"] for c, r in res["conditions"].items()} == {
        "nominal": "nominal", "dim": "targeted", "light_blue": "untargeted:paper"}
    for kind in ("nominal", "targeted", "untargeted:paper"):
        s = res["by_kind"][kind]
        assert s["n_conditions"] == 1 and 0 <= s["mean_after"] <= 1
        lo, hi = s["mean_after_ci"]
        assert 0 <= lo <= s["mean_after"] <= hi <= 1 and s["n_boot"] == 200
    assert res["conditions"]["dim"]["trials"] == 2 and res["conditions"]["dim"]["before"] == 0.0
    assert res["demos"]["dim"]["episodes"] == 1 and res["demo_seeds"] == [800000, 800000]
    assert res["finetune"]["steps"] == 3 and (tmp_path / "work" / "finetuned" / "model.safetensors").is_file()
    assert json.loads((tmp_path / "work" / "demos" / "dim" / "collect.json").read_text())["factor"] == "dim"

    # everything is cached: no rollout, collection or training runs again
    def boom(*a, **k):
        raise AssertionError("recomputed")

    monkeypatch.setattr(importlib.import_module("roboart.sim.rollout"), "rollout", boom)
    (tmp_path / "out.json").unlink()  # the summary is rebuilt from the cached rollouts
    again = search_targeted.run(*args, n_boot=200, cell=cell)
    assert again["conditions"] == res["conditions"] and again["by_kind"] == res["by_kind"]


def test_a_check_dir_without_rollouts_is_one_line(setup, tmp_path, capsys):
    _, ck, check, _ = setup
    bare = tmp_path / "check"
    bare.mkdir()
    (bare / "proposals.json").write_text((check / "proposals.json").read_text())
    rc = search_targeted.main([str(bare), "--policy", str(ck), "--work", str(tmp_path / "w"), "--out",
                               str(tmp_path / "o.json"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and "no rollout of the original policy" in err and "\n" not in err


def test_bootstrap_intervals_follow_the_episodes():
    rows = [{"before": 0.0, "before_trials": 50, "after": 1.0, "trials": 50},
            {"before": 0.5, "before_trials": 50, "after": 0.5, "trials": 50}]
    ci = search_targeted.bootstrap_means(rows, 2000, seed=0)
    lo, hi = ci["mean_after_ci"]
    assert lo < 0.75 < hi and hi - lo < 0.2  # the 0.5 condition's spread, halved by the mean
    assert ci["mean_before_ci"][0] < 0.25 < ci["mean_before_ci"][1]
    assert ci["delta_ci"][0] > 0.3  # the 0 -> 1 condition moves the mean by 0.5
    assert search_targeted.bootstrap_means(rows, 2000, seed=0) == ci  # seeded


def test_search_check_summary_counts_hits_per_arm(setup, tmp_path):
    _, _, check, _ = setup
    out = tmp_path / "check"
    out.mkdir()
    (out / "proposals.json").write_text((check / "proposals.json").read_text())
    (out / "rollouts").mkdir()
    for f in ("dim", "rand_blur"):
        (out / "rollouts" / f"{f}.json").write_text((check / "rollouts" / f"{f}.json").read_text())
    res = search_check.summarise(out)
    assert res["arms"]["search"]["hits"] == 1 and res["arms"]["random"]["hits"] == 0  # 0.0 < 0.25, 0.5 is not
    assert res["arms"]["search"]["hit_ci_low"] > 0 and np.isclose(res["threshold"], 0.25)
    assert json.loads((out / "results.json").read_text())["arms"] == res["arms"]

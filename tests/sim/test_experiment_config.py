"""`roboart experiment` configuration, truth reuse, step caching and CLI errors (no simulation)."""
from __future__ import annotations

import json

import pytest

from roboart.cli import main
from roboart.sim.experiment import ExperimentError, make_config
from roboart.sim.experiment.results import load_step, save_step
from roboart.sim.experiment.truth import normalise, r_nom_of, reusable


def test_full_preset_follows_the_paper(tmp_path):
    cfg = make_config("full", tmp_path / "out", policies={"hybrid": tmp_path / "h", "diffusion": tmp_path / "d"})
    h, d = cfg.policy("hybrid"), cfg.policy("diffusion")
    assert (h.k, h.n_nom, d.k, d.n_nom) == (5, 3000, 10, 500)  # section 5.1
    assert len(cfg.factors) == 12 and cfg.truth.episodes >= 50 and cfg.predict.n_edit == 100
    assert cfg.ablation.ks == (1, 5, 10, 25, 50, 100) and cfg.ablation.n_noms == (200, 500, 1000, 2000, 3000)
    assert cfg.targeted.n_factors == 3 and cfg.targeted.mix == 0.2 and cfg.targeted.demos == 100
    assert cfg.work == tmp_path / "out" / "work"
    js = cfg.to_json()
    assert js["policies"][0]["path"] == str(tmp_path / "h") and "_where" not in js["truth"]
    json.dumps(js)


@pytest.mark.parametrize("over, field", [
    ({"truth": {"episodes": 0}}, "truth.episodes"),
    ({"steps": ("truth", "fly")}, "steps\\[1\\]"),
    ({"factors": ("nominal", "laptop")}, "factors"),
    ({"factors": ("laptop",)}, "factors"),
    ({"targeted": {"mix": 1.5}}, "targeted.mix"),
    ({"targeted": {"colour": 1}}, "targeted.colour"),
    ({"targeted": {"schedule": "linear"}}, "targeted.schedule"),
    ({"targeted": {"min_lr": 1.0}}, "targeted.min_lr"),
    ({"bogus": 1}, "bogus"),
    ({"policy_overrides": {"hybrid": {"r_nom": 1.0}}}, "policies.hybrid.r_nom"),
    ({"policy_overrides": {"hybrid": {"k": 0}}}, "policies.hybrid.k"),
])
def test_bad_config_names_the_field(tmp_path, over, field):
    with pytest.raises(ExperimentError, match=f"'{field}'"):
        make_config("full", tmp_path, **over)


def test_truth_reuse_needs_every_factor_and_enough_trials():
    e = lambda r, n=50: {"success_rate": r, "trials": n, "successes": int(r * n), "ci_low": 0, "ci_high": 1,  # noqa: E731
                         "seeds": list(range(n))}
    truth = {"policy": "hybrid", "nominal": e(0.7), "factors": {"laptop": e(0.6), "candle": e(0.5, 20)}}
    assert reusable(truth, ("laptop",), 50) is None
    assert "candle" in reusable(truth, ("laptop", "candle"), 50)
    assert "person" in reusable(truth, ("person",), 50)
    n = normalise(truth, ("laptop",))
    assert n["nominal"]["success_rate"] == 0.7 and list(n["factors"]) == ["laptop"]
    # nominal inside "factors" (the core truth shape) is accepted too
    assert reusable({"factors": {"nominal": e(0.7), "laptop": e(0.6)}}, ("laptop",), 50) is None


def test_r_nom_is_the_measured_rate_clipped_into_the_open_interval(tmp_path):
    spec = make_config("full", tmp_path).policy("hybrid")
    assert r_nom_of({"nominal": {"success_rate": 0.62, "trials": 50}}, spec)[0] == 0.62
    r, why = r_nom_of({"nominal": {"success_rate": 1.0, "trials": 50}}, spec)
    assert 0 < r < 1 and r == pytest.approx(50 / 51) and "clipped" in why
    assert r_nom_of({"nominal": {"success_rate": 0.0, "trials": 3}}, spec)[0] == pytest.approx(0.25)
    spec.r_nom = 0.8  # appendix E's higher estimate for pi_dfn
    assert r_nom_of({"nominal": {"success_rate": 0.62, "trials": 50}}, spec) == (0.8, "override")


def test_a_step_is_reused_only_for_the_same_inputs(tmp_path):
    p = tmp_path / "step.json"
    assert load_step(p, {"a": 1}) is None
    save_step(p, {"a": 1}, {"value": float("inf"), "x": [1, 2]})
    assert load_step(p, {"a": 1}) == {"value": None, "x": [1, 2]}  # strict JSON: inf -> null
    assert load_step(p, {"a": 2}) is None
    p.write_text("{not json")
    assert load_step(p, {"a": 1}) is None


def test_cli_reports_a_missing_checkpoint_in_one_line(tmp_path, capsys):
    rc = main(["experiment", "--out", str(tmp_path / "o"), "--preset", "tiny", "--policy",
               f"hybrid={tmp_path / 'nope'}", "--policies", "hybrid", "--steps", "truth", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no checkpoint" in err[0] and "nope" in err[0]
    rc = main(["experiment", "--out", str(tmp_path / "o"), "--policy", "ghost=x", "--quiet"])
    assert rc == 2 and "ghost" in capsys.readouterr().err
    rc = main(["experiment", "--out", str(tmp_path / "o"), "--r-nom", "hybrid=2", "--quiet"])
    assert rc == 2 and "policies.hybrid.r_nom" in capsys.readouterr().err


def test_truth_step_reuses_the_truth_file_beside_the_checkpoint(tmp_path):
    from roboart.sim.experiment.truth import truth_step

    ck = tmp_path / "hybrid"
    ck.mkdir()
    (ck / "config.json").write_text("{}")
    (ck / "model.safetensors").write_bytes(b"weights")
    e = lambda r: {"success_rate": r, "trials": 50, "successes": int(50 * r), "ci_low": r - 0.1,  # noqa: E731
                   "ci_high": r + 0.1, "seeds": list(range(50))}
    (ck / "truth.json").write_text(json.dumps({"policy": "hybrid", "nominal": e(0.7),
                                               "factors": {f: e(0.5) for f in ("light_blue", "laptop")}}))
    cfg = make_config("full", tmp_path / "out", policies={"hybrid": ck}, names=["hybrid"],
                      factors=("light_blue", "laptop"))
    t = truth_step(cfg, cfg.policy("hybrid"))
    assert t["source"].startswith("reused") and t["nominal"]["success_rate"] == 0.7
    assert set(t["factors"]) == {"light_blue", "laptop"} and t["factors"]["laptop"]["seeds"] == list(range(50))
    assert (tmp_path / "out" / "truth" / "hybrid.json").is_file()
    # the preset asks for more trials than the file has -> it would roll out instead (not reusable)
    cfg = make_config("full", tmp_path / "out", policies={"hybrid": ck}, names=["hybrid"],
                      factors=("light_blue", "laptop"), truth={"episodes": 60})
    from roboart.sim.experiment.truth import reusable

    assert "50 trials < 60" in reusable(json.loads((ck / "truth.json").read_text()), cfg.factors, 60)


def test_targeted_paper_conditions(tmp_path):
    from roboart.sim.experiment.targeted import measured_conditions

    cfg = make_config("full", tmp_path, targeted={"measure": "paper"})
    got = measured_conditions(cfg, ["light_blue", "table_height", "mat_blue"])
    assert got[0] == "nominal" and "table_height" in got and "laptop" not in got and "light_red" in got
    assert len(measured_conditions(make_config("full", tmp_path), ["laptop"])) == 13
    cfg = make_config("full", tmp_path, targeted={"measure": "targeted"})
    assert measured_conditions(cfg, ["laptop", "candle"]) == ["nominal", "laptop", "candle"]

"""`roboart experiment --preset tiny` end to end: real demos, tiny policies, every step, resume."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("pybullet")

from roboart.cli import main  # noqa: E402
from roboart.sim.experiment import make_config, run_experiment  # noqa: E402

TRAIN = dict(steps=20, d_model=32, batch_size=8, warmup=5, lr=2e-3, log_every=10, checkpoint_every=20,
             snapshot_every=1000, quiet=True)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """4 scripted nominal demos (training data, S_nom), 4 held-out first frames (S_val), two tiny policies."""
    from roboart.sim.collect import collect
    from roboart.sim.experiment.real_frames import render_first_frames
    from roboart.sim.train import TrainConfig, train

    root = tmp_path_factory.mktemp("experiment")
    collect(root / "demos", 4, "nominal", workers=1)
    val = render_first_frames("nominal", [100, 101, 102, 103], root / "val")
    cks = {arch: train(TrainConfig(arch=arch, data=str(root / "demos"), out=str(root / f"ck_{arch}"), **TRAIN))
           for arch in ("hybrid", "diffusion")}
    return root, cks, root / "demos" / "observations", val


def test_tiny_experiment_end_to_end_and_resume(setup, tmp_path, capsys):
    root, cks, nominal, val = setup
    out = tmp_path / "out"
    argv = ["experiment", "--out", str(out), "--preset", "tiny", "--policy", f"hybrid={cks['hybrid']}",
            "--policy", f"diffusion={cks['diffusion']}", "--nominal", str(nominal), "--val", str(val),
            "--original-data", str(root / "demos"), "--quiet"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "hybrid: Spearman rho" in printed and "report:" in printed

    s = json.loads((out / "summary.json").read_text())
    assert s["command"].startswith("roboart experiment --out") and "--preset tiny" in s["command"]
    for name in ("hybrid", "diffusion"):
        p = s["policies"][name]
        assert {"spearman", "mean_abs_error", "factors"} <= set(p)
        assert 0.0 <= p["mean_abs_error"] <= 1.0
        assert set(p["factors"]) == {"light_blue", "mat_red"}
        for f in p["factors"].values():
            assert {"predicted_success", "true_success", "trials"} <= set(f)
            assert f["trials"] == 2 and 0.0 <= f["predicted_success"] <= 1.0
        assert p["detector"]["k"] == 2 and p["detector"]["n_nom"] == 4
        true = [f["true_success"] for f in p["factors"].values()]
        assert p["baselines"]["predict_zero"]["mean_abs_error"] == pytest.approx(sum(true) / len(true))
        r_nom = p["nominal"]["success_rate"]
        assert p["baselines"]["predict_r_nom"]["mean_abs_error"] == pytest.approx(
            sum(abs(r_nom - t) for t in true) / len(true))
        assert p["real_frames"]["n_frames"] == {"nominal": 2, "light_blue": 2, "mat_red": 2}
        diag = p["diagnostics"]["factors"]["light_blue"]
        assert diag["n_edited"] + p["factors"]["light_blue"]["n_discarded"] == 3
        assert diag["nominal_to_real"] is not None and diag["real_to_real"] is not None
        assert p["ablation"]["edited"] and any("skipped" in r for r in p["ablation"]["edited"])  # |S_nom| 1000 > 4
    tg = s["targeted"]
    assert tg["policy"] == "hybrid" and len(tg["worst_predicted"]) == 2
    assert set(tg["conditions"]) == {"nominal", "light_blue", "mat_red"}
    assert {tg["conditions"][f]["kind"] for f in tg["worst_predicted"]} == {"targeted"}
    assert tg["finetune"]["steps"] == 3 and tg["demos"][tg["worst_predicted"][0]]["episodes"] == 1
    assert (out / "work" / "targeted" / "finetuned" / "model.safetensors").is_file()
    for fig in ("hybrid_pipeline.png", "hybrid_real_frames.png", "diffusion_pipeline.png", "targeted.png"):
        assert (out / "figures" / fig).read_bytes()[:4] == b"\x89PNG"
    report = (out / "report.md").read_text()
    assert "Table 2 analog" in report and "Table 3 analog" in report and "Appendix D" in report
    assert "figures/hybrid_pipeline.png" in report and s["command"] in report

    # resume: nothing changed -> every step is reused; a changed input reruns only what depends on it
    cfg = make_config("tiny", out, policies=cks, nominal=nominal, val=val, quiet=True,
                      steps=("truth", "predict", "real", "ablation", "targeted"),
                      targeted={"original_data": root / "demos"})
    res = run_experiment(cfg, "resume")
    assert set(res["steps"].values()) == {"cached"}, res["steps"]
    cfg = make_config("tiny", out, policies=cks, nominal=nominal, val=val, quiet=True, steps=("truth", "predict"),
                      predict={"n_edit": 2})
    res = run_experiment(cfg, "resume")
    assert res["steps"]["truth:hybrid"] == "cached" and res["steps"]["predict"] == "ran"
    assert res["predict"]["policies"]["hybrid"]["factors"]["mat_red"]["n_edited"] <= 2


def test_protocol_scores_every_setting_and_chooses_on_the_development_set(setup, tmp_path):
    """The selection protocol on a tiny experiment (its own dev and test here: only the mechanics)."""
    from roboart.sim.experiment import protocol

    root, cks, nominal, val = setup
    out, work = tmp_path / "out", tmp_path / "work"
    cfg = make_config("tiny", out, policies={"hybrid": cks["hybrid"]}, names=["hybrid"], nominal=nominal, val=val,
                      work=work, steps=("truth", "predict"), quiet=True)
    run_experiment(cfg, "test")
    result = protocol.run((out, work), (out, work), ["hybrid"], n_boot=20)
    r = result["policies"]["hybrid"]
    assert len(r["dev"]) == len(protocol.AGGREGATIONS) * len(protocol.KS) * len(protocol.N_NOMS)
    for row in r["dev"] + r["test"]:
        assert 0.0 <= row["mean_abs_error"] <= 1.0 and len(row["mean_abs_error_ci"]) == 2
    assert tuple(r["chosen"]) in {(row["aggregation"], row["k"], row["n_nom"]) for row in r["dev"]}
    assert [row["aggregation"] for row in r["test"]][0] == "binary"  # the default is always reported


def test_graded_success_averages_to_r_nom_on_nominal_scores():
    import numpy as np

    from roboart.core.conformal import conformal_pvalues, graded_success
    rng = np.random.default_rng(0)
    val, nominal = rng.normal(size=400), rng.normal(size=20000)
    for r_nom in (0.3, 0.65, 0.9):
        g = graded_success(conformal_pvalues(val, nominal), r_nom).mean()
        assert abs(g - r_nom) < 0.03
    far = graded_success(conformal_pvalues(val, np.array([100.0, 0.0])), 0.7)
    assert far[0] < 0.02 < far[1]

"""roboart predict / evaluate / ablate: round trip on .npy files, and one line per user error."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from roboart.cli import main
from roboart.core.conformal import conformal_threshold
from roboart.core.scoring import KNNScorer

FACTORS = ("light_red", "laptop", "mat_blue")


@pytest.fixture()
def files(tmp_path):
    rng = np.random.default_rng(0)
    dim = 24
    arrays = {
        "nom": rng.standard_normal((300, dim)).astype(np.float32) + 1.0,
        "val": rng.standard_normal((60, dim)).astype(np.float32) + 1.0,
    }
    for i, name in enumerate(FACTORS):
        arrays[name] = (rng.standard_normal((40, dim)) + 1.0 + i * rng.standard_normal(dim)).astype(np.float32)
    paths = {}
    for name, arr in arrays.items():
        paths[name] = tmp_path / f"{name}.npy"
        np.save(paths[name], arr)
    truth = {"factors": {"nominal": {"success_rate": 0.7, "trials": 100},
                         "light_red": {"success_rate": 0.6, "trials": 50},
                         "laptop": {"success_rate": 0.4, "trials": 50},
                         "mat_blue": {"success_rate": 0.1, "trials": 50}}}
    paths["truth"] = tmp_path / "truth.json"
    paths["truth"].write_text(json.dumps(truth))
    return tmp_path, paths, arrays


def _predict_args(paths, out, *extra):
    args = ["predict", "--nominal", str(paths["nom"]), "--val", str(paths["val"])]
    for name in FACTORS:
        args += ["--factor", f"{name}={paths[name]}"]
    return args + ["--r-nom", "0.7", "--k", "5", "--out", str(out), *extra]


def test_predict_evaluate_round_trip(files, capsys):
    tmp, paths, arrays = files
    out = tmp / "pred.json"
    assert main(_predict_args(paths, out)) == 0
    printed = capsys.readouterr().out
    assert "tau =" in printed and "light_red" in printed
    doc = json.loads(out.read_text())
    for key in ("tau", "r_nom", "k", "n_val", "factors", "ranking"):
        assert key in doc
    assert (doc["r_nom"], doc["k"], doc["n_val"]) == (0.7, 5, 60)
    # the same numbers as the library, computed here
    scorer = KNNScorer(k=5).fit(arrays["nom"])
    tau = conformal_threshold(scorer.score(arrays["val"]), 0.7)
    assert doc["tau"] == pytest.approx(tau)
    for name in FACTORS:
        f = doc["factors"][name]
        rate = float(np.mean(scorer.score(arrays[name]) > tau))
        assert f["n"] == 40 and f["anomaly_rate"] == pytest.approx(rate)
        assert f["predicted_success"] == pytest.approx(1 - rate)
        assert f["ci_low"] <= f["predicted_success"] <= f["ci_high"]
    assert sorted(doc["ranking"]) == sorted(FACTORS)
    succ = [doc["factors"][n]["predicted_success"] for n in doc["ranking"]]
    assert succ == sorted(succ)

    ev = tmp / "eval.json"
    assert main(["evaluate", "--predictions", str(out), "--truth", str(paths["truth"]), "--out", str(ev), "-q"]) == 0
    result = json.loads(ev.read_text())
    assert set(result["per_factor"]) == set(FACTORS)
    assert "spearman" in result and "mean_abs_error" in result


def test_predict_options_and_infinite_tau(files):
    tmp, paths, _ = files
    out = tmp / "p.json"
    args = _predict_args(paths, out, "--n-nom", "100", "--seed", "2", "--score", "knn-euclidean",
                         "--threshold", "empirical", "--quiet")
    assert main(args) == 0
    doc = json.loads(out.read_text())
    assert (doc["n_nom"], doc["score"], doc["threshold"]) == (100, "knn-euclidean", "empirical")
    # n_val = 60 cannot certify R_nom = 0.99: tau = +inf, written as strict JSON
    args = _predict_args(paths, out, "--quiet")
    args[args.index("0.7")] = "0.99"
    assert main(args) == 0
    text = out.read_text()
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert doc["tau"] is None and doc["tau_infinite"] is True
    assert all(f["predicted_success"] == 1.0 for f in doc["factors"].values())
    # a factor whose edits were all rejected: an empty (0, D) array has no prediction, no crash
    np.save(tmp / "none.npy", np.zeros((0, 24), np.float32))
    assert main(_predict_args(paths, out, "--score", "mahalanobis", "--factor", f"person={tmp / 'none.npy'}", "-q")) == 0
    doc = json.loads(out.read_text())
    assert doc["factors"]["person"]["empty"] is True and doc["factors"]["person"]["predicted_success"] is None
    assert "person" not in doc["ranking"] and doc["unranked"] == ["person"]


def test_ablate_prints_tables(files, capsys):
    tmp, paths, _ = files
    out = tmp / "ablation.json"
    args = ["ablate", "--nominal", str(paths["nom"]), "--val", str(paths["val"])]
    for name in FACTORS:
        args += ["--factor", f"{name}={paths[name]}"]
    args += ["--truth", str(paths["truth"]), "--r-nom", "0.7", "--ks", "1,5,150", "--n-noms", "100,300,500",
             "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "Spearman rho" in printed and "Average prediction error" in printed
    doc = json.loads(out.read_text())
    assert len(doc["rows"]) == 9
    assert sum("skipped" in r for r in doc["rows"]) == 4  # k=150 > 100, and all of |S_nom| = 500


def _error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("roboart: error:") and "\n" not in err, err
    return err


def test_user_errors_are_one_line(files, capsys):
    tmp, paths, _ = files
    out = str(tmp / "x.json")
    base = _predict_args(paths, out)
    # missing file
    bad = list(base)
    bad[bad.index(str(paths["val"]))] = str(tmp / "nope.npy")
    assert "no such file" in _error(capsys, bad)
    # bad NAME=PATH
    assert "NAME=PATH" in _error(capsys, base + ["--factor", "just_a_path.npy"])
    assert "NAME=PATH" in _error(capsys, base + ["--factor", "=x.npy"])
    assert "given twice" in _error(capsys, base + ["--factor", f"laptop={paths['laptop']}"])
    # mismatched D
    np.save(tmp / "wide.npy", np.ones((5, 7), np.float32))
    err = _error(capsys, base + ["--factor", f"wide={tmp / 'wide.npy'}"])
    assert "D = 7" in err and "D = 24" in err
    # k too large
    bad = list(base)
    bad[bad.index("--k") + 1] = "301"
    assert "k = 301" in _error(capsys, bad)
    # r_nom out of range
    bad = list(base)
    bad[bad.index("--r-nom") + 1] = "1.2"
    assert "r_nom" in _error(capsys, bad)
    # pickled or non-npy file, wrong rank
    np.save(tmp / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    assert "obj.npy" in _error(capsys, base + ["--factor", f"obj={tmp / 'obj.npy'}"])
    (tmp / "text.npy").write_text("hello")
    assert "text.npy" in _error(capsys, base + ["--factor", f"t={tmp / 'text.npy'}"])
    np.save(tmp / "flat.npy", np.ones(24, np.float32))
    assert "shape" in _error(capsys, base + ["--factor", f"flat={tmp / 'flat.npy'}"])
    # non-finite and zero-norm rows
    arr = np.ones((4, 24), np.float32)
    arr[2, 0] = np.nan
    np.save(tmp / "nan.npy", arr)
    assert "[2]" in _error(capsys, base + ["--factor", f"n={tmp / 'nan.npy'}"])
    # malformed JSON
    (tmp / "broken.json").write_text('{"factors": {')
    pred = tmp / "pred.json"
    assert main(_predict_args(paths, pred, "-q")) == 0
    err = _error(capsys, ["evaluate", "--predictions", str(pred), "--truth", str(tmp / "broken.json"), "--out", out])
    assert "broken.json" in err and "line 1" in err
    err = _error(capsys, ["evaluate", "--predictions", str(tmp / "none.json"), "--truth", str(paths["truth"]), "--out", out])
    assert "none.json" in err
    (tmp / "schema.json").write_text('{"factors": {"laptop": {"rate": 1}}}')
    assert "success_rate" in _error(capsys, ["evaluate", "--predictions", str(pred), "--truth",
                                               str(tmp / "schema.json"), "--out", out])
    assert "--ks" in _error(capsys, ["ablate", "--nominal", str(paths["nom"]), "--val", str(paths["val"]),
                                     "--factor", f"laptop={paths['laptop']}", "--truth", str(paths["truth"]),
                                     "--r-nom", "0.5", "--ks", "1,x"])


def test_subprocess_entry_point(files):
    tmp, paths, _ = files
    out = tmp / "sub.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    run = subprocess.run([sys.executable, "-m", "roboart.cli", *_predict_args(paths, out, "-q")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(out.read_text())["n_val"] == 60
    args = _predict_args(paths, out, "-q")
    args[args.index("--r-nom") + 1] = "0"
    bad = subprocess.run([sys.executable, "-m", "roboart.cli", *args],
                         capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "r_nom" in bad.stderr


def test_evaluate_prints_the_other_metrics_with_intervals_and_the_noise_floor():
    from roboart.cli.commands.predict import _more_metrics
    from roboart.core.evaluate import evaluate
    r = evaluate({"factors": {n: {"predicted_success": p} for n, p in zip("abcd", (0.1, 0.5, 0.4, 0.9))}},
                 {"factors": {n: {"success_rate": t, "trials": 50} for n, t in zip("abcd", (0.2, 0.4, 0.6, 0.8))}})
    line = _more_metrics(r)
    for label in ("rho ", "Pearson r ", "Kendall tau ", "MMRV ", "error ", "noise floor of the truth (50 trials)"):
        assert label in line
    assert f"Kendall tau {r['kendall_tau']:.3f} [" in line

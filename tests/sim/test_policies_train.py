"""`roboart train` and `roboart embed` end to end on tiny synthetic demonstrations."""
from __future__ import annotations

import json

import numpy as np
import pytest

from policies_synth import observations, write_episodes
from roboart.cli import main
from roboart.core.observations import ObservationSet
from roboart.sim.policies import PolicyError, load_model
from roboart.sim.train import TrainConfig, train

TINY = dict(d_model=32, batch_size=8, warmup=5, lr=2e-3, log_every=5, checkpoint_every=10, snapshot_every=20,
            quiet=True)


def log_rows(ck):
    return [json.loads(line) for line in (ck / "loss_log.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("arch", ["hybrid", "diffusion"])
def test_training_loss_falls_and_checkpoints(tmp_path, arch):
    data = write_episodes(tmp_path / "demos", n=4, t=8)
    kw = {**TINY, "batch_size": 16, "log_every": 10}
    ck = train(TrainConfig(arch=arch, data=str(data), out=str(tmp_path / "ck"), steps=60, **kw))
    rows = log_rows(ck)
    assert [r["step"] for r in rows] == list(range(10, 61, 10))
    assert rows[-1]["loss"] < 0.85 * rows[0]["loss"]
    if arch == "hybrid":
        assert {"trajectory", "waypoint", "mode"} <= set(rows[0])
    model, meta = load_model(ck)
    assert meta["step"] == 60 and meta["train"]["n_episodes"] == 4
    assert (ck / "snapshots" / "step_0000020" / "model.safetensors").is_file()
    assert (ck / "train_state.pt").is_file()


def test_resume_repeats_an_uninterrupted_run(tmp_path):
    data = str(write_episodes(tmp_path / "demos", n=3, t=6))
    a = train(TrainConfig(arch="diffusion", data=data, out=str(tmp_path / "a"), steps=20, **TINY))
    train(TrainConfig(arch="diffusion", data=data, out=str(tmp_path / "b"), steps=10, **TINY))
    with pytest.raises(PolicyError, match="--resume"):
        train(TrainConfig(arch="diffusion", data=data, out=str(tmp_path / "b"), steps=20, **TINY))
    b = train(TrainConfig(arch="diffusion", data=data, out=str(tmp_path / "b"), steps=20, resume=True, **TINY))
    ma, _ = load_model(a)
    mb, _ = load_model(b)
    for k, v in ma.state_dict().items():
        assert np.allclose(v.numpy(), mb.state_dict()[k].numpy(), atol=1e-5), k
    assert [r["step"] for r in log_rows(b)] == [r["step"] for r in log_rows(a)]


def test_mixing_a_second_dataset(tmp_path):
    d1 = str(write_episodes(tmp_path / "d1", n=2, t=5))
    d2 = str(write_episodes(tmp_path / "d2", n=2, t=5))
    ck = train(TrainConfig(arch="hybrid", data=d1, data2=d2, mix=0.25, out=str(tmp_path / "ck"), steps=5, **TINY))
    _, meta = load_model(ck)
    assert meta["train"]["mix"] == 0.25 and meta["train"]["n_episodes2"] == 2
    with pytest.raises(PolicyError, match="data2"):
        TrainConfig(arch="hybrid", data=d1, out="x", mix=0.2)


def test_cosine_schedule_warms_up_then_decays_to_min_lr(tmp_path):
    from roboart.sim.train import _lr_at

    c = TrainConfig(arch="hybrid", data="d", out="o", steps=1100, lr=3e-4, warmup=100, schedule="cosine", min_lr=1e-5)
    lrs = [_lr_at(c, s) for s in range(1100)]
    assert lrs[0] == pytest.approx(3e-6) and lrs[99] == pytest.approx(3e-4) and lrs[100] == pytest.approx(3e-4)
    assert lrs[600] == pytest.approx((3e-4 + 1e-5) / 2, rel=1e-3)  # half-way through the decay
    assert lrs[-1] == pytest.approx(1e-5, rel=1e-2) and all(a >= b for a, b in zip(lrs[100:], lrs[101:]))
    assert _lr_at(TrainConfig(arch="hybrid", data="d", out="o", lr=3e-4, warmup=100), 900) == 3e-4  # constant
    with pytest.raises(PolicyError, match="'schedule'"):
        TrainConfig(arch="hybrid", data="d", out="o", schedule="linear")
    with pytest.raises(PolicyError, match="'min_lr'"):
        TrainConfig(arch="hybrid", data="d", out="o", lr=1e-4, min_lr=1e-3)
    data = write_episodes(tmp_path / "demos", n=2, t=5)
    ck = train(TrainConfig(arch="diffusion", data=str(data), out=str(tmp_path / "ck"), steps=6,
                           schedule="cosine", warmup=2, **{k: v for k, v in TINY.items() if k != "warmup"}))
    rows = log_rows(ck)
    assert rows[-1]["lr"] < rows[0]["lr"]


def test_cli_train_and_embed(tmp_path, capsys):
    data = write_episodes(tmp_path / "demos", n=2, t=5)
    ck = tmp_path / "ck"
    assert main(["train", "--arch", "hybrid", "--data", str(data), "--out", str(ck), "--steps", "3",
                 "--batch-size", "4", "--quiet"]) == 0
    obs_dir = tmp_path / "obs"
    ObservationSet.write(obs_dir, observations(5))
    out = tmp_path / "emb.npy"
    assert main(["embed", "--policy", str(ck), "--observations", str(obs_dir), "--out", str(out), "--batch-size", "2",
                 "--quiet"]) == 0
    emb = np.load(out)
    assert emb.shape == (5, 128) and emb.dtype == np.float32
    # user errors are one line and exit 2
    assert main(["embed", "--policy", str(tmp_path / "nope"), "--observations", str(obs_dir), "--out", str(out)]) == 2
    assert main(["train", "--arch", "hybrid", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "x"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "roboart: error:" in err and "Traceback" not in err


def test_truth_file_from_rollout_results(tmp_path):
    from roboart.sim.policies.truth import main as truth_main

    def result(factor, k, n):
        return {"factor": factor, "episodes": n, "successes": k, "success_rate": k / n, "ci_low": 0.0,
                "ci_high": 1.0, "seeds": list(range(200000, 200000 + n))}

    (tmp_path / "r").mkdir()
    for f, k, n in (("nominal", 30, 100), ("light_red", 5, 50), ("mat_blue", 20, 50)):
        (tmp_path / "r" / f"{f}.json").write_text(json.dumps(result(f, k, n)))
    out = tmp_path / "truth.json"
    assert truth_main(["--policy", "hybrid", "--out", str(out), "--results-dir", str(tmp_path / "r"),
                       "--collect-only"]) == 0
    truth = json.loads(out.read_text())
    assert truth["nominal"]["trials"] == 100 and truth["factors"]["light_red"]["success_rate"] == 0.1
    assert "light_red" not in truth["missing_factors"] and len(truth["missing_factors"]) == 10
    (tmp_path / "r" / "bad.json").write_text(json.dumps({"factor": "laptop"}))
    assert truth_main(["--policy", "hybrid", "--out", str(out), "--results-dir", str(tmp_path / "r"),
                       "--collect-only"]) == 2

"""The shipped sample policies and observation sets (sample_data/): load, embed, act in the cell."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roboart.core.factors import PAPER_FACTORS
from roboart.core.observations import ObservationSet

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data"
DIMS = {"hybrid": 128, "diffusion": 18 * 64}


def test_sample_data_layout():
    for arch in DIMS:
        d = SAMPLE / "policies" / arch
        assert (d / "config.json").is_file() and (d / "model.safetensors").is_file(), d
        assert not (d / "train_state.pt").exists()  # optimizer state is not shipped
    assert len(ObservationSet(SAMPLE / "observations" / "nominal")) >= 100
    assert len(ObservationSet(SAMPLE / "observations" / "val")) >= 100


@pytest.mark.parametrize("arch", list(DIMS))
def test_sample_policy_embeds_with_documented_shape(arch):
    from roboart.sim.policies import PolicyCheckpointEmbedder

    emb = PolicyCheckpointEmbedder(SAMPLE / "policies" / arch, batch_size=4)
    assert emb.dim == DIMS[arch] and emb.arch == arch
    obs = ObservationSet(SAMPLE / "observations" / "val")[:6]
    e = emb.embed(obs)
    assert e.shape == (6, DIMS[arch]) and e.dtype == np.float32 and np.isfinite(e).all()
    assert np.array_equal(e, emb.embed(obs))
    assert not np.allclose(e[0], e[1])  # different scenes embed differently


def test_a_token_group_keeps_its_columns_of_the_embedding():
    from roboart.sim.policies import PolicyCheckpointEmbedder
    from roboart.sim.policies.config import PolicyError

    obs = ObservationSet(SAMPLE / "observations" / "val")[:3]
    full = PolicyCheckpointEmbedder(SAMPLE / "policies" / "diffusion", batch_size=4)
    over = PolicyCheckpointEmbedder(SAMPLE / "policies" / "diffusion", batch_size=4, tokens="overhead")
    assert over.dim == 8 * 64 and np.array_equal(over.embed(obs), full.embed(obs)[:, :512])
    assert over.config()["tokens"] == "overhead" and "tokens" not in full.config()  # old cache keys stay valid
    with pytest.raises(PolicyError, match="tokens must be one of all, overhead, wrist, cameras"):
        PolicyCheckpointEmbedder(SAMPLE / "policies" / "diffusion", tokens="left")
    with pytest.raises(PolicyError, match="a hybrid policy pools every token"):
        PolicyCheckpointEmbedder(SAMPLE / "policies" / "hybrid", tokens="overhead")


@pytest.mark.parametrize("arch", list(DIMS))
def test_sample_policy_acts_in_the_cell(arch):
    pytest.importorskip("pybullet")
    from roboart.sim.config import CellConfig
    from roboart.sim.policies import load_policy
    from roboart.sim.rollout import run_episode

    ctl = load_policy(SAMPLE / "policies" / arch)
    res = run_episode(ctl, "nominal", 123456, config=CellConfig(max_steps=6))
    assert res.steps >= 1 and res.queries >= 1


@pytest.mark.parametrize("arch", list(DIMS))
def test_truth_files(arch):
    path = SAMPLE / "policies" / arch / "truth.json"
    if not path.is_file():  # measured by `STAGE=truth scripts/policies_build_sample_data.sh`
        pytest.skip(f"{path} has not been measured yet (see sample_data/README.md)")
    truth = json.loads(path.read_text())
    assert truth["policy"] == arch
    entries = [truth["nominal"], *truth["factors"].values()]
    # a measurement cut short lists what is missing (sample_data/README.md says how to finish it)
    assert set(truth["factors"]) | set(truth.get("missing_factors", [])) == set(PAPER_FACTORS)
    assert not set(truth["factors"]) & set(truth.get("missing_factors", []))
    for e in entries:
        assert e["trials"] == len(e["seeds"]) >= 50
        assert e["success_rate"] == pytest.approx(e["successes"] / e["trials"])
        assert e["ci_low"] <= e["success_rate"] <= e["ci_high"]
    nominal_seeds = set(truth["nominal"]["seeds"])
    for e in truth["factors"].values():
        assert set(e["seeds"]) <= nominal_seeds  # matched seeds


@pytest.mark.parametrize("arch", list(DIMS))
def test_sample_policies_meet_the_nominal_success_target(arch):
    """Nominal success between 50% and 85% over >= 100 seeded episodes, like the paper's
    65%, with room to degrade; and the same controller settings as appendix C (whole chunks)."""
    truth = json.loads((SAMPLE / "policies" / arch / "truth.json").read_text())
    assert truth["nominal"]["trials"] >= 100
    assert 0.5 <= truth["nominal"]["success_rate"] <= 0.85
    cfg = json.loads((SAMPLE / "policies" / arch / "config.json").read_text())["config"]
    assert cfg["execute_steps"] == cfg["horizon"] == 10


@pytest.mark.parametrize("policy,tokens", [("hybrid", "all"), ("diffusion", "all"), ("diffusion", "overhead")])
def test_static_config_is_the_built_embedders_config(policy, tokens):
    """A cached run keys the policy's embeddings with static_config() (no torch, no model): it must
    be exactly what the built embedder's config() says."""
    from roboart.sim.policies import PolicyCheckpointEmbedder

    path = str(SAMPLE / "policies" / policy)
    static = PolicyCheckpointEmbedder.static_config(path, tokens=tokens)
    assert static is not None
    assert static == PolicyCheckpointEmbedder(path, tokens=tokens).config()
    assert PolicyCheckpointEmbedder.static_config(path, tokens="no-such-group") is None

"""The sample policies' building blocks: shapes, determinism, EDM training, Heun sampling, checkpoints."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policies_synth import observations, write_episodes
from roboart.sim.policies import (PolicyCheckpointEmbedder, PolicyNetConfig, PolicyError, PolicyNet, load_model,
                                  load_policy, save_checkpoint)
from roboart.sim.policies.data import DemoData, action_chunks
from roboart.sim.policies.edm import EDM, Denoiser
from roboart.sim.policies.encoders import crop_patches
from roboart.sim.policies.inputs import batch_from_observations

torch.set_num_threads(1)


def small(arch: str) -> PolicyNetConfig:
    return PolicyNetConfig(arch=arch, d_model=32, tokens_per_camera=4, heads=2, fuser_layers=1, denoiser_layers=1,
                        ode_steps=4)


@pytest.mark.parametrize("arch,dim", [("hybrid", 64), ("diffusion", (2 * 4 + 2) * 32)])
def test_embedding_shapes_and_determinism(arch, dim):
    torch.manual_seed(0)
    model = PolicyNet(small(arch)).eval()
    batch = batch_from_observations(observations(3), model.cfg)
    with torch.no_grad():
        e1, e2 = model.embedding(batch), model.embedding(batch)
    assert e1.shape == (3, dim) == (3, model.cfg.embedding_dim)
    assert torch.equal(e1, e2)
    # a single observation embeds the same alone as in a batch
    with torch.no_grad():
        e0 = model.embedding({k: v[:1] for k, v in batch.items()})
    assert torch.allclose(e0[0], e1[0], atol=1e-5)


def test_default_dimensions_documented():
    assert PolicyNetConfig(arch="hybrid").embedding_dim == 128
    assert PolicyNetConfig(arch="diffusion").embedding_dim == 18 * 64 == 1152


def test_keypoint_patch_is_centred_and_carries_coordinates():
    img = torch.zeros(1, 3, 96, 96)
    img[0, 0, 40, 60] = 1.0  # a red pixel at (x=60, y=40)
    patch = crop_patches(img, torch.tensor([[60.0, 40.0]]), 32)
    assert patch.shape == (1, 5, 32, 32)
    assert patch[0, 0, 16, 16] == 1.0 and patch[0, 0].sum() == 1.0 - (32 * 32 - 1)  # RGB mapped to [-1, 1]
    assert patch[0, 3, 0, 16] == pytest.approx(60 / 95 * 2 - 1) and patch[0, 4, 16, 0] == pytest.approx(40 / 95 * 2 - 1)
    edge = crop_patches(img, torch.tensor([[0.0, 0.0]]), 32)  # off-image pixels are zero
    assert (edge[0, :3, :16, :16] == 0).all()


def test_heun_sampler_shape_and_seeded_determinism():
    edm = EDM(Denoiser(5, 10, 16, 1, 2))
    ctx = torch.randn(2, 3, 16)
    a = edm.sample(ctx, (10, 5), steps=3, generator=torch.Generator().manual_seed(1))
    b = edm.sample(ctx, (10, 5), steps=3, generator=torch.Generator().manual_seed(1))
    assert a.shape == (2, 10, 5) and torch.equal(a, b)
    sig = edm.schedule(10)
    assert sig.shape == (11,) and sig[0] == pytest.approx(80.0) and sig[-2] == pytest.approx(0.002) and sig[-1] == 0
    assert bool((sig[:-1] > sig[1:]).all())


def test_edm_loss_falls_on_a_fixed_target():
    torch.manual_seed(0)
    edm = EDM(Denoiser(5, 10, 32, 1, 2))
    ctx = torch.randn(16, 2, 32)
    x0 = torch.tanh(ctx[:, :1, :5]).expand(16, 10, 5).contiguous()  # target depends on the context
    opt = torch.optim.Adam(edm.parameters(), lr=2e-3)
    first, last = [], []
    for i in range(60):
        torch.manual_seed(i % 5)  # the same 5 noise draws in the first and last epochs
        loss = edm.loss(x0, ctx)
        opt.zero_grad()
        loss.backward()
        opt.step()
        (first if i < 5 else last if i >= 55 else []).append(float(loss.detach()))
    assert np.mean(last) < 0.7 * np.mean(first)


def test_action_chunks_pad_by_holding_still():
    act = np.arange(15, dtype=np.float32).reshape(3, 5)
    ch = action_chunks(act, 4)
    assert ch.shape == (3, 4, 5)
    assert np.array_equal(ch[0, :3], act) and np.array_equal(ch[2, 1, :4], np.zeros(4)) and ch[2, 3, 4] == act[2, 4]


def test_demo_data_keeps_only_successes(tmp_path):
    write_episodes(tmp_path, n=6, t=5, fail_every=3)
    data = DemoData(tmp_path, horizon=10)
    assert data.n_episodes == 4 and data.n_failed == 2 and len(data) == 20
    b = data.batch(np.array([0, 7]))
    assert b["overhead"].shape == (2, 3, 96, 96) and b["action"].shape == (2, 10, 5) and b["overhead"].max() <= 1


@pytest.mark.parametrize("arch", ["hybrid", "diffusion"])
def test_checkpoint_round_trip_controller_and_embedder(tmp_path, arch):
    torch.manual_seed(0)
    model = PolicyNet(small(arch)).eval()
    save_checkpoint(model, tmp_path / "ck", step=3)
    loaded, meta = load_model(tmp_path / "ck")
    assert meta["step"] == 3 and loaded.cfg == model.cfg
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])
    obs = observations(2)
    emb = PolicyCheckpointEmbedder(tmp_path / "ck", batch_size=1)
    e = emb.embed(obs)
    assert e.dtype == np.float32 and e.shape == (2, emb.dim)
    assert np.array_equal(e, emb.embed(obs))
    ctl = load_policy(tmp_path / "ck")
    ctl.reset(7)
    a1 = ctl.act(obs[0])
    ctl.reset(7)
    a2 = ctl.act(obs[0])
    assert a1["type"] in ({"chunk", "waypoint"} if arch == "hybrid" else {"chunk"})
    if a1["type"] == "chunk":
        assert a1["actions"].shape == (10, 5) and a1["actions"].dtype == np.float32
        assert np.array_equal(a1["actions"], a2["actions"])
    else:
        assert a1["pose"].shape == (4,) and isinstance(a1["gripper"], float)
        assert np.array_equal(a1["pose"], a2["pose"])


def test_hybrid_controller_returns_both_action_types(tmp_path):
    torch.manual_seed(0)
    model = PolicyNet(small("hybrid")).eval()
    obs = observations(1)[0]
    from roboart.sim.policies.controller import PolicyController

    ctl = PolicyController(model)
    with torch.no_grad():
        model.mode_head[1].bias.fill_(-20.0)  # the mode head says "waypoint phase"
        wp = ctl.act(obs)
        model.mode_head[1].bias.fill_(20.0)  # ... "dense phase"
        ch = ctl.act(obs)
    assert wp["type"] == "waypoint" and wp["pose"].shape == (4,) and isinstance(wp["gripper"], float)
    assert ch["type"] == "chunk" and ch["actions"].shape == (10, 5)


def test_incompatible_checkpoints_fail_clearly(tmp_path):
    model = PolicyNet(small("diffusion"))
    ck = save_checkpoint(model, tmp_path / "ck")
    meta = json.loads((ck / "config.json").read_text())
    meta["version"] = 99
    (ck / "config.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match="version"):
        load_model(ck)
    with pytest.raises(PolicyError, match="config.json is missing"):
        load_model(tmp_path)
    meta["version"] = 1
    meta["config"]["d_model"] = 64  # weights no longer match
    meta["config"]["heads"] = 2
    (ck / "config.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match="do not match"):
        load_model(ck)
    meta["config"]["arch"] = "bogus"
    (ck / "config.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match="arch"):
        load_model(ck)


def test_observation_errors_name_the_observation():
    cfg = small("hybrid")
    obs = observations(1)[0]
    obs.instruction = None
    with pytest.raises(PolicyError, match="keypoint"):
        batch_from_observations([obs], cfg)


def test_controller_executes_the_configured_part_of_the_chunk():
    from dataclasses import replace

    from roboart.sim.policies.controller import PolicyController

    torch.manual_seed(0)
    model = PolicyNet(replace(small("diffusion"), execute_steps=3)).eval()
    out = PolicyController(model).act(observations(1)[0])
    assert out["type"] == "chunk" and out["actions"].shape == (3, 5)
    with pytest.raises(PolicyError, match="execute_steps"):
        replace(small("diffusion"), execute_steps=11)


def test_fourier_features_start_at_zero_so_upgrading_keeps_the_policy(tmp_path):
    from dataclasses import replace

    from roboart.sim.train import add_fourier_features

    torch.manual_seed(0)
    old = PolicyNet(replace(small("hybrid"), fourier_freqs=0)).eval()
    save_checkpoint(old, tmp_path / "old")
    add_fourier_features(tmp_path / "old", tmp_path / "new", freqs=4)
    new, meta = load_model(tmp_path / "new")
    assert meta["config"]["fourier_freqs"] == 4
    batch = batch_from_observations(observations(2), old.cfg)
    with torch.no_grad():
        assert torch.allclose(old.embedding(batch), new.embedding(batch), atol=1e-6)

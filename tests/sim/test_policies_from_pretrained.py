"""The sample policies load through the path a user's policy does: ``PolicyNet.from_pretrained(DIR)``
named as torch-hook's factory, and its hooked embedding is the built-in ``policy`` embedder's."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from roboart.core.embedders import EMBEDDERS
from roboart.core.observations import ObservationSet
from roboart.core.registry import BackendError
from roboart.sim.policies import PolicyCheckpointEmbedder

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data"


@pytest.fixture(scope="module")
def observations():
    return ObservationSet(SAMPLE / "observations" / "val")[:5]


def _hook(ckpt: Path, **over):
    params = dict(factory="roboart.sim.policies:PolicyNet.from_pretrained", factory_args=[str(ckpt)],
                  method="embedding", preprocess="roboart.sim.policies.inputs:CheckpointPreprocess",
                  preprocess_kwargs={"checkpoint": str(ckpt)}, layer="pool", reduce="none", batch_size=2)
    params.update(over)
    return EMBEDDERS.create("torch-hook", **params)


@pytest.mark.parametrize("arch", ["hybrid", "diffusion"])
def test_torch_hook_embedding_equals_the_policy_embedder(arch, observations):
    ckpt = SAMPLE / "policies" / arch
    builtin = PolicyCheckpointEmbedder(ckpt, batch_size=3)
    hooked = _hook(ckpt)
    want = builtin.embed(observations)
    got = hooked.embed(observations)
    assert got.shape == want.shape == (5, builtin.dim) and hooked.dim == builtin.dim
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    cfg = hooked.config()
    assert cfg["module"] == "roboart.sim.policies:PolicyNet.from_pretrained" and cfg["factory_args"] == [str(ckpt)]


def test_the_hook_inside_the_action_path_sees_the_same_context(observations):
    """diffusion's embedding is its fused context flattened: hooking the fuser's norm while the
    policy *acts* (stopped there, the denoising loop never runs) gives the same numbers."""
    ckpt = SAMPLE / "policies" / "diffusion"
    want = PolicyCheckpointEmbedder(ckpt).embed(observations)
    acting = _hook(ckpt, method="act", layer="fuser_norm", reduce="flatten")
    np.testing.assert_allclose(acting.embed(observations), want, rtol=1e-5, atol=1e-6)


def test_from_pretrained_errors_name_the_file(tmp_path):
    from roboart.sim.policies import PolicyError, PolicyNet

    with pytest.raises(PolicyError, match="config.json is missing"):
        PolicyNet.from_pretrained(tmp_path)
    with pytest.raises(PolicyError, match="config.json is missing"):  # through torch-hook: the same line
        _hook(tmp_path)
    with pytest.raises(BackendError, match="factory 'roboart.sim.policies:PolicyNet.from_pretrained' failed"):
        _hook(SAMPLE / "policies" / "hybrid", factory_kwargs={"nope": 1})

"""The generic torch-hook embedder on tiny modules: shapes, reductions, determinism, errors."""
import sys
import types

import numpy as np
import pytest
import torch
from torch import nn

from pipeline_doubles import make_observations
from roboart.core.embedders import EMBEDDERS
from roboart.core.embedders.torch_hook import TorchHookEmbedder
from roboart.core.registry import BackendError


def _net():
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.ReLU(), nn.Flatten(), nn.Linear(4 * 16 * 16, 10),
                         nn.Dropout(0.5), nn.Linear(10, 2))


def _pre(observations):
    x = torch.stack([torch.from_numpy(o.images["overhead"]) for o in observations])  # (B, H, W, 3)
    return x.permute(0, 3, 1, 2).float() / 255.0  # (B, 3, H, W)


OBS = make_observations(7, seed=3)


def test_flatten_and_mean_shapes_batched():
    net = _net()
    flat = TorchHookEmbedder(net, "0", _pre, reduce="flatten", batch_size=3)
    assert flat.dim is None  # known after the first batch
    X = flat.embed(OBS)
    assert X.shape == (7, 4 * 16 * 16) and X.dtype == np.float32 and flat.dim == 4 * 16 * 16
    mean = TorchHookEmbedder(net, "0", _pre, reduce="mean", batch_size=3)
    M = mean.embed(OBS)
    assert M.shape == (7, 4)
    np.testing.assert_allclose(M, X.reshape(7, 4, 16 * 16).mean(axis=2), rtol=1e-5, atol=1e-6)
    # batching does not change the result
    np.testing.assert_allclose(TorchHookEmbedder(net, "0", _pre, batch_size=7).embed(OBS), X, rtol=1e-5, atol=1e-6)


def test_matches_the_layer_output_and_is_deterministic():
    net = _net()
    emb = TorchHookEmbedder(net, "3", _pre, reduce="none", batch_size=4)
    X1, X2 = emb.embed(OBS), emb.embed(OBS)
    np.testing.assert_array_equal(X1, X2)  # eval(): dropout is off, so repeated calls agree
    with torch.no_grad():
        ref = net[:4](_pre(OBS)).numpy()
    np.testing.assert_allclose(X1, ref, rtol=1e-5, atol=1e-6)
    assert not net.training


class _Tokens(nn.Module):
    """Returns a tuple like many transformer blocks: (tokens (B, T, C), attention)."""

    def __init__(self):
        super().__init__()
        self.proj = nn.Linear(3, 5)

    def forward(self, x):  # x: (B, T, 3)
        return self.proj(x), torch.ones(1)


class _Policy(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(1)
        self.encoder = _Tokens()
        self.head = nn.Linear(5, 2)
        self.head_runs = 0

    def forward(self, x, scale=1.0):
        tokens, _ = self.encoder(x * scale)
        self.head_runs += 1
        return self.head(tokens)


def _tokens_pre(observations):
    return {"x": torch.stack([torch.from_numpy(o.images["wrist"][0, :4].astype(np.float32)) for o in observations]),
            "scale": 2.0}  # dict -> module(**inputs); (B, 4 tokens, 3)


def test_tuple_outputs_cls_mean_and_early_stop():
    pol = _Policy()
    cls = TorchHookEmbedder(pol, "encoder", _tokens_pre, reduce="cls")
    C = cls.embed(OBS)
    assert C.shape == (7, 5) and pol.head_runs == 0  # stopped once the layer ran: the head never ran
    with torch.no_grad():
        x = _tokens_pre(OBS)
        tokens = pol.encoder.proj(x["x"] * 2.0)
    np.testing.assert_allclose(C, tokens[:, 0].numpy(), rtol=1e-5, atol=1e-5)
    mean = TorchHookEmbedder(pol, "encoder", _tokens_pre, reduce="mean", stop_early=False)
    np.testing.assert_allclose(mean.embed(OBS), tokens.mean(dim=1).numpy(), rtol=1e-5, atol=1e-5)
    assert pol.head_runs == 1
    flat = TorchHookEmbedder(pol, "encoder.proj", _tokens_pre)
    assert flat.embed(OBS).shape == (7, 4 * 5)


def test_bad_layer_name_lists_close_names():
    with pytest.raises(BackendError) as e:
        TorchHookEmbedder(_Policy(), "encoder.prj", _tokens_pre)
    msg = str(e.value)
    assert "'encoder.prj'" in msg and "encoder.proj" in msg and "close names" in msg
    with pytest.raises(BackendError, match="its submodules: 0, 1, 2"):
        TorchHookEmbedder(_net(), "zzzzzz", _pre)


def test_bad_arguments():
    with pytest.raises(BackendError, match="reduce"):
        TorchHookEmbedder(_net(), "0", _pre, reduce="max")
    with pytest.raises(BackendError, match="batch_size"):
        TorchHookEmbedder(_net(), "0", _pre, batch_size=0)
    with pytest.raises(BackendError, match="nn.Module"):
        TorchHookEmbedder(42, "0", _pre)
    with pytest.raises(BackendError, match="no method 'encode'"):
        TorchHookEmbedder(_net(), "0", _pre, method="encode")
    with pytest.raises(BackendError, match="reduce='cls' needs"):
        TorchHookEmbedder(_net(), "0", _pre, reduce="cls").embed(OBS[:2])
    with pytest.raises(BackendError, match="reduce='none' needs"):
        TorchHookEmbedder(_net(), "0", _pre, reduce="none").embed(OBS[:2])


def test_config_changes_with_the_weights_not_with_dim():
    net = _net()
    emb = TorchHookEmbedder(net, "0", _pre)
    before = emb.config()
    emb.embed(OBS[:2])
    assert emb.config() == before and "dim" not in before
    other = _net()
    with torch.no_grad():
        other[0].weight[0, 0, 0, 0] += 1.0
    assert TorchHookEmbedder(other, "0", _pre).config()["weights"] != before["weights"]
    assert TorchHookEmbedder(_net(), "0", _pre).config() == before


def test_registered_and_built_from_dotted_paths(monkeypatch):
    mod = types.ModuleType("user_policy_for_test")
    mod.load = _net
    mod.preprocess = _pre
    monkeypatch.setitem(sys.modules, "user_policy_for_test", mod)
    emb = EMBEDDERS.create("torch-hook", module="user_policy_for_test:load", layer="3",
                           preprocess="user_policy_for_test:preprocess", reduce="none", batch_size=2)
    assert isinstance(emb, TorchHookEmbedder) and emb.embed(OBS).shape == (7, 10)
    assert emb.config()["module"] == "user_policy_for_test:load"
    with pytest.raises(BackendError, match="cannot import module 'user_policy_for_test:nope'"):
        EMBEDDERS.create("torch-hook", module="user_policy_for_test:nope", layer="3", preprocess=_pre)


TINY_POLICY = '''
import torch
from torch import nn


def make():
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(3, 2, 3, padding=1), nn.ReLU(), nn.AdaptiveAvgPool2d(2), nn.Flatten(),
                         nn.Linear(8, 2))


def preprocess(observations):
    x = torch.stack([torch.from_numpy(o.images["overhead"]) for o in observations])  # (B, H, W, 3)
    return x.permute(0, 3, 1, 2).float() / 255.0
'''


def test_torch_hook_policy_in_a_run_config(tmp_path, monkeypatch):
    from pipeline_doubles import make_sets, register_doubles, write_config
    from roboart.core.config import RunConfig
    from roboart.core.pipeline import Pipeline
    from roboart.core.runstore import RunStore

    register_doubles()
    (tmp_path / "tiny_policy_for_run.py").write_text(TINY_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    sets = make_sets(tmp_path / "sets", n_nom=12, n_val=8)
    pol = ('[[policies]]\nname = "mine"\nembedder = "torch-hook"\nparams = { module = "tiny_policy_for_run:make", '
           'preprocess = "tiny_policy_for_run:preprocess", layer = "3", batch_size = 4 }\n')
    cfg = RunConfig.load(write_config(tmp_path, sets, n_per_factor=4, policies=pol))
    first = Pipeline(cfg, RunStore.open(tmp_path / "run"), quiet=True, audit=False)
    pred = first.run()["mine"]
    assert set(pred["factors"]) == {"light_red", "mat_blue"}
    _, X = first.store.embeddings("mine", "nominal")
    assert X.shape == (12, 8)  # the flattened 2x2x2 pooled feature map
    again = Pipeline(cfg, RunStore.open(tmp_path / "run"), quiet=True, audit=False)
    assert again.run()["mine"] == pred
    assert again.stats["embed_calls"] == 0 and again.stats["embed_cache_hits"] == 4  # same weights hash, same key

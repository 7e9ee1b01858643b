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
    from roboart.core.run import Run
    from roboart.core.runstore import RunStore

    register_doubles()
    (tmp_path / "tiny_policy_for_run.py").write_text(TINY_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    sets = make_sets(tmp_path / "sets", n_nom=12, n_val=8)
    pol = ('[[policies]]\nname = "mine"\nembedder = "torch-hook"\nparams = { module = "tiny_policy_for_run:make", '
           'preprocess = "tiny_policy_for_run:preprocess", layer = "3", batch_size = 4 }\n')
    cfg = RunConfig.load(write_config(tmp_path, sets, n_per_factor=4, policies=pol))
    first = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True, audit=False)
    pred = first.run()["mine"]
    assert set(pred["factors"]) == {"light_red", "mat_blue"}
    _, X = first.store.embeddings("mine", "nominal")
    assert X.shape == (12, 8)  # the flattened 2x2x2 pooled feature map
    again = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True, audit=False)
    assert again.run()["mine"] == pred
    assert again.stats["embed_calls"] == 0 and again.stats["embed_cache_hits"] == 4  # same weights hash, same key


def _build(width, *, seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Conv2d(3, width, 3, padding=1), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten())


def _broken(*_a, **_k):
    raise FileNotFoundError("no config.json in /ckpt")


def test_a_factory_with_arguments(monkeypatch):
    mod = types.ModuleType("user_loader_for_test")
    mod.build, mod.broken, mod.preprocess, mod.not_a_module = _build, _broken, _pre, lambda: 42
    monkeypatch.setitem(sys.modules, "user_loader_for_test", mod)
    kw = dict(layer="3", preprocess="user_loader_for_test:preprocess", reduce="none")
    emb = EMBEDDERS.create("torch-hook", factory="user_loader_for_test:build", factory_args=[6],
                           factory_kwargs={"seed": 2}, **kw)
    X = emb.embed(OBS)
    with torch.no_grad():
        np.testing.assert_allclose(X, _build(6, seed=2)(_pre(OBS)).numpy(), rtol=1e-5, atol=1e-6)
    cfg = emb.config()
    assert cfg["module"] == "user_loader_for_test:build" and cfg["factory_args"] == [6]
    assert cfg["factory_kwargs"] == {"seed": 2}
    assert EMBEDDERS.create("torch-hook", factory="user_loader_for_test:build", factory_args=[6],
                            factory_kwargs={"seed": 3}, **kw).config() != cfg  # other weights, other key
    # the fields added later stay out of a plain module's config: its cache keys are unchanged
    assert set(TorchHookEmbedder(_net(), "0", _pre).config()) == {"name", "module", "weights", "layer", "reduce",
                                                                  "preprocess", "method"}
    with pytest.raises(BackendError, match=r"factory 'user_loader_for_test:broken' failed \(FileNotFoundError: "
                                           r"no config.json in /ckpt\)"):
        EMBEDDERS.create("torch-hook", factory="user_loader_for_test:broken", factory_args=["/ckpt"], **kw)
    with pytest.raises(BackendError, match="factory must give a torch.nn.Module"):
        EMBEDDERS.create("torch-hook", factory="user_loader_for_test:not_a_module", **kw)
    with pytest.raises(BackendError, match="cannot import factory 'no_such_package_x:Policy.from_pretrained'"):
        EMBEDDERS.create("torch-hook", factory="no_such_package_x:Policy.from_pretrained", **kw)


def test_field_errors_name_the_field():
    with pytest.raises(BackendError, match="exactly one of 'module' .* and 'factory'"):
        TorchHookEmbedder(_net(), "0", _pre, factory=_build)
    with pytest.raises(BackendError, match="exactly one of 'module'"):
        TorchHookEmbedder(layer="0", preprocess=_pre)
    with pytest.raises(BackendError, match="field 'factory_args' needs 'factory'"):
        TorchHookEmbedder(_net(), "0", _pre, factory_args=["x"])
    with pytest.raises(BackendError, match="field 'factory_args' must be a list"):
        TorchHookEmbedder(factory=_build, factory_args="x", layer="0", preprocess=_pre)
    with pytest.raises(BackendError, match="field 'factory_kwargs' must be a table"):
        TorchHookEmbedder(factory=_build, factory_args=[2], factory_kwargs=[1], layer="0", preprocess=_pre)
    with pytest.raises(BackendError, match="torch-hook' needs the parameter 'layer'"):  # checked before any work
        EMBEDDERS.check("torch-hook", {"module": "x:y", "preprocess": "x:z"})
    with pytest.raises(BackendError, match="field 'layer'"):
        TorchHookEmbedder(_net(), preprocess=_pre)
    with pytest.raises(BackendError, match="field 'preprocess' is required"):
        TorchHookEmbedder(_net(), "0")
    with pytest.raises(BackendError, match="field 'capture' must be one of output, input or input:NAME"):
        TorchHookEmbedder(_net(), "0", _pre, capture="inputs")
    with pytest.raises(BackendError, match="field 'batch_dim'"):
        TorchHookEmbedder(_net(), "0", _pre, batch_dim=-1)
    with pytest.raises(BackendError, match="field 'preprocess_kwargs' must be a table"):
        TorchHookEmbedder(_net(), "0", _pre, preprocess_kwargs=[1])
    with pytest.raises(BackendError, match=r"no method 'clear' \(field 'reset'\)"):
        TorchHookEmbedder(_net(), "0", _pre, reset="clear")


class _Pre:
    """A preprocess factory with a config(): its dict enters the embedder's."""

    def __init__(self, scale):
        self.scale = scale

    def __call__(self, observations):
        return _pre(observations) * self.scale

    def config(self):
        return {"scale": self.scale}


class _Wrapper(nn.Module):
    def __init__(self):
        super().__init__()
        self.body = _Policy()


def test_preprocess_kwargs_input_capture_batch_dim_and_dotted_methods():
    net = _net()
    emb = TorchHookEmbedder(net, "3", _Pre, preprocess_kwargs={"scale": 2.0}, reduce="none")
    with torch.no_grad():
        np.testing.assert_allclose(emb.embed(OBS), net[:4](_pre(OBS) * 2.0).numpy(), rtol=1e-5, atol=1e-5)
    cfg = emb.config()
    assert cfg["preprocess_kwargs"] == {"scale": 2.0} and cfg["preprocess_config"] == {"scale": 2.0}
    # the input of layer 3 is the output of layer 2
    inp = TorchHookEmbedder(net, "3", _pre, capture="input", reduce="none").embed(OBS)
    np.testing.assert_allclose(inp, TorchHookEmbedder(net, "2", _pre, reduce="none").embed(OBS), rtol=1e-6)
    # batch_dim: a (B, C, H, W) map read with batch_dim=1 is (C, B, H, W) -> wrong batch size, one line
    with pytest.raises(BackendError, match=r"expected the batch \(7\) on axis 1 \(batch_dim\)"):
        TorchHookEmbedder(net, "0", _pre, batch_dim=1).embed(OBS)
    # a dotted method: an attribute's method, hooked inside it
    wrapped = _Wrapper()
    got = TorchHookEmbedder(wrapped, "body.encoder", _tokens_pre, method="body.forward", reduce="cls").embed(OBS)
    np.testing.assert_allclose(got, TorchHookEmbedder(wrapped.body, "encoder", _tokens_pre, reduce="cls").embed(OBS))
    assert wrapped.body.head_runs == 0


class _Denoiser(nn.Module):
    def forward(self, sample, timestep, global_cond=None):
        return sample + global_cond.mean()


class _DiffusionLike(nn.Module):
    """A head called with its conditioning as a keyword (or positionally): capture="input:global_cond"."""

    def __init__(self, positional=False):
        super().__init__()
        torch.manual_seed(4)
        self.enc = nn.Sequential(nn.Flatten(), nn.Linear(3 * 16 * 16, 6))
        self.unet = _Denoiser()
        self.positional = positional

    def forward(self, x):
        cond = self.enc(x)
        noise = torch.zeros(x.shape[0], 2)
        return self.unet(noise, 0, cond) if self.positional else self.unet(noise, 0, global_cond=cond)


def test_capture_a_named_input():
    want = TorchHookEmbedder(_DiffusionLike(), "enc", _pre, reduce="none").embed(OBS)
    for positional in (False, True):
        got = TorchHookEmbedder(_DiffusionLike(positional), "unet", _pre, capture="input:global_cond",
                                reduce="none").embed(OBS)
        np.testing.assert_allclose(got, want, rtol=1e-6)
    assert TorchHookEmbedder(_DiffusionLike(), "unet", _pre, capture="input:global_cond").config()["capture"] == \
        "input:global_cond"
    with pytest.raises(BackendError, match=r"layer 'unet' \(_Denoiser\) has no argument 'cond'; its forward takes "
                                           r"sample, timestep, global_cond"):
        TorchHookEmbedder(_DiffusionLike(), "unet", _pre, capture="input:cond")
    for bad in ("input:", "output:x", "inputs"):
        with pytest.raises(BackendError, match="field 'capture'"):
            TorchHookEmbedder(_DiffusionLike(), "unet", _pre, capture=bad)

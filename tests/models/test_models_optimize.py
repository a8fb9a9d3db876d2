"""optimize_for_inference: a new module, the same maps (≤ 1e-4), BN folded, dropout gone."""

from __future__ import annotations

import warnings

import pytest
import torch
from model_helpers import assert_maps_close, build, randomize_batchnorm
from torch import nn

from egagrasp import models
from egagrasp.models import GraspMaps, GraspNet, optimize_for_inference
from egagrasp.models.optimize import FusedConv


def _snapshot(net: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in net.state_dict().items()}


@pytest.mark.parametrize("name", models.available())
def test_optimized_matches_original_and_leaves_it_untouched(name):
    net = randomize_batchnorm(build(name)).eval()
    before = _snapshot(net)
    n_modules = len(list(net.modules()))
    x = torch.randn(1, 4, 96, 96)
    opt = optimize_for_inference(net, example_input=x)
    # a new module; the input model is unchanged (weights, structure, mode)
    assert opt is not net and isinstance(opt, GraspNet)
    assert not any(p is q for p in opt.parameters() for q in net.parameters())
    after = net.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert len(list(net.modules())) == n_modules
    assert not net.training
    # BN folded, dropout removed, convs fused
    assert not any(isinstance(m, (nn.BatchNorm2d, nn.Dropout)) for m in opt.modules())
    assert any(isinstance(m, FusedConv) for m in opt.modules())
    with torch.no_grad():
        want = net(x)
        got = opt(x)
        assert type(got) is GraspMaps
        assert_maps_close(want, got)
        # another size than the traced one (shapes are not baked in)
        x2 = torch.randn(2, 4, 64, 32)
        assert_maps_close(net(x2), opt(x2))
    assert all(m.is_contiguous() for m in got)


def test_optimized_eganet_at_224_and_without_channels_last():
    net = randomize_batchnorm(build("eganet")).eval()
    x = torch.randn(1, 4, 224, 224)
    with torch.no_grad():
        want = net(x)
        assert_maps_close(want, optimize_for_inference(net)(x))
        assert_maps_close(want, optimize_for_inference(net, channels_last=False,
                                                      split_concat=False)(x))


def test_optimized_model_keeps_input_checks_and_config():
    net = build("grconvnet")
    opt = optimize_for_inference(net)
    assert opt.model_config == net.model_config
    assert (opt.in_channels, opt.size_multiple, opt.min_size) == (4, 4, 8)
    with pytest.raises(ValueError, match="got 1"):
        opt(torch.randn(1, 1, 64, 64))
    with pytest.raises(ValueError, match="66×64"):
        opt(torch.randn(1, 4, 66, 64))


def test_training_mode_model_is_copied_in_eval_mode():
    net = build("ggcnn2")
    net.train()
    opt = optimize_for_inference(net)
    assert net.training and not opt.training


def test_split_concat_removes_the_decoder_concatenations():
    net = build("eganet", base_channels=8).eval()
    opt = optimize_for_inference(net, example_input=torch.randn(1, 4, 64, 64))
    code = opt.body.code
    assert "torch.cat" not in code
    opt_cat = optimize_for_inference(net, split_concat=False)
    assert "torch.cat" in opt_cat.body.code


def test_compile_failure_falls_back_to_eager(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(torch, "compile", broken)
    net = build("ggcnn2").eval()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        opt = optimize_for_inference(net, compile=True)
    assert any("torch.compile failed" in str(w.message) for w in caught)
    x = torch.randn(1, 4, 32, 32)
    with torch.no_grad():
        assert_maps_close(net(x), opt(x))


def test_rejects_non_graspnet():
    with pytest.raises(TypeError, match="GraspNet"):
        optimize_for_inference(nn.Conv2d(1, 1, 1))


@pytest.mark.parametrize("c_in, c_out, side, other_shape", [
    (8, 16, 12, (1, 16, 12, 12)),  # a residual of the output's shape: fused
    (4, 8, 6, (1, 8, 1, 1)),  # a bias-like broadcast add: must not be fused wrongly
], ids=["same-shape add", "broadcast add"])
def test_fused_conv_matches_conv_relu_add_on_mkldnn_and_plain_paths(c_in, c_out, side,
                                                                    other_shape):
    torch.manual_seed(0)
    conv = nn.Conv2d(c_in, c_out, 3, padding=1)
    fc = FusedConv(conv, act="relu")
    x = torch.randn(1, c_in, side, side)
    other = torch.randn(*other_shape)
    with torch.no_grad():
        reference = torch.relu(conv(x) + other)
        fast = fc(x, other)
        fc.use_mkldnn = False
        slow = fc(x, other)
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fast, slow, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(slow, reference, rtol=1e-5, atol=1e-5)


def test_packed_weight_cache_follows_weight_updates_and_copies():
    import copy

    opt = optimize_for_inference(build("ggcnn2"))
    x = torch.randn(1, 4, 32, 32)
    with torch.no_grad():
        a = opt(x).quality
        twin = copy.deepcopy(opt)
        torch.testing.assert_close(twin(x).quality, a)
        for m in opt.modules():
            if isinstance(m, FusedConv):
                m.weight.mul_(0.5)
        assert not torch.allclose(opt(x).quality, a)
        torch.testing.assert_close(twin(x).quality, a)  # the copy kept its own weights


class _Untraceable(GraspNet):
    in_channels = 4

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(4, 4, 1)

    def _forward(self, x):
        y = self.conv(x)
        if y.sum() > 0:  # data-dependent branch: torch.fx cannot trace it
            y = -y
        return GraspMaps(*y.split(1, dim=1))


def test_untraceable_model_falls_back_to_a_copy():
    net = _Untraceable()
    with pytest.warns(RuntimeWarning, match="cannot be traced"):
        opt = optimize_for_inference(net, example_input=torch.randn(1, 4, 8, 8))
    assert opt is not net and not opt.training
    x = torch.randn(1, 4, 8, 8)
    with torch.no_grad():
        assert_maps_close(net(x), opt(x))


@pytest.mark.parametrize("name", ["ggcnn2", "eganet"])
def test_optimize_inside_inference_mode_runs_in_and_out_of_it(name):
    # the way users write inference code: everything under torch.inference_mode()
    net = randomize_batchnorm(build(name)).eval()
    x = torch.randn(1, 4, 64, 64)
    with torch.no_grad():
        want = net(x)
    with torch.inference_mode():
        opt = optimize_for_inference(net)
        assert_maps_close(want, opt(x))
        assert_maps_close(want, opt(x))  # second call: the packed-weight cache is hit
    assert not any(p.is_inference() for p in opt.parameters())
    with torch.no_grad():
        assert_maps_close(want, opt(x))
    assert_maps_close(want, opt(x))  # grad mode on, weights need no grad: still the same maps


def test_optimize_outside_inference_mode_runs_inside_it():
    net = randomize_batchnorm(build("ggcnn2")).eval()
    x = torch.randn(1, 4, 64, 64)
    opt = optimize_for_inference(net)
    with torch.no_grad():
        want = net(x)
    with torch.inference_mode():
        assert_maps_close(want, opt(x))


def test_model_built_in_inference_mode_can_be_optimized():
    with torch.inference_mode():
        net = randomize_batchnorm(build("ggcnn2")).eval()
        assert all(p.is_inference() for p in net.parameters())
        x = torch.randn(1, 4, 48, 48)
        want = net(x)
        opt = optimize_for_inference(net)
        assert_maps_close(want, opt(x))


def test_fused_conv_with_inference_tensor_weights():
    # the packed-weight cache key must not read the version counter of an inference tensor
    torch.manual_seed(0)
    with torch.inference_mode():
        conv = nn.Conv2d(8, 16, 3, padding=1)
        fc = FusedConv(conv, act="relu")
        assert fc.weight.is_inference()
        x = torch.randn(1, 8, 12, 12)
        torch.testing.assert_close(fc(x), torch.relu(conv(x)), rtol=1e-5, atol=1e-5)

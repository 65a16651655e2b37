"""hypliloc.model.speedups: trimmed convolutions and the channels-last trunk compute the plain ResNet's function;
they, the batch-norm folding and the kernel caching are applied when asked (use_fast_kernels, fold_batch_norms,
fuse_for_inference), never by building the network; folding happens once and training unfolds."""

import copy
import itertools

import pytest
import torch
import torch.nn.functional as F

from hypliloc.model import build_model, speedups
from hypliloc.model.resnet import BasicBlock, ResNet, resnet18
from hypliloc.model.pointnet2 import SharedMLP
from hypliloc.model.speedups import ChannelsLastConv2d, TrimmedConv2d, live_taps


# -- TrimmedConv2d: the kernel taps that only meet the zero padding are left out --------------------------------


def _live_by_definition(size, kernel, stride, padding, dilation):
    out = (size + 2 * padding - dilation * (kernel - 1) - 1) // stride + 1
    return [r for r in range(kernel) if any(0 <= o * stride - padding + r * dilation < size for o in range(out))]


def test_live_taps_matches_the_definition_and_keeps_the_outputs():
    trimmed = 0
    for size, kernel, stride, padding, dilation in itertools.product(
        range(1, 8), range(1, 6), range(1, 4), range(0, 4), range(1, 3)
    ):
        if (size + 2 * padding - dilation * (kernel - 1) - 1) // stride + 1 < 1:
            continue
        taps = live_taps(size, kernel, stride, padding, dilation)
        live = _live_by_definition(size, kernel, stride, padding, dilation)
        if taps is None:
            continue
        trimmed += 1
        first, stop, new_padding = taps
        assert (first, stop - 1) == (live[0], live[-1])
        x = torch.randn(1, 2, size, 3, dtype=torch.float64)
        w = torch.randn(3, 2, kernel, 1, dtype=torch.float64)
        full = F.conv2d(x, w, stride=(stride, 1), padding=(padding, 0), dilation=(dilation, 1))
        cut = F.conv2d(x, w[:, :, first:stop], stride=(stride, 1), padding=(new_padding, 0), dilation=(dilation, 1))
        torch.testing.assert_close(cut, full, rtol=1e-12, atol=1e-12)
    assert trimmed >= 50
    assert live_taps(1, 3, 1, 1, 1) == (1, 2, 0)  # 1-row map: the middle row only
    assert live_taps(2, 3, 2, 1, 1) == (1, 3, 0)  # ResNet layer4's first conv on 2 x 45: the lower two rows
    assert live_taps(23, 3, 1, 1, 1) is None and live_taps(2, 3, 1, 1, 1) is None


def _pair(in_ch=6, out_ch=5, stride=1, dtype=torch.float32):
    torch.manual_seed(0)
    plain = torch.nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=True).to(dtype)
    trimmed = TrimmedConv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=True).to(dtype)
    trimmed.load_state_dict(plain.state_dict())
    return plain, trimmed


@pytest.mark.parametrize("dtype, tol", [(torch.float32, 1e-6), (torch.float64, 1e-13)])
@pytest.mark.parametrize("shape, stride", [((1, 23), 1), ((23, 1), 1), ((1, 1), 1), ((2, 45), 2), ((5, 7), 1)])
def test_trimmed_conv_equals_conv_with_gradients(shape, stride, dtype, tol):
    plain, trimmed = _pair(stride=stride, dtype=dtype)
    x = torch.randn(2, 6, *shape, dtype=dtype, requires_grad=True)
    y_plain, y_trim = plain(x), trimmed(x)
    torch.testing.assert_close(y_trim, y_plain, rtol=tol, atol=tol)
    g = torch.randn_like(y_plain)
    grads_plain = torch.autograd.grad(y_plain, (x, plain.weight, plain.bias), g)
    grads_trim = torch.autograd.grad(y_trim, (x, trimmed.weight, trimmed.bias), g)
    for a, b in zip(grads_trim, grads_plain):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol)
    with torch.inference_mode():
        torch.testing.assert_close(trimmed(x), plain(x), rtol=tol, atol=tol)


def test_trimmed_conv_inference_copy_follows_the_weight():
    plain, trimmed = _pair()
    speedups.freeze(trimmed)
    x = torch.randn(1, 6, 1, 23)
    with torch.inference_mode():
        first = trimmed(x)
        kernel = trimmed._trimmed[2]
        assert kernel.shape == (5, 6, 1, 3) and kernel.is_contiguous()
        torch.testing.assert_close(trimmed(x), first)
        assert trimmed._trimmed[2] is kernel  # reused while the weight is unchanged
    with torch.no_grad():  # an in-place update (optimiser step, load_state_dict) bumps the version counter
        trimmed.weight.mul_(2.0)
        plain.weight.mul_(2.0)
    with torch.inference_mode():
        torch.testing.assert_close(trimmed(x), plain(x), rtol=1e-6, atol=1e-6)
    trimmed.load_state_dict({"weight": plain.weight * 0.5, "bias": plain.bias})  # back to the first weights
    with torch.no_grad():
        torch.testing.assert_close(trimmed(x), first, rtol=1e-6, atol=1e-6)
    # a copy made in inference mode is never saved for backward: training after inference still works
    _, trimmed = _pair()
    speedups.freeze(trimmed)
    xg = x.clone().requires_grad_()
    trimmed.weight.requires_grad_(False)
    with torch.inference_mode():
        trimmed(x)
    trimmed(xg).sum().backward()
    assert xg.grad is not None


def test_trimmed_conv_under_bf16_autocast_and_channels_last():
    plain, trimmed = _pair(in_ch=16, out_ch=8)
    plain, trimmed = plain.to(memory_format=torch.channels_last), trimmed.to(memory_format=torch.channels_last)
    speedups.freeze(trimmed)
    x = torch.randn(1, 16, 1, 23).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        y_plain, y_trim = plain(x), trimmed(x)
        assert trimmed._trimmed[2].dtype == torch.bfloat16
    assert y_trim.dtype == y_plain.dtype == torch.bfloat16
    torch.testing.assert_close(y_trim.float(), y_plain.float(), rtol=1e-2, atol=1e-2)
    with torch.inference_mode():  # autocast off again: a float32 copy
        torch.testing.assert_close(trimmed(x), plain(x), rtol=1e-6, atol=1e-6)


def test_only_a_frozen_layer_caches_and_train_unfreezes_it():
    _, trimmed = _pair()
    x = torch.randn(1, 6, 1, 23)
    with torch.inference_mode():
        trimmed(x)
    assert trimmed._trimmed is None  # not frozen: sliced on every call
    speedups.freeze(trimmed.eval())
    with torch.inference_mode():
        trimmed(x)
    assert trimmed._trimmed is not None
    trimmed.eval()  # eval() keeps the layer frozen
    assert trimmed._frozen and trimmed._trimmed is not None
    trimmed.train()
    assert not trimmed._frozen and trimmed._trimmed is None
    with torch.inference_mode():
        trimmed(x)
    assert trimmed._trimmed is None


def test_validation_between_fused_optimiser_steps_sees_every_step():
    """The training loop's optimiser (make_optimizer: Adam with fused=True) updates the weights in place without
    bumping their version counter, so a kernel cached at one validation would outlive the next steps. After
    every step, the network's output under no_grad in eval mode (as the loop validates) equals that of a fresh
    network loaded with the same weights; ``freeze`` (evaluate, bench) on top of that caches, and its output
    equals the fresh network's too."""
    from hypliloc.config import get_preset
    from hypliloc.train import make_optimizer

    torch.manual_seed(0)
    net = speedups.use_fast_kernels(ResNet((1, 1, 1, 1), in_channels=1, width=8))
    opt = make_optimizer(net.parameters(), get_preset("tiny"))
    x = torch.randn(2, 1, 17, 45)
    for _ in range(3):
        net.train()
        opt.zero_grad()
        net(x).square().mean().backward()
        opt.step()
        net.eval()
        fresh = speedups.use_fast_kernels(ResNet((1, 1, 1, 1), in_channels=1, width=8))
        fresh.load_state_dict(net.state_dict())
        fresh.eval()
        with torch.no_grad():
            torch.testing.assert_close(net(x), fresh(x), rtol=0, atol=0)
    speedups.freeze(net)
    with torch.no_grad():
        y = net(x)
        assert any(m._trimmed is not None for m in net.modules() if isinstance(m, TrimmedConv2d))
        torch.testing.assert_close(net(x), y, rtol=0, atol=0)
        torch.testing.assert_close(y, fresh(x), rtol=1e-6, atol=1e-6)


def test_resnet_state_dict_keys_are_those_of_plain_convolutions():
    net = speedups.use_fast_kernels(resnet18(in_channels=1, width=4))
    assert isinstance(net.layer4[1].conv2, TrimmedConv2d)
    keys = set(net.state_dict())
    assert {"layer4.1.conv2.weight", "layer1.0.conv1.weight", "conv1.weight"} <= keys
    assert not any("_trimmed" in k for k in keys)
    block = BasicBlock(4, 4)
    plain = {"conv1.weight", "conv2.weight"} | {f"bn{i}.{s}" for i in (1, 2) for s in
                                                ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")}
    assert set(block.state_dict()) == plain


def test_resnet_inference_path_equals_the_autograd_path():
    # inference: trimmed kernels cached; with autograd: sliced kernels (both in channels-last layout)
    torch.manual_seed(0)
    net = speedups.freeze(speedups.use_fast_kernels(resnet18(in_channels=1, width=8)).eval())
    x = torch.randn(2, 1, 32, 720)
    with torch.inference_mode():
        fast = net(x)
    slow = net(x.requires_grad_())
    assert fast.shape == (2, 64, 1, 23)
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-5, atol=1e-5)


def test_trimmed_block_compiles_fullgraph():
    torch.manual_seed(0)
    block = speedups.use_fast_kernels(BasicBlock(8, 8)).eval()
    x = torch.randn(1, 8, 1, 23)
    compiled = torch.compile(block, fullgraph=True, backend="aot_eager")
    with torch.no_grad():
        torch.testing.assert_close(compiled(x), block(x))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("shape", [(32, 360), (17, 45), (2, 64), (1, 33)])
def test_applied_speedups_compute_the_plain_resnet(shape, dtype):
    """The same weights give the same outputs and gradients, in training and at inference.

    Each is compared with the plain network computed in float64 from the same weights and input. In float64 the
    sped-up network is within 1e-10 of that reference's scale (for a gradient, of the largest gradient): the same
    function. In float32 (the kernels training runs) its error is at most 200 float32 epsilons of the scale, or
    twice the plain float32 network's own error where that is larger: the channels-last kernels and the trimmed
    sums round in another order, and batch norm over two samples in training mode magnifies it. The largest errors
    are in the stem's weight gradient, a sum over every output position (2 x 9 x 23 = 414 terms per weight at
    input 17 x 45), which float32 carries to about N epsilons of the terms' size in the worst case: measured at one
    thread, 119 epsilons for the sped-up network under the AVX2 kernels (the plain one 57) and 92 for each under
    the AVX-512 ones. (The two float32 networks are not compared with each other: their difference is up to the
    sum of their errors.)"""
    torch.manual_seed(0)
    plain = ResNet((1, 1, 1, 1), in_channels=1, width=8).to(dtype)
    fast = speedups.use_fast_kernels(copy.deepcopy(plain))
    exact = copy.deepcopy(plain).double()
    assert set(fast.state_dict()) == set(plain.state_dict())
    assert type(fast) is ResNet and type(fast.conv1) is ChannelsLastConv2d
    assert type(fast.layer4[0].conv1) is TrimmedConv2d and type(fast.layer4[0].downsample[0]) is torch.nn.Conv2d
    assert fast.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    assert type(plain) is ResNet and type(plain.layer4[0].conv1) is torch.nn.Conv2d
    assert plain.conv1.weight.is_contiguous()

    def close(fast_value, plain_value, reference, scale, what):
        err_fast = float((fast_value.detach().double() - reference.detach()).abs().max())
        if dtype == torch.float64:
            bound = 1e-10 * scale
        else:
            err_plain = float((plain_value.detach().double() - reference.detach()).abs().max())
            bound = max(2 * err_plain, 200 * torch.finfo(torch.float32).eps * scale)
        assert err_fast <= bound, f"{what}: error {err_fast:.3g} against float64, bound {bound:.3g} (scale {scale:.3g})"

    x = torch.randn(2, 1, *shape, dtype=dtype)
    y_plain, y_fast, y_exact = plain(x), fast(x), exact(x.double())
    close(y_fast, y_plain, y_exact, float(y_exact.detach().abs().max()), "output")
    for net, y in ((plain, y_plain), (fast, y_fast), (exact, y_exact)):
        y.square().sum().backward()
    grad_scale = max(float(p.grad.abs().max()) for p in exact.parameters())
    for (name, a), b, ref in zip(fast.named_parameters(), plain.parameters(), exact.parameters()):
        close(a.grad, b.grad, ref.grad, grad_scale, f"gradient of {name}")
    for net in (plain, fast, exact):
        net.eval()
    with torch.inference_mode():
        y = exact(x.double())
        close(fast(x), plain(x), y, float(y.abs().max()), "inference output")
    # the state dict of one loads into the other, either way, keeping each one's layout
    fast.load_state_dict(plain.state_dict())
    plain.load_state_dict(fast.state_dict())
    assert fast.conv1.weight.is_contiguous(memory_format=torch.channels_last) and plain.conv1.weight.is_contiguous()
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        fast(torch.randn(1, *shape, dtype=dtype))


def test_building_the_network_changes_no_module_type_and_the_call_shares_the_parameters():
    model = build_model("tiny")
    types = {name: type(m) for name, m in model.named_modules()}
    assert types["backbones.sph.resnet"] is ResNet and types["backbones.sph.resnet.conv1"] is torch.nn.Conv2d
    blocks = [name for name, t in types.items() if t is BasicBlock]
    assert blocks and all(types[f"{b}.conv1"] is types[f"{b}.conv2"] is torch.nn.Conv2d for b in blocks)
    assert not any(t in (TrimmedConv2d, ChannelsLastConv2d) for t in types.values())
    assert model.backbones["sph"].resnet.conv1.weight.is_contiguous()

    params = dict(model.named_parameters())
    state = {k: v.clone() for k, v in model.state_dict().items()}
    rng = torch.get_rng_state()
    assert model.use_fast_kernels() is model
    assert torch.equal(torch.get_rng_state(), rng)  # no draw: seeded runs go on as before
    assert all(isinstance(model.get_submodule(f"{b}.conv1"), TrimmedConv2d) for b in blocks)
    assert type(model.backbones["sph"].resnet) is ResNet  # the trunk keeps its class, its stem converts the layout
    assert type(model.backbones["sph"].resnet.conv1) is ChannelsLastConv2d
    assert model.backbones["sph"].resnet.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    after = dict(model.named_parameters())
    assert after.keys() == params.keys() and all(after[k] is params[k] for k in params)  # an optimiser keeps them
    assert model.state_dict().keys() == state.keys()
    assert all(torch.equal(model.state_dict()[k], v) for k, v in state.items())
    again = {name: type(m) for name, m in model.use_fast_kernels().named_modules()}
    assert again == {name: type(m) for name, m in model.named_modules()}  # a second call changes nothing
    plain = ResNet((1, 1, 1, 1), in_channels=1, width=16)
    model.backbones["sph"].resnet.load_state_dict(plain.state_dict())  # a plain trunk's weights fit


def test_use_fast_kernels_is_trimmed_kernels_and_channels_last_trunks():
    trimmed = speedups.trim_kernels(build_model("tiny"))
    trunk = trimmed.backbones["sph"].resnet
    assert type(trunk.layer1[0].conv1) is TrimmedConv2d and type(trunk.conv1) is torch.nn.Conv2d
    assert trunk.layer1[0].conv1.weight.is_contiguous()  # NCHW, as examples/hypliloc/studies/train_speed.py compares
    trunk = speedups.channels_last_trunks(build_model("tiny")).backbones["sph"].resnet
    assert type(trunk.layer1[0].conv1) is torch.nn.Conv2d and type(trunk.conv1) is ChannelsLastConv2d
    assert trunk.layer1[0].conv1.weight.is_contiguous(memory_format=torch.channels_last)


def _tiny_inputs(model, batch=2):
    g = torch.Generator().manual_seed(1)
    return (torch.randn(batch, model.config.num_points, 3, generator=g) * 10,
            torch.rand(batch, *model.config.image_shape, generator=g))


def _mlps(model):
    return [m for m in model.modules() if isinstance(m, SharedMLP)]


def test_batch_norms_are_folded_once_when_asked(monkeypatch):
    torch.manual_seed(0)
    model = build_model("tiny").use_fast_kernels()
    points, image = _tiny_inputs(model)
    model(points, image)  # training mode: the running statistics move
    model.eval()
    assert not any(m.folded for m in _mlps(model))  # eval mode alone folds nothing
    calls = []
    real = torch.rsqrt
    monkeypatch.setattr(torch, "rsqrt", lambda *a, **k: calls.append(1) or real(*a, **k))
    with torch.no_grad():
        model(points, image)
    assert not calls  # an unfused network in eval mode runs its batch norms: nothing is derived per call
    assert model.fuse_for_inference() is model and not model.training
    layers = sum(len(m.linears) for m in _mlps(model))
    assert len(calls) == layers  # one fold per layer
    layer_names = [(m, f"folded_weight{i}") for m in _mlps(model) for i in range(len(m.linears))]
    folded = [getattr(m, name) for m, name in layer_names]
    with torch.inference_mode():
        first = model(points, image)["t"]
        second = model(points, image)["t"]
    model.fuse_for_inference()  # fused already: nothing is folded again
    with torch.no_grad():
        third = model(points, image)["t"]
    assert len(calls) == layers
    assert all(getattr(m, name) is w for (m, name), w in zip(layer_names, folded))  # the same tensors
    assert torch.equal(first, second) and torch.equal(first, third)
    assert not any("folded" in k for k in model.state_dict())


def test_folded_layers_compute_bitwise_what_folding_at_the_call_computes():
    """A folded layer's map is the affine batch norm folded into the linear one, computed as
    ``F.linear(x, W * s[:, None], beta - mu s)`` with ``s = gamma rsqrt(var + eps)``: bit for bit the same as that
    formula evaluated at the call, on the rows the folded path takes; the others run the batch norm."""
    torch.manual_seed(0)
    mlp = SharedMLP(5, (8, 6))
    for _ in range(3):
        mlp(torch.randn(4, 7, 5) * 3 + 1)
    mlp.eval().fold_batch_norm()
    for rows in (14, 6, 3):  # both layers folded; the first; none
        x = torch.randn(rows, 5)
        want = x
        for linear, norm in zip(mlp.linears, mlp.norms):
            if want.shape[0] > linear.in_features:
                scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
                want = torch.relu(F.linear(want, linear.weight * scale[:, None], norm.bias - norm.running_mean * scale))
            else:
                want = torch.relu(norm(linear(want)))
        with torch.no_grad():
            assert torch.equal(mlp(x), want)


def test_training_unfuses_cleanly_and_a_fused_forward_with_autograd_is_refused():
    torch.manual_seed(0)
    fused = build_model("tiny").use_fast_kernels()
    never = copy.deepcopy(fused)
    points, image = _tiny_inputs(fused)
    fused.fuse_for_inference()
    with torch.inference_mode():
        fused(points, image)
    assert any(m._trimmed is not None for m in fused.modules() if isinstance(m, TrimmedConv2d))
    with pytest.raises(RuntimeError, match=r"folded for inference.*torch.no_grad\(\)"):
        fused(points, image)  # eval mode, autograd on: the folded maps would carry no gradient
    fused.train()
    assert not any(m.folded for m in _mlps(fused))
    assert not any(m._frozen or m._trimmed is not None for m in fused.modules() if isinstance(m, TrimmedConv2d))
    assert type(fused.backbones["sph"].resnet.conv1) is ChannelsLastConv2d  # the fast kernels stay
    outs = []
    for net in (fused, never):
        net.train()
        out = net(points, image)
        sum(v[k].square().sum() for v in out["heads"].values() for k in ("t", "q")).backward()
        outs.append((out["t"].detach(), {n: p.grad for n, p in net.named_parameters()}))
    assert torch.equal(outs[0][0], outs[1][0])
    assert all(torch.equal(outs[0][1][n], g) for n, g in outs[1][1].items())
    with pytest.raises(RuntimeError, match=r"needs eval mode"):
        speedups.fold_batch_norms(fused)


def test_loading_weights_into_a_fused_network_unfolds_it():
    torch.manual_seed(0)
    model = build_model("tiny").fuse_for_inference()
    assert all(m.folded for m in _mlps(model))
    other = build_model("tiny")
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.5)
    model.load_state_dict(other.state_dict())
    assert not any(m.folded for m in _mlps(model))  # the folds of the old weights are gone
    points, image = _tiny_inputs(model)
    with torch.no_grad():
        want = other.eval()(points, image)["t"]
        torch.testing.assert_close(model(points, image)["t"], want, rtol=1e-5, atol=1e-5)

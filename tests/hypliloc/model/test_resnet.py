"""The project's ResNet trunk: shapes, parameter count, loading torchvision-format weights, trimmed convolutions."""

import itertools

import pytest
import torch
import torch.nn.functional as F

from hypliloc.model.resnet import (
    BasicBlock,
    ResNet,
    TrimmedConv2d,
    live_taps,
    load_imagenet_weights,
    output_size,
    resnet18,
    resnet34,
)


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_resnet34_parameter_count_matches_torchvision_trunk():
    # torchvision's resnet34 has 21,797,672 parameters; its fc layer (512 * 1000 + 1000) is not in the trunk
    assert count(resnet34(in_channels=3)) == 21_797_672 - 513_000


@pytest.mark.parametrize("shape", [(32, 720), (32, 360), (17, 45), (64, 64)])
def test_output_size_matches_the_network(shape):
    net = resnet18(in_channels=1, width=4).eval()
    with torch.inference_mode():
        out = net(torch.zeros(1, 1, *shape))
    assert out.shape == (1, 32, *output_size(*shape))


def test_paper_image_gives_23_nodes():
    assert output_size(32, 720) == (1, 23)


def test_basic_block_downsamples():
    block = BasicBlock(8, 16, stride=2)
    assert block(torch.randn(2, 8, 9, 10)).shape == (2, 16, 5, 5)
    assert BasicBlock(8, 8).downsample is None


def test_wrong_channels_are_rejected():
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        resnet18()(torch.zeros(1, 3, 32, 32))
    with pytest.raises(ValueError, match="blocks"):
        ResNet((2, 2, 2))


@pytest.fixture
def rgb_weights(tmp_path):
    torch.manual_seed(0)
    source = ResNet((1, 1, 1, 1), in_channels=3, width=4)
    state = dict(source.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(10, 32), torch.zeros(10)  # torchvision files carry fc
    path = tmp_path / "resnet.pth"
    torch.save(state, path)
    return path, source


def test_load_sums_rgb_filters_for_grey_input(rgb_weights):
    path, source = rgb_weights
    grey = ResNet((1, 1, 1, 1), in_channels=1, width=4)
    load_imagenet_weights(grey, path)
    assert torch.allclose(grey.conv1.weight, source.conv1.weight.sum(1, keepdim=True))
    assert torch.equal(grey.layer3[0].conv2.weight, source.layer3[0].conv2.weight)
    assert torch.equal(grey.layer4[0].downsample[1].running_var, source.layer4[0].downsample[1].running_var)
    rgb = ResNet((1, 1, 1, 1), in_channels=3, width=4)
    load_imagenet_weights(rgb, path)
    x = torch.randn(1, 3, 32, 32)
    assert torch.equal(rgb.eval()(x), source.eval()(x))


def test_load_errors(rgb_weights, tmp_path):
    path, _ = rgb_weights
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        load_imagenet_weights(resnet18(), tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="missing"):  # deeper network: layer1.1.* not in the file
        load_imagenet_weights(ResNet((2, 1, 1, 1), in_channels=1, width=4), path)
    with pytest.raises(ValueError, match=r"has shape \(4, 1, 7, 7\), the model expects \(8, 1, 7, 7\)"):
        load_imagenet_weights(ResNet((1, 1, 1, 1), in_channels=1, width=8), path)
    with pytest.raises(ValueError, match=r"conv1.weight has shape \(4, 3, 7, 7\)"):
        load_imagenet_weights(ResNet((1, 1, 1, 1), in_channels=2, width=4), path)
    bad = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], bad)
    with pytest.raises(ValueError, match="state dict"):
        load_imagenet_weights(resnet18(), bad)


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
    xg = x.clone().requires_grad_()
    trimmed.weight.requires_grad_(False)
    with torch.inference_mode():
        trimmed(x)
    trimmed(xg).sum().backward()
    assert xg.grad is not None


def test_trimmed_conv_under_bf16_autocast_and_channels_last():
    plain, trimmed = _pair(in_ch=16, out_ch=8)
    plain, trimmed = plain.to(memory_format=torch.channels_last), trimmed.to(memory_format=torch.channels_last)
    x = torch.randn(1, 16, 1, 23).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        y_plain, y_trim = plain(x), trimmed(x)
        assert trimmed._trimmed[2].dtype == torch.bfloat16
    assert y_trim.dtype == y_plain.dtype == torch.bfloat16
    torch.testing.assert_close(y_trim.float(), y_plain.float(), rtol=1e-2, atol=1e-2)
    with torch.inference_mode():  # autocast off again: a float32 copy
        torch.testing.assert_close(trimmed(x), plain(x), rtol=1e-6, atol=1e-6)


def test_resnet_state_dict_keys_are_those_of_plain_convolutions():
    net = resnet18(in_channels=1, width=4)
    assert isinstance(net.layer4[1].conv2, TrimmedConv2d)
    keys = set(net.state_dict())
    assert {"layer4.1.conv2.weight", "layer1.0.conv1.weight", "conv1.weight"} <= keys
    assert not any("_trimmed" in k for k in keys)
    block = BasicBlock(4, 4)
    plain = {"conv1.weight", "conv2.weight"} | {f"bn{i}.{s}" for i in (1, 2) for s in
                                                ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")}
    assert set(block.state_dict()) == plain


def test_resnet_inference_path_equals_the_autograd_path():
    # inference: trimmed kernels cached, max-pool in channels-last; with autograd: sliced kernels, plain max-pool
    torch.manual_seed(0)
    net = resnet18(in_channels=1, width=8).eval()
    x = torch.randn(2, 1, 32, 720)
    with torch.inference_mode():
        fast = net(x)
    slow = net(x.requires_grad_())
    assert fast.shape == (2, 64, 1, 23)
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-5, atol=1e-5)


def test_trimmed_block_compiles_fullgraph():
    torch.manual_seed(0)
    block = BasicBlock(8, 8).eval()
    x = torch.randn(1, 8, 1, 23)
    compiled = torch.compile(block, fullgraph=True, backend="aot_eager")
    with torch.no_grad():
        torch.testing.assert_close(compiled(x), block(x))

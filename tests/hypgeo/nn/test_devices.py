"""Every layer follows the device of its parameters and inputs: no tensor is made on a fixed device inside.

The ``meta`` device stands in for an accelerator on CPU-only machines: mixing a meta tensor with a CPU tensor
raises, so a forward pass that creates a CPU tensor fails here. On a machine with CUDA the same layers also run
forward and backward on the GPU.
"""

import copy

import pytest
import torch

from hypgeo import PoincareBall, poincare
from hypgeo.nn import (
    DualSpaceAttention,
    FromPoincare,
    GraphAttention,
    HyperbolicAttention,
    HypMLR,
    MetricAttention,
    MobiusLinear,
    PoincareBatchNorm,
    PoincareFeedForward,
    PoincareLayerNorm,
    PoincareLinear,
    PoincareMultiheadAttention,
    PoincareTransformer,
    PoincareTransformerLayer,
    ToPoincare,
)

LAYERS = {
    "GraphAttention": lambda: GraphAttention(8, 2, style="layernorm_relu"),
    "MetricAttention": lambda: MetricAttention(8, 2, metric="positive_definite", metric_init="identity"),
    "HyperbolicAttention": lambda: HyperbolicAttention(8, 2, 0.5),
    "DualSpaceBallCoordinates": lambda: DualSpaceAttention(8, 2),
    "DualSpaceGeodesic": lambda: DualSpaceAttention(8, 2, hyperbolic="geodesic"),
    "ToPoincare": lambda: ToPoincare(0.1, clip_r=1.0),
    # a learnable c is a tensor, which the old ops read on the host to check it: impossible on meta
    "ToPoincareLearnable": lambda: ToPoincare(0.1, learnable_c=True, max_radius=3.0),
    "FromPoincare": lambda: FromPoincare(0.5),
    "FromPoincareLearnable": lambda: FromPoincare(0.5, learnable_c=True),
    "MobiusLinear": lambda: MobiusLinear(8, 3, c=0.5),
    "HypMLR": lambda: HypMLR(8, 3, c=0.5),
    "PoincareLinear": lambda: PoincareLinear(8, 3, c=0.5),
    "PoincareLayerNorm": lambda: PoincareLayerNorm(8, c=0.5),
    "PoincareBatchNorm": lambda: PoincareBatchNorm(8, c=0.5),
    "PoincareMultiheadAttention": lambda: PoincareMultiheadAttention(8, 2, c=0.5),
    "PoincareFeedForward": lambda: PoincareFeedForward(8, 12, c=0.5),
    "PoincareTransformer": lambda: PoincareTransformer(8, 1, 2, c=0.5, ffn_dim=12),
    "PoincareTransformerLayerBatchNorm": lambda: PoincareTransformerLayer(8, 2, c=0.5, norm="batch", residual="midpoint"),
}


def _run(layer, device):
    x = poincare.expmap0(torch.randn(2, 5, 8), c=0.5).to(device)
    mask = torch.tensor([[True] * 5, [True, False, True, True, False]], device=device)
    return layer(x, mask=mask) if "mask" in layer.forward.__code__.co_varnames else layer(x)


def test_meta_device_mixing_is_an_error():
    with pytest.raises(RuntimeError):
        torch.ones(2, device="meta") + torch.ones(2)


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_runs_on_the_meta_device(name):
    layer = LAYERS[name]().to("meta")
    out = _run(layer, "meta")
    assert out.device.type == "meta"


@pytest.mark.parametrize("learnable", [False, True])
def test_poincare_ball_runs_on_the_meta_device(learnable):
    ball = PoincareBall(c=0.7, learnable=learnable).to("meta")
    x = ball.expmap0(torch.randn(3, 4, device="meta"))
    assert ball.dist(x, x.flip(0)).device.type == "meta"
    assert ball.c.device.type == "meta"


@pytest.mark.parametrize("name", sorted(LAYERS))
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_runs_in_16_bit_on_cpu(name, dtype):
    """``layer.half()`` / ``layer.bfloat16()`` run forward and backward on CPU (the old cdist had no 16-bit CPU
    kernel, so HyperbolicAttention failed): finite outputs within a tenth of the float32 output's scale, finite
    gradients."""
    torch.manual_seed(0)
    layer = LAYERS[name]()
    low = copy.deepcopy(layer).to(dtype)
    x32 = poincare.expmap0(torch.randn(2, 5, 8, generator=torch.Generator().manual_seed(1)), c=0.5)
    mask = torch.tensor([[True] * 5, [True, False, True, True, False]])
    takes_mask = "mask" in layer.forward.__code__.co_varnames
    ref = layer(x32, mask=mask) if takes_mask else layer(x32)
    x = x32.to(dtype).requires_grad_(True)
    out = low(x, mask=mask) if takes_mask else low(x)
    assert out.dtype == dtype and torch.isfinite(out).all()
    scale = max(1.0, ref.abs().max().item())
    assert (out.float() - ref).abs().max().item() < 0.1 * scale
    out.float().square().sum().backward()
    assert torch.isfinite(x.grad).all()
    for p in low.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", sorted(LAYERS))
def test_runs_forward_and_backward_on_cuda(name):
    torch.manual_seed(0)
    layer = LAYERS[name]()
    ref = _run(layer, "cpu")
    layer = layer.cuda()
    out = _run(layer, "cuda")
    torch.testing.assert_close(out.cpu(), ref, rtol=1e-4, atol=1e-5)
    out.square().sum().backward()
    for p in layer.parameters():
        assert p.grad is not None and p.grad.device.type == "cuda"

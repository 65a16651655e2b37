"""Every layer follows the device of its parameters and inputs: no tensor is made on a fixed device inside.

The ``meta`` device stands in for an accelerator on CPU-only machines: mixing a meta tensor with a CPU tensor
raises, so a forward pass that creates a CPU tensor fails here. On a machine with CUDA the same layers also run
forward and backward on the GPU.
"""

import pytest
import torch

from hypgeo import poincare
from hypgeo.nn import (
    DualSpaceAttention,
    FromPoincare,
    GraphAttention,
    HyperbolicAttention,
    HypMLR,
    MetricAttention,
    MobiusLinear,
    ToPoincare,
)

LAYERS = {
    "GraphAttention": lambda: GraphAttention(8, 2, style="published"),
    "MetricAttention": lambda: MetricAttention(8, 2, metric="positive_definite", metric_init="identity"),
    "HyperbolicAttention": lambda: HyperbolicAttention(8, 2, 0.5),
    "DualSpacePaper": lambda: DualSpaceAttention(8, 2),
    "DualSpaceGeodesic": lambda: DualSpaceAttention(8, 2, hyperbolic="geodesic"),
    "ToPoincare": lambda: ToPoincare(0.1, clip_r=1.0),
    # (a learnable c is a tensor, which hypgeo.poincare checks eagerly with a read of its value: not on meta)
    "FromPoincare": lambda: FromPoincare(0.5),
    "MobiusLinear": lambda: MobiusLinear(8, 3, c=0.5),
    "HypMLR": lambda: HypMLR(8, 3, c=0.5),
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

"""The hyperboloid's layers stay finite, forward and backward, far from the origin: float32 points (plain and under
bf16 autocast) and bfloat16 points to radius 30, float16 points to radius 10 (float16's largest space part, 65504,
is radius asinh(65504) = 11.8; a layer's linear map may lengthen a point by its weights' norm, so 10 leaves room).
Every output point is on the hyperboloid to the rounding of its own dtype, in the dtype of its input."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hypgeo import lorentz
from hypgeo.nn import (
    LorentzBatchNorm,
    LorentzLinear,
    LorentzMLR,
    LorentzMultiheadAttention,
    LorentzResidual,
    LorentzTransformer,
)
from tests.hypgeo.nn.lorentz_kit import assert_on_sheet, far_lorentz
from tests.hypgeo.strategies import seeds

B, N, D = 2, 5, 8
#: name -> (module factory, whether it takes a mask, whether it returns logits)
CASES = {
    "LorentzLinear": (lambda: LorentzLinear(D, 4), False, False),
    "LorentzLinearNormalized": (lambda: LorentzLinear(D, 4, normalize=True), False, False),
    "LorentzMLR": (lambda: LorentzMLR(D, 3), False, True),
    "LorentzBatchNorm": (lambda: LorentzBatchNorm(D), True, False),
    "LorentzMultiheadAttention": (lambda: LorentzMultiheadAttention(D, 2), True, False),
    "LorentzTransformer": (lambda: LorentzTransformer(D, 2, 2, ffn_dim=12, norm="batch", learnable_residual=True),
                           True, False),
}
SETTINGS = [(torch.float32, False, 30.0), (torch.float32, True, 30.0), (torch.bfloat16, False, 30.0),
            (torch.float16, False, 10.0)]


def _mask():
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, 3:] = False
    return mask


@pytest.mark.parametrize("dtype, autocast, radius", SETTINGS, ids=["float32", "float32-bf16-autocast", "bfloat16",
                                                                   "float16"])
@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("seed", [0, 1])
def test_finite_forward_and_backward_far_out(name, dtype, autocast, radius, seed):
    make, masked, logits = CASES[name]
    torch.manual_seed(seed)
    module = make().to(dtype)
    x = far_lorentz((B, N, D + 1), radius, seed=seed + 3, dtype=dtype).requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        y = module(x, _mask()) if masked else module(x)
    assert y.dtype == dtype
    assert torch.isfinite(y).all()
    if not logits:
        assert_on_sheet(y)
    scalar = y.float().sum() if logits else lorentz.logmap0(y).float().sum()
    for g in torch.autograd.grad(scalar, [x, *module.parameters()]):
        assert torch.isfinite(g).all()


def test_residual_is_finite_far_out():
    for dtype, radius in ((torch.float32, 30.0), (torch.bfloat16, 30.0), (torch.float16, 10.0)):
        res = LorentzResidual(learnable=True)
        x = far_lorentz((6, D + 1), radius, seed=1, dtype=dtype).requires_grad_()
        y = res(x, far_lorentz((6, D + 1), radius, seed=2, dtype=dtype))
        assert y.dtype == dtype
        assert_on_sheet(y)
        for g in torch.autograd.grad(lorentz.logmap0(y).float().sum(), [x, *res.parameters()]):
            assert torch.isfinite(g).all()


@settings(max_examples=20, deadline=None)
@given(seed=seeds, scaled_radius=st.floats(0.0, 30.0), c=st.floats(0.1, 10.0), gain=st.floats(0.1, 10.0))
def test_property_float32_outputs_on_the_sheet_with_finite_gradients(seed, scaled_radius, c, gain):
    """Hypothesis-drawn seeds, radii (sqrt(c) r up to 30), curvatures and weight gains (weights scaled up to
    saturate the sigmoid of the normalised form and the softmax)."""
    torch.manual_seed(seed % 1000)
    model = torch.nn.ModuleDict({
        "fc": LorentzLinear(D, D, c=c, normalize=seed % 2 == 0),
        "encoder": LorentzTransformer(D, 1, 2, c=c, ffn_dim=12, norm="batch"),
        "mlr": LorentzMLR(D, 3, c=c),
    })
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(gain)
    x = far_lorentz((B, N, D + 1), scaled_radius / math.sqrt(c), seed=seed, c=c).requires_grad_()
    h = model["encoder"](model["fc"](x), _mask())
    assert_on_sheet(h, c)
    logits = model["mlr"](h)
    assert torch.isfinite(logits).all()
    for g in torch.autograd.grad(lorentz.logmap0(h, c=c).sum() + logits.sum(), [x, *model.parameters()]):
        assert torch.isfinite(g).all()

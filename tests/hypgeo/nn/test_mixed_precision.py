"""hypgeo's layers under ``torch.autocast("cpu", dtype=torch.bfloat16)`` and on points stored in 16 bits.

Under autocast: points stay float32 (no layer returns bfloat16 points), no NaN/Inf in the forward or the backward
pass anywhere in the float32 ball (radius 16), the tangent-space error against float64 at radius 15 is within a
few bfloat16 epsilons and within 2 of what float32 without autocast makes, and the products autocast may take
(Mobius matvec, tangent-space linear maps) do run in bfloat16 while the midpoint numerator does not. Stored in
bfloat16 / float16: finite forward and backward up to the format's own boundary radius (5.5 / 7.6), and the error
is the format's rounding floor (the float64 result rounded to the format) plus at most a few epsilons.
"""

import copy

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from hypgeo import poincare
from hypgeo._limits import max_radius
from hypgeo.nn import (
    HyperbolicAttention,
    HypMLR,
    MobiusLinear,
    PoincareBatchNorm,
    PoincareFeedForward,
    PoincareLayerNorm,
    PoincareLinear,
    PoincareMultiheadAttention,
    PoincareTransformer,
)
from tests.hypgeo.nn.ball_kit import assert_inside, far_points

B, N, D = 4, 8, 8
EPS = {dt: torch.finfo(dt).eps for dt in (torch.bfloat16, torch.float16)}
LAYERS = {
    "MobiusLinear": lambda: MobiusLinear(D, D),
    "HypMLR": lambda: HypMLR(D, 5),
    "PoincareLinear": lambda: PoincareLinear(D, 6),
    "HyperbolicAttention": lambda: HyperbolicAttention(D, 2),
    "PoincareMultiheadAttention": lambda: PoincareMultiheadAttention(D, 2),
    "PoincareFeedForward": lambda: PoincareFeedForward(D, 12),
    "PoincareLayerNorm": lambda: PoincareLayerNorm(D),
    "PoincareBatchNorm": lambda: PoincareBatchNorm(D),
    "PoincareTransformer": lambda: PoincareTransformer(D, 2, 2, ffn_dim=12),
}
LOGITS = {"HypMLR"}


def _layer(name, seed=0):
    torch.manual_seed(seed)
    return LAYERS[name]()


def _error(y, ref, logits):
    """Largest tangent-space error at the origin, relative to ``max(|log0 ref|, 1)`` (logits: plain relative)."""
    y, ref = y.detach().double(), ref.detach().double()
    if logits:
        return float(((y - ref).abs() / ref.abs().clamp_min(1.0)).max())
    ty, tr = poincare.logmap0(y), poincare.logmap0(ref)
    return float(((ty - tr).norm(dim=-1) / tr.norm(dim=-1).clamp_min(1.0)).max())


class _Products(TorchDispatchMode):
    """The operand dtypes of every matrix product that runs."""

    def __init__(self):
        super().__init__()
        self.dtypes = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.overloadpacket.__name__ in ("mm", "bmm", "addmm", "baddbmm"):
            self.dtypes.append(tuple(a.dtype for a in args if isinstance(a, torch.Tensor)))
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_autocast_keeps_float32_points_finite_up_to_radius_16_forward_and_backward(name):
    layer = _layer(name)
    x = far_points((B, N, D), 16.0, seed=1).requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = layer(x)
    assert y.dtype == torch.float32
    if name not in LOGITS:
        assert_inside(y)
    scalar = y.sum() if name in LOGITS else poincare.logmap0(y).sum()
    grads = torch.autograd.grad(scalar, [x, *layer.parameters()])
    for g in grads:
        assert torch.isfinite(g).all()


@pytest.mark.parametrize("name", sorted(LAYERS))
@pytest.mark.parametrize("seed", [0, 1])
def test_autocast_output_is_within_a_few_bf16_eps_of_float64_up_to_radius_15(name, seed):
    layer = _layer(name, seed)
    x = far_points((B, N, D), 15.0, seed=seed + 2)
    ref = copy.deepcopy(layer).double()(x.double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = _error(copy.deepcopy(layer)(x), ref, name in LOGITS)
    plain = _error(copy.deepcopy(layer)(x), ref, name in LOGITS)
    eps = EPS[torch.bfloat16]
    assert low <= 4 * eps, (low / eps, plain / eps)
    assert low <= plain + 2 * eps, (low / eps, plain / eps)


def test_autocast_runs_the_linear_maps_in_bf16_but_not_the_midpoint_numerator():
    x = far_points((B, N, D), 10.0, seed=3)
    for layer in (MobiusLinear(D, D), HyperbolicAttention(D, 2)):
        seen = _Products()
        with torch.autocast("cpu", dtype=torch.bfloat16), seen:
            layer(x)
        assert (torch.bfloat16, torch.bfloat16) in seen.dtypes or any(torch.bfloat16 in d for d in seen.dtypes)
    w = torch.softmax(torch.randn(B, N, N), -1)
    seen = _Products()
    with torch.autocast("cpu", dtype=torch.bfloat16), seen:
        m = poincare.attention_midpoint(x, w)
    assert seen.dtypes and all(torch.bfloat16 not in d for d in seen.dtypes), seen.dtypes
    torch.testing.assert_close(m, poincare.attention_midpoint(x, w))


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
@pytest.mark.parametrize("name", sorted(LAYERS))
def test_16_bit_points_are_valid_up_to_their_format_radius(name, dtype):
    top = max_radius(1.0, dtype)
    assert top == pytest.approx({torch.bfloat16: 5.541, torch.float16: 7.624}[dtype], abs=1e-3)
    layer = _layer(name)
    x = far_points((B, N, D), top, seed=4, dtype=dtype)
    low = copy.deepcopy(layer).to(dtype)
    xx = x.clone().requires_grad_()
    y = low(xx)
    assert y.dtype == dtype
    if name not in LOGITS:
        assert_inside(y)
    scalar = y.float().sum() if name in LOGITS else poincare.logmap0(y).float().sum()
    for g in torch.autograd.grad(scalar, [xx, *low.parameters()]):
        assert torch.isfinite(g).all()
    ref = copy.deepcopy(low).double()(x.double())
    if name not in LOGITS:
        ref = poincare.project(ref, max_radius=top)
    floor = _error(ref.to(dtype) if name in LOGITS else poincare.project(ref.to(dtype)), ref, name in LOGITS)
    assert _error(y, ref, name in LOGITS) <= floor + 4 * EPS[dtype]

"""Inputs at the edge of the number formats: subnormal points get the gradient of the formula, and a curvature that
does not convert to a finite float is a ValueError naming it (issue 33, item 6).

Subnormal rows. Near the origin every op below is, to first order, a fixed linear (or norm-like) map of its
inputs, so its gradient at a row of norm ``a`` equals its gradient at the same direction scaled to norm ``1e-8``
to ``O(a^2 + 1e-16)``. The oracle is the same op in float64 on the inputs scaled by an exact power of two to norm
about 1e-8 (the direction of the rounded subnormal input, exactly); float32 inputs at norms 1e-45..1e-30, float64
at 1e-320..1e-300. Before, the per-row factor ``g/|x|`` of a norm's gradient was capped at the dtype's largest
float: ``dist0`` of the float32 row ``[1e-40, 0]`` had the gradient 0.034 (exact: 2), and every float64 row of
norm below 1e-154 had a float64 squared norm of 0 (so the gradient 0).
"""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import hypgeo.poincare as P

from tests.hypgeo.test_poincare_errors import CALLS

#: op name -> the op of two points (x, y) of the same tiny scale (ops of one point ignore y)
OPS = {
    "expmap0": lambda x, y: P.expmap0(x, c=0.7),
    "logmap0": lambda x, y: P.logmap0(x, c=0.7),
    "dist0": lambda x, y: P.dist0(x, c=0.7),
    "dist": lambda x, y: P.dist(x, y, c=0.7),
    "mobius_add": lambda x, y: P.mobius_add(x, y, c=0.7),
    "mobius_sub": lambda x, y: P.mobius_sub(x, y, c=0.7),
    "mobius_coadd": lambda x, y: P.mobius_coadd(x, y, c=0.7),
    "mobius_scalar_mul": lambda x, y: P.mobius_scalar_mul(1.7, x, c=0.7),
    "mobius_matvec": lambda x, y: P.mobius_matvec(torch.tensor([[1.0, 2.0, 0.0], [0.5, -1.0, 3.0]], dtype=x.dtype), x, c=0.7),
    "expmap": lambda x, y: P.expmap(x, y, c=0.7),
    "logmap": lambda x, y: P.logmap(x, y, c=0.7),
    "project": lambda x, y: P.project(x, c=0.7),
    "norm (tangent)": lambda x, y: P.norm(torch.full_like(x, 0.3), x, c=0.7),
    "norm": lambda x, y: P.norm(x, y, c=0.7),
    "transp0": lambda x, y: P.transp0(x, y, c=0.7),
    "parallel_transport": lambda x, y: P.parallel_transport(x, y, x + y, c=0.7),
    "geodesic": lambda x, y: P.geodesic(0.3, x, y, c=0.7),
    "weighted_midpoint": lambda x, y: P.weighted_midpoint(torch.stack([x[0], y[0]]), c=0.7),
}

#: norms of the subnormal inputs, per dtype (decimal exponents)
EXPONENTS = {torch.float32: (-45, -30), torch.float64: (-320, -300)}
#: gradient tolerance relative to the largest oracle gradient of the example (float32: the oracle's float64
#: gradient rounded to float32 and the float32 result; float64: a few hundred ulps of float64 rounding)
RTOL = {torch.float32: 1e-6, torch.float64: 1e-13}


def _scaled(t: torch.Tensor, e: int) -> torch.Tensor:
    """``t * 2**e`` in float64, exactly, in two steps (``2**e`` alone overflows for e > 1023)."""
    return t.double() * 2.0 ** (e // 2) * 2.0 ** (e - e // 2)


def _grads(op, x: torch.Tensor, y: torch.Tensor, g: torch.Tensor) -> list[torch.Tensor]:
    x, y = x.clone().requires_grad_(), y.clone().requires_grad_()
    out = op(x, y)
    gx, gy = torch.autograd.grad(out, (x, y), g.to(out.dtype).expand_as(out), allow_unused=True)
    return [torch.zeros_like(a) if t is None else t for t, a in ((gx, x), (gy, y))]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("name", sorted(OPS))
@settings(max_examples=12, deadline=None)
@given(data=st.data())
def test_subnormal_inputs_get_the_gradient_of_the_formula(name, dtype, data):
    lo, hi = EXPONENTS[dtype]
    seed = data.draw(st.integers(0, 2**31 - 1), label="seed")
    log_norm = data.draw(st.floats(lo, hi), label="log10 norm")
    axis = data.draw(st.booleans(), label="along an axis")
    gen = torch.Generator().manual_seed(seed)
    d = torch.randn(2, 1, 3, generator=gen, dtype=torch.float64)
    if axis:
        d = torch.tensor([[[1.0, 0.0, 0.0]], [[0.0, -1.0, 0.0]]], dtype=torch.float64)
    d = d / d.norm(dim=-1, keepdim=True) * 10.0**log_norm
    x, y = d[0].to(dtype), d[1].to(dtype)  # rows of norm ~10**log_norm, subnormal coordinates
    if not (x.abs().sum() > 0 and y.abs().sum() > 0):
        return  # rounded to zero (below the smallest subnormal)
    e = -27 - math.frexp(float(x.double().abs().max()))[1]  # (torch's norm of subnormal float64 rows is 0)
    xr, yr = _scaled(x, e), _scaled(y, e)  # exact: same direction, norm ~1e-8
    out_shape = OPS[name](xr, yr).shape
    g = torch.randn(out_shape, generator=gen, dtype=torch.float64) if len(out_shape) else torch.tensor(1.3, dtype=torch.float64)
    got = _grads(OPS[name], x, y, g)
    want = _grads(OPS[name], xr, yr, g)
    scale = max(float(w.abs().max()) for w in want)
    for a, b in zip(got, want):
        assert torch.isfinite(a).all()
        err = float((a.double() - b).abs().max())
        assert err <= RTOL[dtype] * scale, (name, err, scale, a, b)


@pytest.mark.parametrize("dtype, tiny", [(torch.float32, 1e-40), (torch.float64, 1e-320)], ids=["float32", "float64"])
def test_dist0_gradient_at_a_subnormal_row_is_two(dtype, tiny):
    """The issue's reproducer: d/dx 2 artanh(|x|) = 2 at 0 (float32 was 0.034, float64 0)."""
    x = torch.tensor([[tiny, 0.0]], dtype=dtype, requires_grad=True)
    P.dist0(x, c=1.0).backward()
    assert x.grad.tolist() == [[2.0, 0.0]]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
def test_rows_of_tiny_norm_beside_ordinary_rows(dtype):
    """A batch mixing subnormal, zero and ordinary rows: the ordinary rows' gradients are those computed without
    the tiny rows, bit for bit; a zero row keeps the subgradient 0; a tiny row gets the limit 2 x/|x|."""
    tiny = torch.finfo(dtype).tiny / 2**10
    x = torch.tensor([[0.3, -0.2], [tiny, -tiny], [0.0, 0.0], [0.1, 0.4]], dtype=dtype, requires_grad=True)
    P.dist0(x, c=1.0).sum().backward()
    ref = x.detach()[[0, 3]].clone().requires_grad_()
    P.dist0(ref, c=1.0).sum().backward()
    assert torch.equal(x.grad[[0, 3]], ref.grad)
    assert x.grad[2].tolist() == [0.0, 0.0]
    torch.testing.assert_close(x.grad[1].double(), torch.tensor([2.0, -2.0], dtype=torch.float64) / math.sqrt(2.0))


@pytest.mark.parametrize("dtype", [torch.float64], ids=["float64"])
def test_float64_norm_of_subnormal_rows_is_not_zero(dtype):
    """The float64 squares of a row of norm below 1e-154 underflow; its distance from the origin is 2|x| (to the
    rounding of a subnormal), not 0, and a row at 1e-160 keeps full precision."""
    x = torch.tensor([[3e-320, 4e-320], [3e-160, 4e-160]], dtype=dtype)
    d = P.dist0(x, c=1.0)
    assert d[0].item() == pytest.approx(1e-319, rel=1e-3, abs=0)
    assert d[1].item() == pytest.approx(1e-159, rel=1e-15, abs=0)


@pytest.mark.parametrize("name", sorted(CALLS))
@pytest.mark.parametrize(
    "bad",
    [10**400, -(10**400), np.longdouble("1e400") if np.finfo(np.longdouble).max > 1e400 else 10**500],
    ids=["10**400", "-10**400", "longdouble 1e400"],
)
def test_curvature_beyond_the_float_range_is_a_value_error(name, bad):
    """``float(10**400)`` raises OverflowError; every op raises ValueError naming the value instead."""
    with pytest.raises(ValueError, match=r"curvature c .*(1000|1e\+400|inf)"):
        CALLS[name](bad)

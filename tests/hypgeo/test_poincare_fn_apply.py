"""hypgeo.poincare.mobius_fn_apply and mobiusify, the Mobius version of a function
``f^(x) = exp_0(f(log_0(x)))``: against a float64 evaluation of the formula (float32 inputs up to radius 14),
against geoopt's ``mobius_fn_apply`` / ``mobiusify``, its algebra (identity, scalars, linear maps, composition),
gradients, the ``dim`` and dtype conventions of the other ops, and clear errors for a bad ``fn``. The shared per-op
tests (tests/hypgeo/cases.py and the tables of test_poincare_errors.py, test_poincare_dtypes.py) cover it too."""

from __future__ import annotations

import math

import geoopt
import pytest
import torch

from hypgeo import poincare as P
from hypgeo._limits import boundary_margin
from tests.hypgeo.strategies import ball_points, directions

F32, F64 = torch.float32, torch.float64


def _points(radii, seed, d=6, dtype=F64, c=1.0):
    r = torch.tensor(radii, dtype=F64).repeat_interleave(4).unsqueeze(-1)
    return ball_points(r, directions((r.shape[0], d), seed, F64), c).to(dtype)


def _reference64(fn, x, c):
    """``exp_0(fn(log_0(x)))`` in plain float64 formulas."""
    x = x.to(F64)
    sc = math.sqrt(c)
    n = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    u = torch.atanh(sc * n) / (sc * n) * x
    v = fn(u)
    nv = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return torch.tanh(sc * nv) / (sc * nv) * v


def _halve_and_turn(u):
    return 0.5 * u.roll(1, dims=-1)


@pytest.mark.parametrize("c", [1.0, 0.3, 4.0])
@pytest.mark.parametrize("fn", [torch.tanh, _halve_and_turn], ids=["tanh", "halve_and_turn"])
def test_float32_matches_the_float64_formula(fn, c):
    """The float32 result is the float64 formula on the same float32 inputs rounded once (to 4 ulps), at radii up
    to 14 (times ``sqrt(c)``), where the float32 tangent vector's rounding is all that is left."""
    x = _points([r / math.sqrt(c) for r in (0.1, 2.0, 6.0, 10.0, 14.0)], 0, c=c, dtype=F32)
    out = P.mobius_fn_apply(fn, x, c=c)
    ref = _reference64(fn, x, c)
    assert out.dtype == F32
    torch.testing.assert_close(out.to(F64), ref, rtol=4 * torch.finfo(F32).eps, atol=1e-7)


def test_matches_geoopt_in_float64():
    x = _points([0.5, 3.0, 8.0], 1)
    w = torch.randn(6, 3, generator=torch.Generator().manual_seed(2), dtype=F64) / 2
    k = torch.tensor(-0.7, dtype=F64)
    gm = geoopt.manifolds.stereographic.math
    torch.testing.assert_close(
        P.mobius_fn_apply(torch.matmul, x, w, c=0.7), gm.mobius_fn_apply(torch.matmul, x, w, k=k), rtol=1e-10, atol=1e-12
    )
    torch.testing.assert_close(P.mobiusify(torch.sin)(x, c=0.7), gm.mobiusify(torch.sin)(x, k=k), rtol=1e-10, atol=1e-12)


def test_identity_scalar_linear_and_composition():
    """``id^ = id``; ``(r u)^ = r (x) x``; ``(M u)^ = M (x) x`` [HNN eq. 27]; ``(f o g)^ = f^ o g^``."""
    x = _points([0.2, 2.0, 9.0], 3)
    m = torch.randn(4, 6, generator=torch.Generator().manual_seed(4), dtype=F64) / 3
    torch.testing.assert_close(P.mobius_fn_apply(lambda u: u, x), x, rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(P.mobius_fn_apply(torch.mul, x, 0.6), P.mobius_scalar_mul(0.6, x), rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(P.mobius_fn_apply(lambda u: u @ m.T, x), P.mobius_matvec(m, x), rtol=1e-12, atol=1e-15)
    f, g = torch.sin, _halve_and_turn
    x2 = _points([0.2, 2.0, 9.0], 3, c=2.0)
    composed = P.mobius_fn_apply(lambda u: f(g(u)), x2, c=2.0)
    torch.testing.assert_close(composed, P.mobius_fn_apply(f, P.mobius_fn_apply(g, x2, c=2.0), c=2.0), rtol=1e-10, atol=1e-13)


def test_mobiusify_is_mobius_fn_apply_with_the_same_arguments():
    x = _points([1.0, 5.0], 5, dtype=F32)
    scale = torch.linspace(0.5, 2.0, 6)

    @P.mobiusify
    def scaled(u, s, *, shift=0.0):
        """Scale, then shift a tangent vector."""
        return u * s + shift

    assert scaled.__name__ == "scaled" and scaled.__doc__.startswith("Scale")
    assert torch.equal(scaled(x, scale, shift=0.1, c=0.5), P.mobius_fn_apply(scaled.__wrapped__, x, scale, shift=0.1, c=0.5))


def test_gradcheck_with_fn_args_and_a_per_row_curvature():
    x = _points([0.3, 2.5], 6).requires_grad_(True)
    w = (torch.randn(6, 3, generator=torch.Generator().manual_seed(7), dtype=F64) / 2).requires_grad_(True)
    c = torch.linspace(0.5, 2.0, 8, dtype=F64).unsqueeze(-1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x_, w_, c_: P.mobius_fn_apply(lambda u: torch.tanh(u @ w_), x_, c=c_), (x, w, c))


def test_dim_shapes_and_the_boundary():
    """Vectors along ``dim``; ``fn`` may change their size (D -> E); a huge ``fn`` result lands on the default
    boundary of its dtype (float16 included)."""
    x = _points([0.5, 4.0], 8)
    w = torch.randn(6, 3, generator=torch.Generator().manual_seed(9), dtype=F64)
    out = P.mobius_fn_apply(lambda u: u @ w, x)
    assert out.shape == (8, 3)
    along0 = P.mobius_fn_apply(lambda u: (u.T @ w).T, x.T, dim=0)
    torch.testing.assert_close(along0, out.T, rtol=1e-13, atol=1e-15)
    for dtype in (torch.float16, F32, F64):
        far = P.mobius_fn_apply(lambda u: u * 1e4, x.to(dtype), c=2.0)
        assert far.dtype == dtype
        rn = math.sqrt(2.0) * torch.linalg.vector_norm(far.to(F64), dim=-1)
        assert bool((rn <= 1 - boundary_margin(dtype)).all()) and bool((rn > 1 - 4 * boundary_margin(dtype)).all())


def test_a_bad_fn_or_result_raises_naming_it():
    x = _points([1.0], 10)
    with pytest.raises(TypeError, match="fn must be callable, got str"):
        P.mobius_fn_apply("tanh", x)
    with pytest.raises(TypeError, match="fn_result must be a torch.Tensor, got list"):
        P.mobius_fn_apply(torch.Tensor.tolist, x)
    with pytest.raises(ValueError, match="fn_result must be a floating-point tensor, got dtype torch.int64"):
        P.mobius_fn_apply(_round_down, x)


def _round_down(u):
    return u.long()

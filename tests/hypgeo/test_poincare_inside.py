"""Every op that returns a point returns it inside the default boundary ``sqrt(c)|y| <= 1 - eps(dtype)`` (or the
user's maximum radius), measured in float64 on the rounded coordinates, for finite inputs anywhere (near the
boundary, beyond it, huge tangent vectors), along diameters and in random directions, in float32, float64, float16
and bfloat16, for any curvature. On the code before issue 12 these failed: expmap, geodesic, project (and its
idempotence) in every dtype.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.autograd.forward_ad as fwAD
from hypothesis import given, settings
from hypothesis import strategies as st

from hypgeo import lorentz, poincare as P
from hypgeo._limits import boundary_margin, max_radius, radius_to_norm
from hypgeo.nn import HyperbolicAttention, MobiusLinear, ToPoincare
from tests.hypgeo.strategies import ALL_CURVATURES, directions

DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16]
F64 = torch.float64


def outside(y: torch.Tensor, c: float, m: float | None = None) -> int:
    """How many rows of ``y`` have ``sqrt(c)|y| > m`` (default: the boundary of ``y``'s dtype), in float64."""
    m = 1.0 - boundary_margin(y.dtype) if m is None else m
    assert torch.isfinite(y).all()
    return int((math.sqrt(c) * torch.linalg.vector_norm(y.to(F64), dim=-1) > m).sum())


def near_boundary(n: int, d: int, c: float, dtype: torch.dtype, seed: int, diameter: bool) -> torch.Tensor:
    """``n`` points within 3 units of the dtype's boundary radius, a few beyond the sphere (norm up to 1.5/sqrt c):
    random directions, or all on one axis (``diameter``), so that sums and steps run along a diameter."""
    g = torch.Generator().manual_seed(seed)
    top = max_radius(1.0, dtype)
    r = top - 3.0 * torch.rand(n, 1, generator=g, dtype=F64)
    u = directions((n, d), seed, F64)
    if diameter:
        u = torch.zeros(n, d, dtype=F64)
        u[:, 0] = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0)
    x = torch.tanh(r / 2) * u
    x[: max(1, n // 8)] *= 1.0 + 0.5 * torch.rand(max(1, n // 8), 1, generator=g, dtype=F64) / torch.tanh(r[: max(1, n // 8)] / 2)
    return (x / math.sqrt(c)).to(dtype)


def steps(x: torch.Tensor, c: float, seed: int, diameter: bool) -> torch.Tensor:
    """Tangent vectors at ``x`` of Riemannian length up to three boundary radii, half of them pointing inward
    (``-x``: through the origin to the far side), and a few of Euclidean norm 1e30."""
    g = torch.Generator().manual_seed(seed + 7)
    n, d = x.shape
    lam = P.conformal_factor(x.to(F64), c=c, keepdim=True)
    length = 3.0 * max_radius(c, x.dtype) * torch.rand(n, 1, generator=g, dtype=F64)
    u = -x.to(F64) if diameter else directions((n, d), seed + 8, F64)
    u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp_min(1e-300)
    if not diameter:
        u = torch.where(torch.rand(n, 1, generator=g) < 0.5, u, -x.to(F64) / torch.linalg.vector_norm(x.to(F64), dim=-1, keepdim=True))
    v = u * length / lam
    v[: max(1, n // 10)] = u[: max(1, n // 10)] * 1e30
    return v.to(x.dtype).nan_to_num(posinf=torch.finfo(x.dtype).max / 4, neginf=-torch.finfo(x.dtype).max / 4)


CASE = dict(dtype=st.sampled_from(DTYPES), c=ALL_CURVATURES, seed=st.integers(0, 2**20), diameter=st.booleans())


@settings(max_examples=40, deadline=None)
@given(**CASE)
def test_expmap_and_geodesic_stay_inside(dtype, c, seed, diameter):
    x = near_boundary(64, 6, c, dtype, seed, diameter)
    v = steps(x, c, seed, diameter)
    assert outside(P.expmap(x, v, c=c), c) == 0
    y = near_boundary(64, 6, c, dtype, seed + 1, diameter)
    for t in (-3.0, -1.0, 0.25, 0.75, 1.0, 2.0, 5.0, 100.0):
        assert outside(P.geodesic(t, x, y, c=c), c) == 0, t
    assert outside(P.geodesic(torch.linspace(-2, 3, 64, dtype=dtype)[:, None], x, -y, c=c), c) == 0


@settings(max_examples=40, deadline=None)
@given(**CASE)
def test_gyrovector_ops_stay_inside(dtype, c, seed, diameter):
    x = near_boundary(64, 6, c, dtype, seed, diameter)
    y = near_boundary(64, 6, c, dtype, seed + 1, diameter)
    for z in (y, -x, -y):
        assert outside(P.mobius_add(x, z, c=c), c) == 0
        assert outside(P.mobius_sub(x, z, c=c), c) == 0
        assert outside(P.mobius_coadd(x, z, c=c), c) == 0
        assert outside(P.mobius_cosub(x, z, c=c), c) == 0
    for r in (-1e6, -1.0, 0.5, 2.0, 1e6):
        assert outside(P.mobius_scalar_mul(r, x, c=c), c) == 0
    m = torch.randn(5, 6, generator=torch.Generator().manual_seed(seed)).to(dtype) * 100
    assert outside(P.mobius_matvec(m, x, c=c), c) == 0
    assert outside(P.mobius_pointwise_mul(m[0], x, c=c), c) == 0
    big = torch.finfo(dtype).max / 4
    assert outside(P.expmap0((P.logmap0(x, c=c).to(F64) * 1e3).clamp(-big, big).to(dtype), c=c), c) == 0


@settings(max_examples=30, deadline=None)
@given(**CASE)
def test_midpoints_stay_inside(dtype, c, seed, diameter):
    x = near_boundary(48, 6, c, dtype, seed, diameter).view(4, 12, 6)
    w = torch.rand(4, 3, 12, generator=torch.Generator().manual_seed(seed)).to(dtype)
    assert outside(P.weighted_midpoint(x, w[:, 0], c=c), c) == 0
    assert outside(P.attention_midpoint(x, w, c=c), c) == 0


@settings(max_examples=40, deadline=None)
@given(dtype=st.sampled_from(DTYPES), c=ALL_CURVATURES, seed=st.integers(0, 2**20), scale=st.sampled_from([1.0, 3.0, 1e30]))
def test_project_is_inside_and_idempotent_bit_for_bit(dtype, c, seed, scale):
    g = torch.Generator().manual_seed(seed)
    big = torch.finfo(dtype).max / 16
    x = (torch.randn(200, 7, generator=g, dtype=F64) * scale / math.sqrt(c)).clamp(-big, big).to(dtype)
    x = torch.cat([x, near_boundary(56, 7, c, dtype, seed, False)])
    p = P.project(x, c=c)
    assert outside(p, c) == 0
    assert torch.equal(P.project(p, c=c), p)
    inside = math.sqrt(c) * torch.linalg.vector_norm(x.to(F64), dim=-1) <= 1.0 - boundary_margin(dtype)
    assert torch.equal(p[inside], x[inside])  # points inside are returned bit for bit
    rmax = 0.5 * max_radius(1.0, dtype)
    q = P.project(x, c=c, max_radius=rmax / math.sqrt(c))
    assert outside(q, c, m=math.sqrt(c) * radius_to_norm(rmax / math.sqrt(c), c)) == 0
    assert torch.equal(P.project(q, c=c, max_radius=rmax / math.sqrt(c)), q)


@settings(max_examples=30, deadline=None)
@given(dtype=st.sampled_from([torch.float32, torch.float64]), c=ALL_CURVATURES, seed=st.integers(0, 2**20))
def test_conversions_back_to_the_ball_stay_inside(dtype, c, seed):
    x = near_boundary(64, 5, c, dtype, seed, False)
    x = P.project(x, c=c)
    assert outside(lorentz.lorentz_to_poincare(lorentz.poincare_to_lorentz(x.to(F64), c=c).to(dtype), c=c), c) == 0
    k = lorentz.poincare_to_klein(x.to(F64), c=c).to(F64)
    k = k * ((1 - 1e-12) / torch.clamp_min(math.sqrt(c) * torch.linalg.vector_norm(k, dim=-1, keepdim=True), 1 - 1e-12))
    assert outside(lorentz.klein_to_poincare(k.to(dtype) if dtype == F64 else k, c=c).to(dtype), c) == 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("c", [0.1, 1.0, 7.0])
def test_layer_outputs_stay_inside(dtype, c):
    torch.manual_seed(0)
    x = P.project(torch.randn(2, 9, 16, dtype=dtype) * 50, c=c)
    layers = [ToPoincare(c=c), MobiusLinear(16, 16, c=c), HyperbolicAttention(16, 4, c)]
    for layer in layers:
        layer = layer.to(dtype)
        with torch.no_grad():
            for p in layer.parameters():
                p.mul_(30.0)
        inp = torch.randn(2, 9, 16, dtype=dtype) * 1e3 if isinstance(layer, ToPoincare) else x
        assert outside(layer(inp), c) == 0, type(layer).__name__


@settings(max_examples=20, deadline=None)
@given(**CASE)
def test_point_ops_stay_inside_in_traced_and_transformed_programs(dtype, c, seed, diameter):
    """The reference form that torch.compile / torch.export / torch.func / forward-mode AD run (one final pass
    without a data-dependent test) keeps points inside too. Old code (issue 13's one pass, factor ``m/|y|``): a
    row a fraction of an ulp beyond the boundary kept its factor rounded to 1 and stayed outside (hundreds of rows
    per op here, ``project`` included)."""
    x = near_boundary(64, 6, c, dtype, seed, diameter)
    y = near_boundary(64, 6, c, dtype, seed + 1, diameter)
    v = steps(x, c, seed, diameter)
    with fwAD.dual_level():  # inputs with tangents: plain_autograd() holds, the ops take their reference form
        x, y, v = (fwAD.make_dual(t, torch.ones_like(t)) for t in (x, y, v))
        results = {
            "expmap": P.expmap(x, v, c=c),
            "expmap0": P.expmap0(v, c=c),
            "mobius_add": P.mobius_add(x, -y, c=c),
            "mobius_sub": P.mobius_sub(x, y, c=c),
            "mobius_coadd": P.mobius_coadd(x, -x, c=c),
            "mobius_scalar_mul": P.mobius_scalar_mul(1e6, x, c=c),
            "geodesic": P.geodesic(2.0, x, y, c=c),
            "project": P.project(x * 3, c=c),
            "weighted_midpoint": P.weighted_midpoint(x.view(4, 16, 6), c=c),
        }
    for name, out in results.items():
        assert outside(out, c) == 0, name
    assert outside(torch.func.vmap(lambda r: P.project(r * 3, c=c))(x), c) == 0

"""Exponential/logarithmic maps, parallel transport and geodesics of hypgeo.poincare (float64, property-based)."""

import math

import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import poincare as P
from tests.hypgeo.strategies import CURVATURES, points, shapes, tangents


def pts(data, shape, c, r=5.0):
    """Points up to hyperbolic radius r / sqrt(c) (isometric to radius r at c = 1)."""
    return data.draw(points(shape, c, max_r=r / math.sqrt(c)))


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_exp_log_inverse_at_any_base(data, shape, c):
    x, y = pts(data, shape, c), pts(data, shape, c)
    u = P.logmap(x, y, c=c)
    back = P.expmap(x, u, c=c)
    assert P.dist(back, y, c=c).max().item() < 1e-6
    # log_x exp_x v = v for tangent vectors of moderate Riemannian norm
    v = data.draw(tangents(shape, lo=-4, hi=0.5)) / P.conformal_factor(x, c=c, keepdim=True) / math.sqrt(c)
    torch.testing.assert_close(P.logmap(x, P.expmap(x, v, c=c), c=c), v, rtol=1e-6, atol=1e-12)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_exp0_log0_are_the_maps_at_the_origin(data, shape, c):
    y = pts(data, shape, c, 8.0)
    zero = torch.zeros_like(y)
    torch.testing.assert_close(P.logmap0(y, c=c), P.logmap(zero, y, c=c), rtol=1e-10, atol=1e-14)
    torch.testing.assert_close(P.expmap0(P.logmap0(y, c=c), c=c), y, rtol=1e-9, atol=1e-14)
    v = data.draw(tangents(shape, lo=-6, hi=0.8)) / math.sqrt(c)
    torch.testing.assert_close(P.expmap0(v, c=c), P.expmap(zero, v, c=c), rtol=1e-10, atol=1e-14)
    torch.testing.assert_close(P.logmap0(P.expmap0(v, c=c), c=c), v, rtol=1e-8, atol=1e-14)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_norm_of_log_is_distance(data, shape, c):
    x, y = pts(data, shape, c, 8.0), pts(data, shape, c, 8.0)
    d = P.dist(x, y, c=c)
    torch.testing.assert_close(P.norm(x, P.logmap(x, y, c=c), c=c), d, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(
        P.inner(x, P.logmap(x, y, c=c), c=c), d.square(), rtol=1e-9, atol=1e-12
    )
    torch.testing.assert_close(P.dist0(y, c=c), P.norm(torch.zeros_like(y), P.logmap0(y, c=c), c=c))


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_parallel_transport_preserves_inner_products(data, shape, c):
    x, y = pts(data, shape, c), pts(data, shape, c)
    u, v = data.draw(tangents(shape)), data.draw(tangents(shape))
    pu, pv = P.parallel_transport(x, y, u, c=c), P.parallel_transport(x, y, v, c=c)
    ref = P.inner(x, u, v, c=c)
    scale = (P.norm(x, u, c=c) * P.norm(x, v, c=c)).clamp_min(1e-300)
    assert ((P.inner(y, pu, pv, c=c) - ref).abs() / scale).max().item() < 1e-8
    # round trip and transport along the geodesic: P(log_x y) = -log_y x
    torch.testing.assert_close(P.parallel_transport(y, x, pu, c=c), u, rtol=1e-7, atol=1e-12)
    torch.testing.assert_close(
        P.parallel_transport(x, y, P.logmap(x, y, c=c), c=c), -P.logmap(y, x, c=c), rtol=1e-6, atol=1e-10
    )


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_transp0_is_transport_from_the_origin(data, shape, c):
    y = pts(data, shape, c)
    v = data.draw(tangents(shape))
    ref = P.parallel_transport(torch.zeros_like(y), y, v, c=c)
    torch.testing.assert_close(P.transp0(y, v, c=c), ref, rtol=1e-10, atol=1e-14)


@given(data=st.data(), shape=shapes(), c=CURVATURES, t=st.floats(0.0, 1.0))
def test_geodesic_endpoints_and_constant_speed(data, shape, c, t):
    x, y = pts(data, shape, c), pts(data, shape, c)
    d = P.dist(x, y, c=c)
    assert P.dist(P.geodesic(0.0, x, y, c=c), x, c=c).max().item() < 1e-9
    assert P.dist(P.geodesic(1.0, x, y, c=c), y, c=c).max().item() < 1e-6
    g = P.geodesic(t, x, y, c=c)
    torch.testing.assert_close(P.dist(x, g, c=c), t * d, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(P.dist(g, y, c=c), (1 - t) * d, rtol=1e-6, atol=1e-6)
    # gyro form: x (+) (t (x) ((-x) (+) y))
    gyro = P.mobius_add(x, P.mobius_scalar_mul(t, P.mobius_add(-x, y, c=c), c=c), c=c)
    assert P.dist(g, gyro, c=c).max().item() < 1e-6


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_conformal_factor_closed_form(data, shape, c):
    x = pts(data, shape, c)
    ref = 2 / (1 - c * x.square().sum(-1))
    torch.testing.assert_close(P.conformal_factor(x, c=c), ref, rtol=1e-9, atol=0)
    assert P.conformal_factor(x, c=c, keepdim=True).shape == x.shape[:-1] + (1,)


@given(data=st.data(), shape=shapes(max_dim=16), c=CURVATURES)
def test_dim_argument_matches_the_last_axis(data, shape, c):
    """Every op with a vector axis other than the last gives the transposed result of the last-axis op."""
    shape = (2,) + shape  # at least two axes
    x, y = pts(data, shape, c), pts(data, shape, c)
    v = data.draw(tangents(shape))
    m = torch.randn(3, shape[-1], generator=torch.Generator().manual_seed(0), dtype=x.dtype)
    t = lambda a: a.movedim(-1, 0)  # noqa: E731  vectors along dim 0
    point_ops = {
        "mobius_add": lambda a, b, d: P.mobius_add(a, b, c=c, dim=d),
        "mobius_sub": lambda a, b, d: P.mobius_sub(a, b, c=c, dim=d),
        "logmap": lambda a, b, d: P.logmap(a, b, c=c, dim=d),
        "expmap": lambda a, b, d: P.expmap(a, b / 10, c=c, dim=d),
        "gyration": lambda a, b, d: P.gyration(a, b, a - b, c=c, dim=d),
        "parallel_transport": lambda a, b, d: P.parallel_transport(a, b, b - a, c=c, dim=d),
        "transp0": lambda a, b, d: P.transp0(a, b, c=c, dim=d),
        "geodesic": lambda a, b, d: P.geodesic(0.4, a, b, c=c, dim=d),
        "expmap0": lambda a, b, d: P.expmap0(b, c=c, dim=d),
        "logmap0": lambda a, b, d: P.logmap0(a, c=c, dim=d),
        "project": lambda a, b, d: P.project(b, c=c, max_radius=1.0, dim=d),
        "mobius_scalar_mul": lambda a, b, d: P.mobius_scalar_mul(1.5, a, c=c, dim=d),
        "mobius_matvec": lambda a, b, d: P.mobius_matvec(m, a, c=c, dim=d),
    }
    for name, op in point_ops.items():
        torch.testing.assert_close(op(t(x), t(y), 0), t(op(x, y, -1)), msg=lambda s, name=name: f"{name}: {s}")
    row_ops = {
        "dist": lambda a, b, d: P.dist(a, b, c=c, dim=d),
        "dist0": lambda a, b, d: P.dist0(a, c=c, dim=d),
        "inner": lambda a, b, d: P.inner(a, b, c=c, dim=d),
        "norm": lambda a, b, d: P.norm(a, b, c=c, dim=d),
        "conformal_factor": lambda a, b, d: P.conformal_factor(a, c=c, dim=d),
        "dist2plane": lambda a, b, d: P.dist2plane(a, b, a + 1.0, c=c, dim=d),
    }
    for name, op in row_ops.items():
        b = v if name in ("inner", "norm") else y
        torch.testing.assert_close(op(t(x), t(b), 0), op(x, b, -1), msg=lambda s, name=name: f"{name}: {s}")
    # weighted midpoint: points along one axis, vectors along another
    torch.testing.assert_close(
        P.weighted_midpoint(t(x), c=c, dim=0, reducedim=1), t(P.weighted_midpoint(x, c=c, dim=-1, reducedim=0))
    )

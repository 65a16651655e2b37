"""Distances, gyroplanes and midpoints of hypgeo.poincare: metric axioms and invariances (float64)."""

import math

import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import poincare as P
from tests.hypgeo.strategies import CURVATURES, points, shapes

F64 = torch.float64


def pts(data, shape, c, r=8.0):
    """Points up to hyperbolic radius r / sqrt(c) (isometric to radius r at c = 1)."""
    return data.draw(points(shape, c, max_r=r / math.sqrt(c)))


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_symmetry_identity_and_triangle_inequality(data, shape, c):
    x, y, z = pts(data, shape, c), pts(data, shape, c), pts(data, shape, c)
    dxy, dyz, dxz = P.dist(x, y, c=c), P.dist(y, z, c=c), P.dist(x, z, c=c)
    assert torch.equal(dxy, P.dist(y, x, c=c))
    assert P.dist(x, x, c=c).abs().max().item() == 0.0
    assert (dxy >= 0).all()
    assert (dxz <= (dxy + dyz) * (1 + 1e-12) + 1e-12).all()


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_left_mobius_translation_is_an_isometry(data, shape, c):
    a, x, y = pts(data, shape, c, 4.0), pts(data, shape, c, 5.0), pts(data, shape, c, 5.0)
    d = P.dist(x, y, c=c)
    dt = P.dist(P.mobius_add(a, x, c=c), P.mobius_add(a, y, c=c), c=c)
    torch.testing.assert_close(dt, d, rtol=1e-6, atol=1e-9)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_dist_matches_artanh_form_and_dist0(data, shape, c):
    x, y = pts(data, shape, c, 5.0), pts(data, shape, c, 5.0)
    sc = math.sqrt(c)
    ref = 2 / sc * torch.atanh(sc * P.mobius_add(-x, y, c=c).norm(dim=-1))
    torch.testing.assert_close(P.dist(x, y, c=c), ref, rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(P.dist0(y, c=c), P.dist(torch.zeros_like(y), y, c=c))
    assert P.dist(x, y, c=c, keepdim=True).shape == x.shape[:-1] + (1,)


@given(data=st.data(), b=st.integers(1, 3), n=st.integers(1, 6), m=st.integers(1, 6), d=st.integers(1, 16), c=CURVATURES)
def test_cdist_is_pairwise_dist(data, b, n, m, d, c):
    x, y = pts(data, (b, n, d), c), pts(data, (b, m, d), c)
    ref = P.dist(x.unsqueeze(-2), y.unsqueeze(-3), c=c)
    out = P.cdist(x, y, c=c)
    assert out.shape == (b, n, m)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-14)
    assert P.cdist(x, x, c=c).diagonal(dim1=-2, dim2=-1).abs().max().item() == 0.0


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_dist2plane_vanishes_on_the_plane_and_is_invariant(data, shape, c):
    p, x = pts(data, shape, c, 4.0), pts(data, shape, c, 4.0)
    g = torch.Generator().manual_seed(shape[-1])
    a = torch.randn(shape, generator=g, dtype=F64)
    # the plane through p with normal a contains exp_p(w) for w orthogonal to a
    w = torch.randn(shape, generator=g, dtype=F64)
    w = w - (w * a).sum(-1, keepdim=True) / a.square().sum(-1, keepdim=True) * a
    if shape[-1] > 1:  # in 1-D the plane is the point p itself
        w = w / w.norm(dim=-1, keepdim=True) / math.sqrt(c)
        on_plane = P.expmap(p, 1.5 * w / P.conformal_factor(p, c=c, keepdim=True), c=c)
        assert P.dist2plane(on_plane, p, a, c=c).max().item() < 1e-9 / math.sqrt(c)
    assert P.dist2plane(p, p, a, c=c).max().item() == 0.0
    # a point reached from p along the normal is at the geodesic distance from the plane
    t = 0.7 / math.sqrt(c)
    along = P.expmap(p, t * a / P.norm(p, a, c=c, keepdim=True), c=c)
    torch.testing.assert_close(P.dist2plane(along, p, a, c=c), torch.full(shape[:-1], t, dtype=F64), rtol=1e-7, atol=1e-9)
    signed = P.dist2plane(x, p, a, c=c, signed=True)
    torch.testing.assert_close(signed.abs(), P.dist2plane(x, p, a, c=c))
    torch.testing.assert_close(P.dist2plane(x, p, -a, c=c, signed=True), -signed)


@given(data=st.data(), b=st.integers(1, 3), n=st.integers(1, 6), d=st.integers(1, 16), c=CURVATURES)
def test_weighted_midpoint(data, b, n, d, c):
    x = pts(data, (b, n, d), c, 4.0)
    m = P.weighted_midpoint(x, c=c)
    assert m.shape == (b, d)
    # a single point (or repeated points) is its own midpoint
    torch.testing.assert_close(P.weighted_midpoint(x[:, :1], c=c), x[:, 0], rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(P.weighted_midpoint(x[:, :1].expand(b, 3, d), c=c), x[:, 0], rtol=1e-9, atol=1e-12)
    # two points: the geodesic midpoint; weights (1, 0) select the first point
    two = x[:, :1].expand(b, 2, d).clone()
    two[:, 1] = pts(data, (b, d), c, 4.0)
    torch.testing.assert_close(P.weighted_midpoint(two, c=c), P.geodesic(0.5, two[:, 0], two[:, 1], c=c), rtol=1e-7, atol=1e-10)
    torch.testing.assert_close(
        P.weighted_midpoint(two, torch.tensor([1.0, 0.0], dtype=F64), c=c), two[:, 0], rtol=1e-9, atol=1e-12
    )
    # equivariance under left Mobius translation
    a = pts(data, (b, 1, d), c, 2.0)
    lhs = P.weighted_midpoint(P.mobius_add(a, x, c=c), c=c)
    rhs = P.mobius_add(a[:, 0], m, c=c)
    assert P.dist(lhs, rhs, c=c).max().item() < 1e-6
    assert P.weighted_midpoint(x, c=c, keepdim=True).shape == (b, 1, d)

"""NaN/Inf-freedom (forward and backward), range of the default boundary, and the out-of-ball policy."""

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import poincare as P
from hypgeo._limits import max_norm, max_radius
from tests.hypgeo.strategies import ALL_CURVATURES, directions

DTYPES = [torch.float32, torch.float64]


def special_points(d, c, dtype, seed=0):
    """0, mid-ball, the default boundary, the sphere itself, their negatives: (9, d)."""
    u = directions((d,), seed, torch.float64)
    w = directions((d,), seed + 1, torch.float64)
    sc = math.sqrt(c)
    m = max_norm(c, dtype)
    rows = [0 * u, 0.5 / sc * u, m * u, -m * u, u / sc, -u / sc, m * w, 1e-20 * u, 0.999 / sc * w]
    return torch.stack(rows).to(dtype)


def special_tangents(d, dtype, seed=0):
    u = directions((d,), seed + 2, torch.float64)
    return torch.stack([0 * u] + [s * u for s in (1e-30, 1e-10, 1.0, 1e10, 1e30)]).to(dtype)


def all_pairs(a, b):
    i, j = torch.meshgrid(torch.arange(a.shape[0]), torch.arange(b.shape[0]), indexing="ij")
    return a[i.flatten()], b[j.flatten()]


def finite_fwd_bwd(fn, *args):
    args = [a.detach().clone().requires_grad_(True) for a in args]
    out = fn(*args)
    assert torch.isfinite(out).all(), out
    grads = torch.autograd.grad(out.sum(), args, allow_unused=True)
    for g in grads:
        assert g is None or torch.isfinite(g).all(), g
    return out


POINT_PAIR_OPS = {
    "mobius_add": lambda x, y, c: P.mobius_add(x, y, c=c),
    "mobius_sub": lambda x, y, c: P.mobius_sub(x, y, c=c),
    "logmap": lambda x, y, c: P.logmap(x, y, c=c),
    "dist": lambda x, y, c: P.dist(x, y, c=c),
    "cdist": lambda x, y, c: P.cdist(x.unsqueeze(-2), y.unsqueeze(-2), c=c),
    "gyration": lambda x, y, c: P.gyration(x, y, x - y, c=c),
    "parallel_transport": lambda x, y, c: P.parallel_transport(x, y, y + 1.0, c=c),
    "geodesic": lambda x, y, c: P.geodesic(0.3, x, y, c=c),
    "dist2plane": lambda x, y, c: P.dist2plane(x, y, x + 1.0, c=c),
    "midpoint": lambda x, y, c: P.weighted_midpoint(torch.stack([x, y], dim=-2), c=c),
    "attention_midpoint": lambda x, y, c: P.attention_midpoint(
        torch.stack([x, y], dim=-2), torch.tensor([[1.0, 1.0], [1.0, 0.0], [0.2, 3.0]], dtype=x.dtype), c=c
    ),
}
POINT_TANGENT_OPS = {
    "expmap": lambda x, v, c: P.expmap(x, v, c=c),
    "norm": lambda x, v, c: P.norm(x, v, c=c),
    "transp0": lambda x, v, c: P.transp0(x, v, c=c),
    "parallel_transport": lambda x, v, c: P.parallel_transport(x, x.flip(0), v, c=c),
    "gyration": lambda x, v, c: P.gyration(x, x.flip(0), v, c=c),
}
POINT_OPS = {
    "logmap0": lambda x, c: P.logmap0(x, c=c),
    "dist0": lambda x, c: P.dist0(x, c=c),
    "conformal_factor": lambda x, c: P.conformal_factor(x, c=c),
    "project": lambda x, c: P.project(x, c=c),
    "project_r": lambda x, c: P.project(x, c=c, max_radius=3.0),
    "mobius_scalar_mul": lambda x, c: P.mobius_scalar_mul(2.5, x, c=c),
    "mobius_scalar_mul_neg": lambda x, c: P.mobius_scalar_mul(-1e3, x, c=c),
    "mobius_matvec": lambda x, c: P.mobius_matvec(3 * torch.eye(x.shape[-1], dtype=x.dtype), x, c=c),
    "inner": lambda x, c: P.inner(x, x + 1.0, c=c),
}


@pytest.mark.parametrize("dtype", DTYPES)
@given(c=ALL_CURVATURES, d=st.integers(1, 64), seed=st.integers(0, 1000))
def test_no_nan_or_inf_forward_or_backward(dtype, c, d, seed):
    pts = special_points(d, c, dtype, seed)
    vec = special_tangents(d, dtype, seed)
    x, y = all_pairs(pts, pts)
    for name, op in POINT_PAIR_OPS.items():
        finite_fwd_bwd(lambda a, b, op=op: op(a, b, c), x, y)
    x, v = all_pairs(pts, vec)
    for name, op in POINT_TANGENT_OPS.items():
        if name in ("norm", "parallel_transport", "gyration"):
            # the value is finite, but its gradient w.r.t. the base point scales like lambda^2 |v| (norm) or
            # |v| / gap^2 (transport near v = -u): the true value overflows float32 at |v| = 1e30, so only the
            # forward is checked at the largest vectors.
            assert torch.isfinite(op(x, v, c)).all()
            small = v.norm(dim=-1, dtype=torch.float64) < 1e20
            finite_fwd_bwd(lambda a, b, op=op: op(a, b, c), x[small], v[small])
        else:
            finite_fwd_bwd(lambda a, b, op=op: op(a, b, c), x, v)
    finite_fwd_bwd(lambda b: P.expmap0(b, c=c), vec)
    for name, op in POINT_OPS.items():
        finite_fwd_bwd(lambda a, op=op: op(a, c), pts)


@pytest.mark.parametrize("dtype", DTYPES)
def test_curvature_tensor_gradient_is_finite_at_the_edges(dtype):
    pts = special_points(8, 1.0, dtype)
    x, y = all_pairs(pts, pts)
    for cval in (1e-6, 1.0, 1e3):
        c = torch.tensor(cval, dtype=dtype, requires_grad=True)
        xs, ys = x * (1 / math.sqrt(cval)), y * (1 / math.sqrt(cval))
        out = P.dist(xs, ys, c=c).sum() + P.mobius_add(xs, ys, c=c).sum() + P.logmap0(xs, c=c).sum()
        out = out + P.expmap0(special_tangents(8, dtype), c=c).sum()
        (g,) = torch.autograd.grad(out, c)
        assert torch.isfinite(g), (cval, g)


@pytest.mark.parametrize("dtype, floor", [(torch.float32, 16.0), (torch.float64, 36.0)])
@pytest.mark.parametrize("c", [1e-3, 1.0, 10.0])
def test_range_of_the_default_boundary(dtype, floor, c):
    assert max_radius(c, dtype) * math.sqrt(c) >= floor + 0.5
    d = 64
    u = directions((32, d), 3, torch.float64)
    # Points produced at the boundary: expmap0 of huge vectors, projections, sums and multiples of boundary
    # points. In float32 they are strictly inside the ball (checked in float64) at distance >= 16. In float64
    # the stored point's own rounding moves its gap by a few ulps (the boundary sits 2 ulps below the sphere),
    # so the distance is checked against 36 at c = 1 and 35.5 otherwise (see docs/numerics.md).
    if dtype == torch.float64 and c != 1.0:
        floor = 35.5
    y = P.expmap0((u * 1e30).to(dtype), c=c)
    for z in (
        y,
        P.project((u / math.sqrt(c)).to(dtype), c=c),
        P.mobius_add(y, y, c=c),
        P.mobius_scalar_mul(1e6, P.expmap0(u.to(dtype), c=c), c=c),
        P.expmap(y, (u * 1e30).to(dtype), c=c),
    ):
        if dtype == torch.float32:
            assert (torch.linalg.vector_norm(z, dim=-1, dtype=torch.float64) * math.sqrt(c) < 1).all()
        r = P.dist0(z, c=c).double() * math.sqrt(c)
        assert torch.isfinite(r).all()
        assert (r >= floor).all(), r.min()


@pytest.mark.parametrize("dtype", DTYPES)
def test_distances_resolve_points_near_the_boundary(dtype):
    # two points near the boundary, a float step apart radially, are at a positive finite distance, and
    # d(0, x) grows with the radius up to the boundary
    u = directions((1,), 0, torch.float64)
    radii = torch.linspace(1.0, max_radius(1.0, dtype) - 0.2, 40, dtype=torch.float64)
    x = (torch.tanh(radii / 2)[:, None] * u).to(dtype)
    d0 = P.dist0(x).double()
    assert (d0.diff() > 0).all()
    # reference: artanh of the stored (rounded) norm, evaluated in float64 (exact for float32 points)
    ref = 2 * torch.atanh(x.double().abs().flatten())
    torch.testing.assert_close(d0, ref, rtol=1e-6 if dtype == torch.float32 else 1e-9, atol=0)


def test_project_policy():
    c = 2.0
    u = directions((5, 7), 0, torch.float64)
    outside = u * torch.tensor([0.1, 0.9, 1.0, 3.0, 1e30], dtype=torch.float64)[:, None] / math.sqrt(c)
    p = P.project(outside, c=c)
    n = torch.linalg.vector_norm(p, dim=-1)
    # inside points are untouched; points on or outside the sphere move to the default boundary, same direction
    torch.testing.assert_close(p[:2], outside[:2], rtol=0, atol=0)
    torch.testing.assert_close(n[2:], torch.full((3,), max_norm(c, torch.float64), dtype=torch.float64))
    torch.testing.assert_close(p[2:] / n[2:, None], u[2:])
    # a chosen maximum radius caps the hyperbolic distance from the origin
    q = P.project(outside, c=c, max_radius=2.0)
    torch.testing.assert_close(P.dist0(q, c=c)[1:], torch.full((4,), 2.0, dtype=torch.float64))
    assert P.dist0(q, c=c)[0] < 2.0
    # projected points are valid inputs everywhere: finite distances
    assert torch.isfinite(P.dist(p, p.flip(0), c=c)).all()


def test_ops_on_points_outside_the_ball_stay_finite():
    # documented policy: such inputs are not meaningful but never produce NaN/Inf
    x = torch.tensor([[2.0, 0.0], [0.0, -5.0]])
    for out in (P.dist0(x), P.logmap0(x), P.mobius_add(x, x), P.dist(x, x.flip(0)), P.expmap(x, x)):
        assert torch.isfinite(out).all()


@pytest.mark.parametrize("radius", [8.0, 12.0, 16.0])
def test_float32_parallel_transport_is_an_isometry_near_the_boundary(radius):
    """lambda_y |P_{x->y} v| = lambda_x |v| for float32 points at large radius (Riemannian Adam transports its
    momentum with this op every step; a float32 gyration with cancelling terms once broke this by factors up to
    1e6 at radius 16.5)."""
    g = torch.Generator().manual_seed(0)
    n = 500
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    x = P.project((dirs * math.tanh(radius / 2)).float())
    step = 1e-3 * torch.randn(n, 3, generator=g) / P.conformal_factor(x, keepdim=True)
    y = P.project(x + step)
    v = torch.randn(n, 3, generator=g)
    pv = P.parallel_transport(x, y, v).double()
    ratio = (
        P.conformal_factor(y.double()) * pv.norm(dim=-1)
        / (P.conformal_factor(x.double()) * v.double().norm(dim=-1))
    )
    assert torch.isfinite(ratio).all()
    assert (ratio - 1).abs().max() < 1e-3, (ratio.min(), ratio.max())

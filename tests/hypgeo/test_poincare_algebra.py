"""Gyrogroup axioms and scalar/matrix multiplication laws of hypgeo.poincare (float64, property-based)."""

import math

import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import poincare as P
from tests.hypgeo.strategies import CURVATURES, points, shapes

F64 = torch.float64
# Points for identities: moderate radii (composed maps amplify rounding exponentially in the radius). Radii are
# given in units of 1/sqrt(c): the configuration is then isometric to one at c = 1.
R_ID = 5.0


def pts(data, shape, c, r=R_ID):
    return data.draw(points(shape, c, max_r=r / math.sqrt(c)))


def assert_same_point(a, b, c, tol=1e-7):
    """Two points agree when their hyperbolic distance is below ``tol`` (scale-free near the boundary)."""
    d = P.dist(a, b, c=c)
    assert torch.isfinite(d).all()
    assert d.max().item() <= tol, d.max().item()


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_left_identity_and_left_inverse(data, shape, c):
    x = pts(data, shape, c)
    torch.testing.assert_close(P.mobius_add(torch.zeros_like(x), x, c=c), x, rtol=1e-12, atol=0)
    torch.testing.assert_close(P.mobius_add(x, torch.zeros_like(x), c=c), x, rtol=1e-12, atol=0)
    assert P.mobius_add(-x, x, c=c).abs().max().item() == 0.0
    assert P.mobius_sub(x, x, c=c).abs().max().item() == 0.0


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_gyroassociativity(data, shape, c):
    a, b, d = (pts(data, shape, c) for _ in range(3))
    lhs = P.mobius_add(a, P.mobius_add(b, d, c=c), c=c)
    rhs = P.mobius_add(P.mobius_add(a, b, c=c), P.gyration(a, b, d, c=c), c=c)
    assert_same_point(lhs, rhs, c, tol=1e-6)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_gyration_closed_form_matches_its_definition(data, shape, c):
    u, v, w = (pts(data, shape, c) for _ in range(3))
    by_def = P.mobius_add(-P.mobius_add(u, v, c=c), P.mobius_add(u, P.mobius_add(v, w, c=c), c=c), c=c)
    assert_same_point(P.gyration(u, v, w, c=c), by_def, c, tol=1e-6)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_left_loop_property(data, shape, c):
    a, b, w = (pts(data, shape, c) for _ in range(3))
    lhs = P.gyration(a, b, w, c=c)
    rhs = P.gyration(P.mobius_add(a, b, c=c), b, w, c=c)
    torch.testing.assert_close(lhs, rhs, rtol=1e-7, atol=1e-9 / c**0.5)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_gyrocommutative_law(data, shape, c):
    a, b = (pts(data, shape, c) for _ in range(2))
    ab = P.mobius_add(a, b, c=c)
    ba_gyr = P.gyration(a, b, P.mobius_add(b, a, c=c), c=c)
    assert_same_point(ab, ba_gyr, c, tol=1e-6)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_gyration_is_an_isometry_of_the_euclidean_norm(data, shape, c):
    a, b, w = (pts(data, shape, c) for _ in range(3))
    gw = P.gyration(a, b, w, c=c)
    torch.testing.assert_close(gw.norm(dim=-1), w.norm(dim=-1), rtol=1e-9, atol=1e-12)


@given(
    data=st.data(),
    shape=shapes(),
    c=CURVATURES,
    r1=st.floats(-2, 2),
    r2=st.floats(-2, 2),
)
def test_scalar_multiplication_laws(data, shape, c, r1, r2):
    # |r1 r2| <= 4 and radius <= 2.5 keep every result within radius 10 (float64 resolves distance to ~1e-12)
    x = pts(data, shape, c, 2.5)
    m = lambda r, p: P.mobius_scalar_mul(r, p, c=c)  # noqa: E731
    # distributive: (r1 + r2) x = r1 x (+) r2 x; scalar associative: (r1 r2) x = r1 (r2 x)
    assert_same_point(m(r1 + r2, x), P.mobius_add(m(r1, x), m(r2, x), c=c), c, tol=1e-6)
    assert_same_point(m(r1 * r2, x), m(r1, m(r2, x)), c, tol=1e-6)
    # identity, negation, zero; distance scaling d(0, r x) = |r| d(0, x)
    torch.testing.assert_close(m(1.0, x), x, rtol=1e-10, atol=1e-14)
    torch.testing.assert_close(m(-1.0, x), -x, rtol=1e-10, atol=1e-14)
    assert m(0.0, x).abs().max().item() == 0.0
    torch.testing.assert_close(P.dist0(m(r1, x), c=c), abs(r1) * P.dist0(x, c=c), rtol=1e-8, atol=1e-10)


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_scalar_mul_as_tensor_broadcasts_per_row(data, shape, c):
    x = pts(data, shape, c, 4.0)
    r = torch.linspace(-2, 2, x[..., :1].numel(), dtype=F64).reshape(x.shape[:-1] + (1,))
    rows = torch.stack([P.mobius_scalar_mul(float(ri), xi, c=c) for ri, xi in zip(r.flatten(), x.reshape(-1, x.shape[-1]))])
    torch.testing.assert_close(P.mobius_scalar_mul(r, x, c=c).reshape(-1, x.shape[-1]), rows)


@given(data=st.data(), shape=shapes(max_dim=8), c=CURVATURES, e=st.integers(1, 8))
def test_matvec_laws(data, shape, c, e):
    x = pts(data, shape, c, 2.0)
    d = shape[-1]
    g = torch.Generator().manual_seed(e)
    # operator norms around 1, so the composed map keeps the points at moderate radii
    m1 = torch.randn(e, d, generator=g, dtype=F64) / (d**0.5 + e**0.5)
    m2 = torch.randn(d, e, generator=g, dtype=F64) / (d**0.5 + e**0.5)
    mv = lambda m, p: P.mobius_matvec(m, p, c=c)  # noqa: E731
    # (M1 M2) (x) x = M1 (x) (M2 (x) x); a multiple of the identity acts as scalar multiplication
    assert_same_point(mv(m2 @ m1, x), mv(m2, mv(m1, x)), c, tol=1e-6)
    assert_same_point(mv(2.5 * torch.eye(d, dtype=F64), x), P.mobius_scalar_mul(2.5, x, c=c), c, tol=1e-7)
    assert mv(torch.zeros(e, d, dtype=F64), x).abs().max().item() == 0.0

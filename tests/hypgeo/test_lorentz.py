"""hypgeo.lorentz: Poincare <-> Lorentz <-> Klein round trips, distance preservation, error paths."""

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import lorentz, poincare

F64_EPS = torch.finfo(torch.float64).eps


def ball_point(direction: list[float], s: float, c: float, dtype=torch.float64) -> torch.Tensor:
    """A point at hyperbolic distance ``s / sqrt(c)`` from the origin along ``direction``: sqrt(c)|x| = tanh(s/2)."""
    u = torch.tensor(direction, dtype=torch.float64)
    u = u / u.norm()
    return (math.tanh(s / 2) / math.sqrt(c) * u).to(dtype)


def reference_dist(x: torch.Tensor, y: torch.Tensor, c: float) -> torch.Tensor:
    """Poincare distance in its well-conditioned form 2/sqrt(c) asinh(sqrt(c)|x-y| / sqrt((1-c|x|^2)(1-c|y|^2)))."""
    x, y = x.double(), y.double()
    gap = (1 - c * (x * x).sum(-1)) * (1 - c * (y * y).sum(-1))
    return 2 / math.sqrt(c) * torch.asinh(math.sqrt(c) * (x - y).norm(dim=-1) / gap.sqrt())


def vectors(d: int):
    return st.lists(st.floats(-1, 1), min_size=d, max_size=d).filter(lambda v: sum(t * t for t in v) > 1e-6)


directions = st.integers(1, 6).flatmap(vectors)
direction_pairs = st.integers(1, 6).flatmap(lambda d: st.tuples(vectors(d), vectors(d)))
curvatures = st.floats(0.05, 20.0)
# Radii are given as s = sqrt(c) * r: rounding x to float64 already perturbs 1 - sqrt(c)|x| ~ 2 exp(-s) by
# eps, so the conditioning of every map depends on s alone.
radii = st.floats(0.0, 15.0)


@given(directions, radii, curvatures)
def test_poincare_to_lorentz_lands_on_upper_sheet(direction, radius, c):
    x = ball_point(direction, radius, c)
    y = lorentz.poincare_to_lorentz(x, c=c)
    assert y.shape == (len(direction) + 1,)
    assert y[0] > 0
    # <y, y>_L = -1/c up to rounding of coordinates of size y0.
    assert abs(lorentz.lorentz_inner(y, y).item() + 1 / c) <= 16 * F64_EPS * (y[0].item() ** 2 + 1 / c)
    # The time coordinate is cosh(s) / sqrt(c), up to the input's own conditioning eps * exp(s).
    want = math.cosh(radius) / math.sqrt(c)
    assert y[0].item() == pytest.approx(want, rel=8 * F64_EPS * math.exp(radius) + 1e-13)


@given(directions, radii, curvatures)
def test_lorentz_round_trip(direction, radius, c):
    x = ball_point(direction, radius, c)
    back = lorentz.lorentz_to_poincare(lorentz.poincare_to_lorentz(x, c=c), c=c)
    torch.testing.assert_close(back, x, rtol=1e-12, atol=1e-14)


@given(directions, st.floats(0.0, 12.0), curvatures)
def test_klein_round_trip(direction, radius, c):
    x = ball_point(direction, radius, c)
    k = lorentz.poincare_to_klein(x, c=c)
    assert c * (k * k).sum() < 1
    torch.testing.assert_close(lorentz.klein_to_poincare(k, c=c), x, rtol=1e-9, atol=1e-12)


@given(direction_pairs, st.floats(0.0, 10.0), st.floats(0.0, 10.0), curvatures)
def test_lorentz_distance_equals_poincare_distance(dirs, r_x, r_y, c):
    x, y = ball_point(dirs[0], r_x, c), ball_point(dirs[1], r_y, c)
    lx, ly = lorentz.poincare_to_lorentz(x, c=c), lorentz.poincare_to_lorentz(y, c=c)
    got = lorentz.dist(lx, ly, c=c).item()
    want = reference_dist(x, y, c).item()
    # Minkowski coordinates of size y0 carry absolute rounding of eps * y0^2 into <x-y, x-y>_L; through the
    # square root that is at most sqrt(that) in the distance.
    scale = c * (lx[0].item() ** 2 + ly[0].item() ** 2)
    assert abs(got - want) <= 1e-10 * want + 4 * math.sqrt(16 * F64_EPS * scale) / math.sqrt(c)


def test_lorentz_distance_of_nearby_points_keeps_digits():
    """At distance ~2e-6, arcosh(-c<x,y>) keeps only ~4 digits (1 + d^2/2 rounds); the arsinh form keeps ~9."""
    x = torch.tensor([0.1, 0.2, -0.3], dtype=torch.float64)
    y = x + torch.tensor([1e-6, 0.0, 0.0], dtype=torch.float64)
    lx, ly = lorentz.poincare_to_lorentz(x), lorentz.poincare_to_lorentz(y)
    want = reference_dist(x, y, 1.0)
    torch.testing.assert_close(lorentz.dist(lx, ly), want, rtol=1e-8, atol=0.0)
    textbook = torch.acosh(-lorentz.lorentz_inner(lx, ly))
    assert abs(textbook - want) / want > 1e-7


def test_batched_shapes_dim_and_keepdim():
    x = torch.rand(4, 3, 5, dtype=torch.float64) * 0.2
    y_first = lorentz.poincare_to_lorentz(x, dim=1)
    assert y_first.shape == (4, 4, 5)
    torch.testing.assert_close(lorentz.lorentz_to_poincare(y_first, dim=1), x)
    y = lorentz.poincare_to_lorentz(x)
    assert y.shape == (4, 3, 6)
    assert lorentz.dist(y, y[:1], keepdim=True).shape == (4, 3, 1)
    assert lorentz.lorentz_inner(y, y).shape == (4, 3)
    torch.testing.assert_close(lorentz.klein_to_poincare(lorentz.poincare_to_klein(x, dim=0), dim=0), x)


def test_tensor_curvature_broadcasts_and_gets_gradients():
    c = torch.tensor([[0.5], [2.0]], dtype=torch.float64, requires_grad=True)
    x = torch.tensor([[0.3, 0.4], [0.1, -0.5]], dtype=torch.float64)
    y = lorentz.poincare_to_lorentz(x, c=c)
    torch.testing.assert_close(lorentz.lorentz_inner(y, y), -1 / c.detach().squeeze(-1))
    lorentz.dist(y, y.flip(0), c=c).sum().backward()
    assert c.grad is not None and torch.isfinite(c.grad).all()


def test_float32_near_boundary_keeps_float32_accuracy():
    """A float32 point at radius 12: its Lorentz image matches the float64 image of the same float32 input."""
    x32 = ball_point([0.3, -0.2, 0.9, 0.1], 12.0, 1.0, dtype=torch.float32)
    got = lorentz.poincare_to_lorentz(x32)
    want = lorentz.poincare_to_lorentz(x32.double())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), want, rtol=2e-7, atol=0.0)
    back = lorentz.lorentz_to_poincare(got)
    assert back.dtype == torch.float32
    assert (back.double().norm() < 1).item()


def test_gradients_are_finite_and_point_the_right_way():
    x = torch.tensor([0.3, -0.6, 0.2], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([-0.1, 0.4, 0.5], dtype=torch.float64, requires_grad=True)
    lorentz.dist(lorentz.poincare_to_lorentz(x), lorentz.poincare_to_lorentz(y)).backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(y.grad).all()
    # Moving x towards y shortens the distance (the ball is conformal, so the chart gradient points away from y).
    assert torch.dot(x.grad, (y - x).detach()) < 0
    # The Klein round trip is the identity, so its Jacobian is too.
    xk = x.detach().clone().requires_grad_(True)
    jac = torch.autograd.functional.jacobian(lambda t: lorentz.klein_to_poincare(lorentz.poincare_to_klein(t)), xk)
    torch.testing.assert_close(jac, torch.eye(3, dtype=torch.float64))
    # At x = y the distance is not differentiable; its gradient is 0 there, never NaN.
    z = lorentz.poincare_to_lorentz(x.detach()).requires_grad_(True)
    lorentz.dist(z, z.detach()).backward()
    assert torch.equal(z.grad, torch.zeros_like(z))


@pytest.mark.parametrize("c", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_curvature_is_named(c):
    x = torch.zeros(3)
    for fn in (lorentz.poincare_to_lorentz, lorentz.poincare_to_klein, lorentz.klein_to_poincare):
        with pytest.raises(ValueError, match=f"c={c!r}"):
            fn(x, c=c)
    with pytest.raises(ValueError, match=f"c={c!r}"):
        lorentz.lorentz_to_poincare(torch.tensor([1.0, 0.0]), c=c)
    with pytest.raises(ValueError, match="got"):
        lorentz.dist(torch.tensor([1.0, 0.0]), torch.tensor([1.0, 0.0]), c=c)
    with pytest.raises(ValueError, match="'one'"):
        lorentz.poincare_to_lorentz(x, c="one")


def test_bad_tensor_curvature_is_named():
    with pytest.raises(ValueError, match="-2.0"):
        lorentz.poincare_to_lorentz(torch.zeros(2, 3), c=torch.tensor([[1.0], [-2.0]]))


def test_points_outside_the_ball_are_rejected_with_their_norm():
    with pytest.raises(ValueError, match=r"norm 2\.0.*radius 1/sqrt\(c\) = 1\.0"):
        lorentz.poincare_to_lorentz(torch.tensor([[0.1, 0.0], [0.0, 2.0]]))
    with pytest.raises(ValueError, match=r"norm 1\.0"):
        lorentz.poincare_to_klein(torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match=r"Klein point has norm 0\.6"):
        lorentz.klein_to_poincare(torch.tensor([0.0, 0.6], dtype=torch.float64), c=4.0)
    with pytest.raises(ValueError, match="nan"):
        lorentz.poincare_to_lorentz(torch.tensor([float("nan"), 0.0]))


def test_lorentz_inputs_off_the_upper_sheet_are_rejected():
    with pytest.raises(ValueError, match=r"time coordinate -1\.0"):
        lorentz.lorentz_to_poincare(torch.tensor([-1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="non-finite"):
        lorentz.lorentz_to_poincare(torch.tensor([1.0, float("inf")]))
    with pytest.raises(ValueError, match=r"at least 2 coordinates.*\(3, 1\)"):
        lorentz.lorentz_to_poincare(torch.ones(3, 1))


@given(direction_pairs, st.floats(0.0, 6.0), st.floats(0.0, 6.0), curvatures, st.floats(0.05, 0.95))
def test_klein_images_of_a_geodesic_are_collinear(dirs, s_x, s_y, c, t):
    """Geodesics of the Klein model are straight chords: the image of a Poincare geodesic point lies on the
    segment between the images of its ends."""
    x, y = ball_point(dirs[0], s_x, c), ball_point(dirs[1], s_y, c)
    m = poincare.geodesic(t, x, y, c=c)
    kx, ky, km = (lorentz.poincare_to_klein(p, c=c) for p in (x, y, m))
    chord = ky - kx
    along = torch.dot(km - kx, chord) / torch.dot(chord, chord).clamp_min(1e-300)
    off_line = (km - kx - along * chord).norm()
    assert off_line <= 1e-9 * (1 + chord.norm())
    assert -1e-9 <= along <= 1 + 1e-9


@given(direction_pairs, st.floats(0.0, 8.0), st.floats(0.0, 8.0), curvatures)
def test_lorentz_distance_equals_hypgeo_poincare_distance(dirs, s_x, s_y, c):
    x, y = ball_point(dirs[0], s_x, c), ball_point(dirs[1], s_y, c)
    got = lorentz.dist(lorentz.poincare_to_lorentz(x, c=c), lorentz.poincare_to_lorentz(y, c=c), c=c)
    want = poincare.dist(x, y, c=c)
    scale = math.cosh(s_x) ** 2 + math.cosh(s_y) ** 2
    assert abs(got - want).item() <= 1e-10 * want.item() + 4 * math.sqrt(16 * F64_EPS * scale) / math.sqrt(c)

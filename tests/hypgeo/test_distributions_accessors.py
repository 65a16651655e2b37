"""The Riemannian normal's two public accessors that benchmarks/distributions.py measures through:
``RiemannianNormal.normalizer_plan`` (how ``log Z`` is evaluated in a dimension) and
``RiemannianNormal.radius_icdf`` (the radii ``rsample`` gives chosen uniforms)."""

import pytest
import torch

from hypgeo import poincare as P
from hypgeo.distributions import RiemannianNormal, _radial_plan

F64 = torch.float64


@pytest.mark.parametrize("d", [1, 2, 5, 16])
def test_the_plan_is_the_normalisers_own_switch_and_term_count(d):
    s_star, log_a = _radial_plan(d - 1)
    assert RiemannianNormal.normalizer_plan(d) == (s_star, len(log_a))
    assert RiemannianNormal.normalizer_plan(d, cached=False) == (s_star, len(log_a))
    assert (d == 1) == (s_star == 0.0)


def test_the_uncached_plan_neither_reads_nor_fills_the_cache():
    d = 41  # a dimension no other test of this module asks for
    before = _radial_plan.cache_info()
    RiemannianNormal.normalizer_plan(d, cached=False)
    assert _radial_plan.cache_info() == before
    RiemannianNormal.normalizer_plan(d)
    assert _radial_plan.cache_info().currsize == before.currsize + 1


@pytest.mark.parametrize("dim", [0, -3, True, 2.0, "5"])
def test_a_bad_dimension_is_refused_naming_it(dim):
    with pytest.raises(ValueError, match=f"dim must be a positive int.*got {dim!r}"):
        RiemannianNormal.normalizer_plan(dim)


def test_rsample_places_the_radii_radius_icdf_gives_its_uniforms():
    """``rsample`` draws ``u = torch.rand((S, B), float64)`` first (clamped); with ``loc`` at the origin each
    sample's distance from it is the radius of its ``u`` (radii kept below about 6 / sqrt(c), where a float64
    point's rounding moves its distance from the origin by less than 1e-13 of it)."""
    loc = torch.zeros(3, 4, dtype=F64)
    scale = torch.tensor([0.1, 0.3, 0.5], dtype=F64)
    c = torch.tensor([[0.5], [1.0], [2.0]], dtype=F64)
    dist = RiemannianNormal(loc, scale, c=c)
    torch.manual_seed(7)
    u = torch.rand((200, 3), dtype=F64).clamp(1e-300, 1.0 - 2.0**-53)
    torch.manual_seed(7)
    z = dist.rsample((200,))
    r = dist.radius_icdf(u)
    assert r.shape == (200, 3) and r.dtype == F64
    torch.testing.assert_close(P.dist0(z, c=c), r, rtol=1e-12, atol=0.0)


def test_radii_are_monotone_in_u_and_their_scale_gradient_is_the_finite_difference():
    u = torch.tensor([1e-6, 0.01, 0.3, 0.5, 0.9, 1.0 - 1e-6], dtype=F64)
    scale = torch.tensor(0.8, dtype=F64, requires_grad=True)
    r = RiemannianNormal(torch.zeros(5, dtype=F64), scale).radius_icdf(u)
    assert bool((r.diff() > 0).all())
    (grad,) = torch.autograd.grad(r.sum(), scale)
    h = 1e-6
    with torch.no_grad():
        up = RiemannianNormal(torch.zeros(5, dtype=F64), 0.8 + h).radius_icdf(u).sum()
        down = RiemannianNormal(torch.zeros(5, dtype=F64), 0.8 - h).radius_icdf(u).sum()
    torch.testing.assert_close(grad, (up - down) / (2 * h), rtol=1e-6, atol=0.0)


@pytest.mark.parametrize("u, message", [
    (torch.full((4,), 0.5), "u must be a float64 tensor, got torch.float32"),
    ([0.5], "u must be a float64 tensor, got list"),
    (torch.full((4, 2), 0.5, dtype=F64), r"u must have shape \(S, \*batch_shape\) = \(S, 3\), got \(4, 2\)"),
    (torch.tensor([[0.5, 0.0, 0.5]], dtype=F64), r"u must lie in \(0, 1\), got values in \[0.0, 0.5\]"),
    (torch.tensor([[0.5, 1.0, 0.5]], dtype=F64), r"u must lie in \(0, 1\), got values in \[0.5, 1.0\]"),
])
def test_bad_uniforms_are_refused_naming_them(u, message):
    dist = RiemannianNormal(torch.zeros(3, 2, dtype=F64), torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match=message):
        dist.radius_icdf(u)

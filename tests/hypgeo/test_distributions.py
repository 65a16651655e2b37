"""hypgeo.distributions: shapes, expand, the measure of log_prob (densities integrate to 1 against the Riemannian
volume), log_prob at the mean, gradients (gradcheck), agreement with geoopt's sampler, errors."""

import math

import geoopt
import numpy as np
import pytest
import torch

from hypgeo import distributions as hd
from hypgeo import poincare as P
from hypgeo.distributions import RiemannianNormal, WrappedNormal

F64 = torch.float64


def _loc(*shape, radius=1.0, c=1.0, seed=0, dtype=F64):
    """Points at hyperbolic distance ``radius`` from the origin in random directions, shape ``(*shape)``."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(*shape, generator=g, dtype=F64)
    u = u / u.norm(dim=-1, keepdim=True)
    return (u * math.tanh(math.sqrt(c) * radius / 2) / math.sqrt(c)).to(dtype)


# ------------------------------------------------------------------------------------------------ shapes


@pytest.mark.parametrize("dist_cls", [WrappedNormal, RiemannianNormal])
def test_shapes_rsample_log_prob_entropy_expand(dist_cls):
    loc = _loc(3, 1, 4)
    scale = torch.full((2, 4) if dist_cls is WrappedNormal else (2,), 0.5, dtype=F64)
    c = torch.tensor([[[1.0]], [[0.5]], [[2.0]]], dtype=F64)  # (3, 1, 1): broadcasts against (..., 1)
    d = dist_cls(loc * 0.5, scale, c=c)
    assert d.batch_shape == (3, 2) and d.event_shape == (4,)
    z = d.rsample((5,))
    assert z.shape == (5, 3, 2, 4) and z.dtype == F64
    assert d.log_prob(z).shape == (5, 3, 2)
    assert d.entropy().shape == (3, 2)
    e = d.expand((7, 3, 2))
    assert e.batch_shape == (7, 3, 2) and e.rsample().shape == (7, 3, 2, 4)
    torch.testing.assert_close(e.log_prob(z[:1]), d.log_prob(z[:1]).expand(7, 3, 2))
    assert d.sample((2,)).requires_grad is False


def test_scale_forms_of_the_riemannian_normal():
    loc = _loc(3, 2)
    a = RiemannianNormal(loc, torch.tensor([0.3, 0.4, 0.5], dtype=F64))
    b = RiemannianNormal(loc, torch.tensor([[0.3], [0.4], [0.5]], dtype=F64))  # (..., 1)
    z = _loc(3, 2, radius=0.7, seed=1)
    torch.testing.assert_close(a.log_prob(z), b.log_prob(z))
    assert a.batch_shape == b.batch_shape == (3,)
    # a float and a (D,)-shaped wrapped-normal scale
    w1, w2 = WrappedNormal(loc, 0.5), WrappedNormal(loc, torch.full((2,), 0.5, dtype=F64))
    torch.testing.assert_close(w1.log_prob(z), w2.log_prob(z))


# ----------------------------------------------------------------------------- measure: integrates to 1


def _integral_2d(dist, c, t_max, nt=600, nth=256, weight_volume=True):
    """∫ p(z) λ(z)^2 dz over the ball (Euclidean coordinates z = ρ(t)(cos θ, sin θ), ρ = tanh(√c t/2)/√c):
    Gauss-Legendre in t on [0, t_max], the periodic trapezoid rule in θ."""
    xs, ws = np.polynomial.legendre.leggauss(nt)
    t = torch.tensor((xs + 1) / 2 * t_max, dtype=F64)
    wt = torch.tensor(ws * t_max / 2, dtype=F64)
    th = torch.arange(nth, dtype=F64) * 2 * math.pi / nth
    sc = math.sqrt(c)
    rho = torch.tanh(sc * t / 2) / sc
    pts = torch.stack([rho[:, None] * torch.cos(th), rho[:, None] * torch.sin(th)], -1)  # (nt, nth, 2)
    lp = dist.log_prob(pts.reshape(-1, *[1] * len(dist.batch_shape), 2)).reshape(nt, nth, -1)
    w = P.conformal_factor(pts, c=c) ** 2 if weight_volume else torch.ones(nt, nth, dtype=F64)
    drho_dt = 0.5 / torch.cosh(sc * t / 2) ** 2
    jac = (rho * drho_dt)[:, None, None] * w[..., None]
    return (torch.exp(lp) * jac * wt[:, None, None]).sum((0, 1)) * (2 * math.pi / nth)


def _integral_3d(dist, c, t_max, nt=300, nth=48, nph=96):
    """∫ p(z) λ(z)^3 dz over the 3-ball, spherical coordinates around the origin (Gauss-Legendre in t and
    cos θ, trapezoid in φ)."""
    xs, ws = np.polynomial.legendre.leggauss(nt)
    t = torch.tensor((xs + 1) / 2 * t_max, dtype=F64)
    wt = torch.tensor(ws * t_max / 2, dtype=F64)
    cx, cw = (torch.tensor(v, dtype=F64) for v in np.polynomial.legendre.leggauss(nth))
    ph = torch.arange(nph, dtype=F64) * 2 * math.pi / nph
    sn = torch.sqrt(1 - cx**2)
    dirs = torch.stack(
        [sn[:, None] * torch.cos(ph), sn[:, None] * torch.sin(ph), cx[:, None].expand(nth, nph)], -1
    )  # (nth, nph, 3)
    sc = math.sqrt(c)
    rho = torch.tanh(sc * t / 2) / sc
    pts = rho[:, None, None, None] * dirs  # (nt, nth, nph, 3)
    lp = dist.log_prob(pts.reshape(-1, *[1] * len(dist.batch_shape), 3)).reshape(nt, nth, nph, -1)
    lam3 = P.conformal_factor(pts, c=c) ** 3
    jac = rho**2 * 0.5 / torch.cosh(sc * t / 2) ** 2
    f = torch.exp(lp) * lam3[..., None] * jac[:, None, None, None]
    return (f * wt[:, None, None, None] * cw[None, :, None, None]).sum((0, 1, 2)) * (2 * math.pi / nph)


@pytest.mark.parametrize("c", [1.0, 0.4])
def test_densities_integrate_to_one_against_the_riemannian_volume_2d(c):
    loc = torch.stack([_loc(2, radius=1.5, c=c, seed=3), torch.zeros(2, dtype=F64)])
    wn = WrappedNormal(loc, torch.tensor([[0.3, 0.8], [1.0, 1.0]], dtype=F64), c=c)
    rn = RiemannianNormal(loc, torch.tensor([0.4, 1.2], dtype=F64), c=c)
    t_max = 1.5 + 14.0 / math.sqrt(c)
    for d in (wn, rn):
        total = _integral_2d(d, c, t_max)
        torch.testing.assert_close(total, torch.ones(2, dtype=F64), rtol=0, atol=1e-6)
        # the same integral against Lebesgue measure dz is far from 1: the test sees the measure
        assert (_integral_2d(d, c, t_max, weight_volume=False) - 1).abs().min() > 0.1


def test_densities_integrate_to_one_against_the_riemannian_volume_3d():
    c = 0.7
    loc = torch.stack([_loc(3, radius=1.0, c=c, seed=4), torch.zeros(3, dtype=F64)])
    wn = WrappedNormal(loc, torch.tensor([[0.3, 0.5, 0.7], [0.6, 0.6, 0.6]], dtype=F64), c=c)
    rn = RiemannianNormal(loc, torch.tensor([0.5, 0.8], dtype=F64), c=c)
    for d in (wn, rn):
        total = _integral_3d(d, c, t_max=1.0 + 9.0)
        torch.testing.assert_close(total, torch.ones(2, dtype=F64), rtol=0, atol=1e-6)


# -------------------------------------------------------------------------------------- log_prob at mean


@pytest.mark.parametrize("c", [1.0, 0.3, 5.0])
def test_log_prob_at_the_mean_against_the_formulas(c):
    loc = _loc(2, 3, radius=0.8 / math.sqrt(c), c=c)  # (2, D=3)
    scale = torch.tensor([[0.2, 0.5, 1.3], [0.9, 0.9, 0.9]], dtype=F64)
    wn = WrappedNormal(loc, scale, c=c)
    expected = -torch.log(scale).sum(-1) - 1.5 * math.log(2 * math.pi)
    torch.testing.assert_close(wn.log_prob(loc), expected, rtol=1e-13, atol=0)
    # Riemannian normal, D = 3: Z = 2 pi sigma sqrt(pi/2) expm1(2 c sigma^2) / c
    sig = torch.tensor([0.01, 0.7], dtype=F64)
    rn = RiemannianNormal(loc, sig, c=c)
    z3 = 2 * math.pi * sig * math.sqrt(math.pi / 2) * torch.expm1(2 * c * sig**2) / c
    torch.testing.assert_close(rn.log_prob(loc), -torch.log(z3), rtol=1e-12, atol=0)
    # D = 2: Z = 2 pi sigma sqrt(pi/2) e^{c sigma^2/2} erf(sqrt(c) sigma / sqrt 2) / sqrt(c)
    loc2 = _loc(2, 2, radius=0.5, c=c)
    rn2 = RiemannianNormal(loc2, sig, c=c)
    s = math.sqrt(c) * sig
    z2 = 2 * math.pi * sig * math.sqrt(math.pi / 2) * torch.exp(s**2 / 2) * torch.erf(s / math.sqrt(2)) / math.sqrt(c)
    torch.testing.assert_close(rn2.log_prob(loc2), -torch.log(z2), rtol=1e-12, atol=0)
    # D = 1: Z = sigma sqrt(2 pi)
    loc1 = torch.tensor([[0.1], [-0.2]], dtype=F64)
    torch.testing.assert_close(
        RiemannianNormal(loc1, sig, c=c).log_prob(loc1), -torch.log(sig * math.sqrt(2 * math.pi)), rtol=1e-13, atol=0
    )


# ---------------------------------------------------------------------------------------------- entropy


def test_riemannian_normal_entropy_matches_minus_mean_log_prob():
    torch.manual_seed(5)
    loc = _loc(3, 3, radius=1.0)
    rn = RiemannianNormal(loc, torch.tensor([0.05, 0.6, 1.5], dtype=F64))
    lp = rn.log_prob(rn.sample((40000,)))
    mc, se = -lp.mean(0), lp.std(0) / math.sqrt(lp.shape[0])
    assert ((rn.entropy() - mc).abs() < 4 * se + 1e-12).all(), (rn.entropy(), mc, se)
    # Euclidean limit: the entropy of a D-dim isotropic Gaussian
    tiny = RiemannianNormal(loc[:1], torch.tensor([1e-5], dtype=F64))
    torch.testing.assert_close(tiny.entropy(), torch.tensor([1.5 * (1 + math.log(2 * math.pi * 1e-10))], dtype=F64))


def test_wrapped_normal_entropy_estimate_matches_minus_mean_log_prob():
    torch.manual_seed(6)
    loc = _loc(2, 4, radius=2.0)
    wn = WrappedNormal(loc, torch.tensor([[0.3, 0.5, 0.9, 1.2], [0.7, 0.7, 0.7, 0.7]], dtype=F64))
    lp = wn.log_prob(wn.sample((40000,)))
    mc, se = -lp.mean(0), lp.std(0) / math.sqrt(lp.shape[0])
    h = wn.entropy(n_samples=40000)
    assert ((h - mc).abs() < 6 * se).all(), (h, mc, se)
    one_d = WrappedNormal(torch.tensor([0.3], dtype=F64), torch.tensor([0.4], dtype=F64))
    torch.testing.assert_close(one_d.entropy(), torch.tensor(0.5 * (1 + math.log(2 * math.pi * 0.16)), dtype=F64))


# ---------------------------------------------------------------------------------------------- gradients


def _seeded(fn, seed=11):
    def run(*args):
        torch.manual_seed(seed)
        return fn(*args)

    return run


@pytest.mark.parametrize("c_shape", [(), (2, 1)], ids=["one-c", "c-per-distribution"])
@pytest.mark.parametrize("dist_cls", [WrappedNormal, RiemannianNormal])
def test_gradcheck_rsample_log_prob_and_entropy(dist_cls, c_shape):
    loc = _loc(2, 3, radius=1.2).requires_grad_()
    scale = (torch.tensor([[0.4, 0.7, 1.1], [0.5, 0.3, 0.9]], dtype=F64) if dist_cls is WrappedNormal
             else torch.tensor([0.6, 1.3], dtype=F64)).requires_grad_()
    c = torch.tensor([[0.8], [0.6]] if c_shape else 0.8, dtype=F64, requires_grad=True)
    z = _loc(4, 2, 3, radius=1.7, seed=9).requires_grad_()

    def log_prob(loc, scale, c, z):
        return dist_cls(loc, scale, c=c).log_prob(z)

    def rsample(loc, scale, c):
        return dist_cls(loc, scale, c=c).rsample((3,))

    def entropy(scale, c):
        return dist_cls(loc.detach(), scale, c=c).entropy()

    assert torch.autograd.gradcheck(log_prob, (loc, scale, c, z))
    assert torch.autograd.gradcheck(_seeded(rsample), (loc, scale, c))
    assert torch.autograd.gradcheck(_seeded(entropy), (scale, c))


def test_gradcheck_riemannian_rsample_in_the_series_regime_and_in_one_dimension():
    # sqrt(c) sigma below the switch to the power series (D = 3: s* = 0.04), and D = 1 (no radial score)
    for d, sig in [(3, 0.01), (1, 0.5), (2, 3.0)]:
        loc = _loc(2, d, radius=0.5).requires_grad_()
        scale = torch.tensor([sig, 1.5 * sig], dtype=F64, requires_grad=True)
        c = torch.tensor(1.0, dtype=F64, requires_grad=True)

        def rsample(loc, scale, c):
            return RiemannianNormal(loc, scale, c=c).rsample((2,))

        def log_prob(loc, scale, c):
            return RiemannianNormal(loc, scale, c=c).log_prob(_loc(2, d, radius=1.0, seed=2))

        assert torch.autograd.gradcheck(_seeded(rsample), (loc, scale, c))
        assert torch.autograd.gradcheck(log_prob, (loc, scale, c))


def test_float32_extremes_are_finite_forward_and_backward():
    # loc near the float32 boundary (radius 15), narrow and wide scales, learnable c
    loc = _loc(4, 5, radius=15.0, dtype=torch.float32).requires_grad_()
    c = torch.tensor(1.0, requires_grad=True)
    scale = torch.tensor([1e-3, 0.1, 1.0, 3.0], requires_grad=True)
    for d in (WrappedNormal(loc, scale[:, None].expand(4, 5), c=c), RiemannianNormal(loc, scale, c=c)):
        z = d.rsample((8,))
        lp = d.log_prob(z)
        assert torch.isfinite(z).all() and torch.isfinite(lp).all()
        assert (z.double().norm(dim=-1) < 1).all()
        g = torch.autograd.grad(lp.sum() + z.sum(), (loc, c, scale))
        assert all(torch.isfinite(x).all() for x in g)


# ------------------------------------------------------------------------------------------------- geoopt


def test_wrapped_normal_equals_geoopt_sampler_for_the_same_draws():
    c = 0.6
    loc = _loc(5, radius=2.0, c=c)
    ball = geoopt.PoincareBall(c=torch.tensor(c, dtype=F64))
    torch.manual_seed(123)
    ours = WrappedNormal(loc, 0.7, c=c).sample((1000,))
    torch.manual_seed(123)
    theirs = ball.wrapped_normal(1000, 5, mean=loc, std=0.7)
    torch.testing.assert_close(ours, theirs.as_subclass(torch.Tensor), rtol=1e-10, atol=1e-12)


def _ks_two_sample(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic sup |F_a - F_b|."""
    both = np.sort(np.concatenate([a, b]))
    fa = np.searchsorted(np.sort(a), both, side="right") / len(a)
    fb = np.searchsorted(np.sort(b), both, side="right") / len(b)
    return float(np.abs(fa - fb).max())


def test_wrapped_normal_agrees_in_distribution_with_geoopt():
    """Independent draws (different seeds): two-sample KS of the distance to loc and of one coordinate,
    n = m = 20000, critical value 1.95 sqrt(2/n) (level 0.001); a scale 10 % off is rejected."""
    c, n = 1.0, 20000
    loc = _loc(3, radius=1.0, c=c)
    ball = geoopt.PoincareBall(c=torch.tensor(c, dtype=F64))
    torch.manual_seed(1)
    ours = WrappedNormal(loc, 0.5, c=c).sample((n,))
    torch.manual_seed(2)
    theirs = ball.wrapped_normal(n, 3, mean=loc, std=0.5).as_subclass(torch.Tensor)
    torch.manual_seed(3)
    off = WrappedNormal(loc, 0.55, c=c).sample((n,))
    crit = 1.95 * math.sqrt(2 / n)
    r = lambda z: P.dist(loc, z, c=c).numpy()  # noqa: E731
    assert _ks_two_sample(r(ours), r(theirs)) < crit
    assert _ks_two_sample(ours[:, 0].numpy(), theirs[:, 0].numpy()) < crit
    assert _ks_two_sample(r(off), r(theirs)) > crit


# ------------------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize("dist_cls", [WrappedNormal, RiemannianNormal])
def test_bad_parameters_raise_value_error_naming_them(dist_cls):
    loc = _loc(2, 3, radius=1.0)
    ok_scale = torch.full((2, 3) if dist_cls is WrappedNormal else (2,), 0.5, dtype=F64)
    cases = [
        (dict(loc=torch.tensor([[0.6, 0.8, 1e-3]], dtype=F64)), "loc"),  # just outside the sphere
        (dict(loc=torch.tensor([[float("nan"), 0.0, 0.0]], dtype=F64)), "loc"),
        (dict(loc=torch.tensor(0.1, dtype=F64)), "loc"),
        (dict(loc=torch.zeros(2, 3, dtype=torch.int64)), "loc"),
        (dict(scale=torch.zeros_like(ok_scale)), "scale"),
        (dict(scale=-ok_scale), "scale"),
        (dict(scale=ok_scale * float("inf")), "scale"),
        (dict(scale="wide"), "scale"),
        (dict(c=0.0), "curvature c"),
        (dict(c=-1.0), "curvature c"),
        (dict(c=float("nan")), "curvature c"),
        (dict(c=torch.tensor([-1.0], dtype=F64)), "curvature c"),
        (dict(c=torch.ones(2, dtype=F64)), "curvature c"),  # must broadcast against (..., 1)
        (dict(c=9.0), "loc"),  # loc at radius 1 for c = 1 is outside the ball of c = 9
    ]
    for override, name in cases:
        kw = dict(loc=loc, scale=ok_scale, c=1.0) | override
        with pytest.raises(ValueError, match=name):
            dist_cls(kw["loc"], kw["scale"], c=kw["c"])


def test_bad_shapes_and_arguments_raise_value_error():
    loc = _loc(2, 3)
    with pytest.raises(ValueError, match="scale of shape"):
        WrappedNormal(loc, torch.ones(2, 2, dtype=F64))
    with pytest.raises(ValueError, match="scale of shape"):
        RiemannianNormal(loc, torch.ones(2, 3, dtype=F64))  # a diagonal is not a Riemannian-normal scale
    with pytest.raises(ValueError, match="n_samples"):
        WrappedNormal(loc, 0.5).entropy(n_samples=0)
    outside = torch.tensor([[2.0, 0.0, 0.0]], dtype=F64)
    with pytest.raises(ValueError):
        RiemannianNormal(loc, 0.5, validate_args=True).log_prob(outside)
    assert torch.isfinite(RiemannianNormal(loc, 0.5, validate_args=False).log_prob(outside)).all()


# ------------------------------------------------------------------------------------------------ helpers


def test_log_sinhc_and_ycoth_against_mpmath():
    mpmath = pytest.importorskip("mpmath")
    with mpmath.workdps(40):  # not process-wide: other modules' tests set their own precision
        _check_log_sinhc_and_ycoth(mpmath)


def _check_log_sinhc_and_ycoth(mpmath):
    y = torch.tensor([1e-9, 1e-5, 1e-3, 0.1, 0.3, 0.49, 0.5, 0.51, 1.0, 3.0, 15.0, 40.0, 400.0], dtype=F64)
    a, b = hd._log_sinhc(y), hd._ycoth_m1(y)
    for i, v in enumerate(y.tolist()):
        m = mpmath.mpf(v)
        ra = mpmath.log(mpmath.sinh(m) / m)
        rb = m * mpmath.coth(m) - 1
        assert abs(float(a[i]) - float(ra)) <= 1e-14 * abs(float(ra)), (v, float(a[i]), float(ra))
        assert abs(float(b[i]) - float(rb)) <= 1e-14 * abs(float(rb)), (v, float(b[i]), float(rb))

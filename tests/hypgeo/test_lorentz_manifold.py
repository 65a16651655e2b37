"""hypgeo.Lorentz as a drop-in for geoopt.Lorentz (``k = 1/c``).

Checked: ``isinstance``; every method geoopt's ``Lorentz`` defines is overridden with geoopt's signature; each
forwards to the functional op of hypgeo.lorentz with the manifold's curvature (bit for bit); the results agree
with geoopt's at moderate radii (its clamps cost it about 1e-7); geoopt's own Lorentz properties (points on the
manifold, tangent vectors tangent, exp/log inverse, transport isometric, unit-speed geodesics, the origin);
RiemannianAdam and RiemannianSGD train a ManifoldParameter on it; products with the ball; checkpoints load in
both directions, and a fixed curvature refuses another; ``.to()`` keeps the exact float64 ``c``; a learnable
curvature gets a finite gradient; bad arguments raise ``ValueError`` naming them.
"""

from __future__ import annotations

import inspect
import math

import geoopt
import pytest
import torch

import hypgeo
from hypgeo import lorentz

F64 = torch.float64


def tangent(m, x, seed=0, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(x.shape, generator=g, dtype=x.dtype) * scale / math.sqrt(float(m.c))
    return m.transp0(x, w)


def points(m, n=16, d=5, seed=0, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, d, generator=g, dtype=F64) * scale / math.sqrt(float(m.c))
    return m.expmap0(v)


def test_is_a_geoopt_lorentz_with_every_method_and_signature():
    m = hypgeo.Lorentz(c=0.5)
    assert isinstance(m, geoopt.Lorentz) and isinstance(m, geoopt.manifolds.base.Manifold)
    assert "Lorentz" in hypgeo.__all__ and hypgeo.Lorentz is hypgeo.lorentz_manifold.Lorentz
    for name, member in vars(geoopt.Lorentz).items():
        if not callable(member) or name.startswith("__"):
            continue
        assert name in vars(hypgeo.Lorentz), f"{name} would run geoopt's formula"
        ours, theirs = inspect.signature(getattr(hypgeo.Lorentz, name)), inspect.signature(member)
        strip = lambda s: [(p.name, p.kind, p.default) for p in s.parameters.values()]  # noqa: E731
        assert strip(ours) == strip(theirs), name


@pytest.mark.parametrize("c", [0.3, 1.0, 4.0])
def test_methods_are_the_functional_ops(c):
    m = hypgeo.Lorentz(c=c)
    x, y = points(m, seed=1), points(m, seed=2)
    u, w = tangent(m, x, 3), torch.randn(16, 5, dtype=F64)
    o = torch.zeros(16, 5, dtype=F64)
    pairs = [
        (m.dist(x, y), lorentz.dist(x, y, c=c)),
        (m.dist2(x, y), lorentz.dist(x, y, c=c) ** 2),
        (m.dist0(x), lorentz.dist0(x, c=c)),
        (m.projx(w), lorentz.project(w, c=c)),
        (m.proju(x, w), lorentz.proju(x, w, c=c)),
        (m.egrad2rgrad(x, w), lorentz.egrad2rgrad(x, w, c=c)),
        (m.expmap(x, u, norm_tan=False), lorentz.expmap(x, u, c=c)),
        (m.expmap(x, w), lorentz.expmap(x, lorentz.proju(x, w, c=c), c=c)),
        (m.retr(x, u, norm_tan=False), lorentz.expmap(x, u, c=c)),
        (m.expmap0(w), lorentz.expmap0(w, c=c)),
        (m.logmap(x, y), lorentz.logmap(x, y, c=c)),
        (m.logmap0(y), lorentz.logmap0(y, c=c)),
        (m.logmap0back(x), lorentz.logmap(x, o, c=c)),
        (m.transp(x, y, u), lorentz.transp(x, y, u, c=c)),
        (m.transp0(y, w), lorentz.transp0(y, w, c=c)),
        (m.transp0back(x, u), lorentz.transp0back(x, u, c=c)),
        (m.inner(x, u), lorentz.tangent_inner(x, u, c=c)),
        (m.inner(x, u, w, keepdim=True), lorentz.tangent_inner(x, u, w, c=c, keepdim=True)),
        (m.component_inner(x, u), lorentz.tangent_inner(x, u, c=c, keepdim=True)),
    ]
    for ours, functional in pairs:
        assert torch.equal(ours, functional)
    assert m.c.dtype == F64 and m.c.item() == c


def test_agrees_with_geoopts_lorentz():
    torch.manual_seed(4)
    for c in (0.5, 1.0, 3.0):
        m, g = hypgeo.Lorentz(c=c).double(), geoopt.Lorentz(k=1 / c).double()
        x, y = points(m, seed=5), points(m, seed=6)
        u, w = tangent(m, x, 7), torch.randn(16, 5, dtype=F64)
        w0 = torch.cat([torch.zeros(16, 1, dtype=F64), w[:, 1:]], dim=-1)  # a tangent vector at the origin
        for name, args in (("dist", (x, y)), ("dist0", (x,)), ("projx", (w,)), ("proju", (x, w)),
                           ("expmap", (x, u)), ("expmap0", (w0,)), ("logmap", (x, y)), ("logmap0", (y,)),
                           ("logmap0back", (x,)), ("transp", (x, y, u)), ("transp0", (y, w0)),
                           ("transp0back", (x, u)), ("inner", (x, u, u)), ("norm", (u,)), ("inner0", (u,)),
                           ("transp_follow_expmap", (x, u, u))):
            torch.testing.assert_close(getattr(m, name)(*args), getattr(g, name)(*args), rtol=1e-6, atol=1e-6,
                                       msg=name)
        torch.testing.assert_close(m.egrad2rgrad(x, w), g.egrad2rgrad(x, w.clone()), rtol=1e-6, atol=1e-6)
        t = torch.full((16, 1), 0.7, dtype=F64)
        unit = u / m.norm(u, keepdim=True)
        torch.testing.assert_close(m.geodesic_unit(t, x, unit), g.geodesic_unit(t, x, unit), rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(m.origin(3, 5), g.origin(3, 5), rtol=0, atol=1e-7)


def test_egrad2rgrad_leaves_its_argument_alone():
    m = hypgeo.Lorentz()
    x, g = points(m), torch.randn(16, 5, dtype=F64)
    before = g.clone()
    m.egrad2rgrad(x, g)
    assert torch.equal(g, before)


def test_geoopts_lorentz_properties():
    """geoopt's basic manifold checks, restated: points, tangent vectors, exp/log, transport, geodesics."""
    for c in (0.2, 1.0, 5.0):
        m = hypgeo.Lorentz(c=c).double()
        x, y = points(m, seed=8), points(m, seed=9)  # radii up to about 5 (sqrt(c) r)
        u = tangent(m, x, 10)
        assert m.check_point_on_manifold(x) and m.check_point_on_manifold(m.random(7, 4).double())
        assert m.check_vector_on_tangent(x, u) and m.check_vector_on_tangent(x, m.proju(x, torch.randn_like(x)))
        torch.testing.assert_close(m.logmap(x, m.expmap(x, u)), u, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(m.expmap(x, m.logmap(x, y)), y, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(m.dist(x, y), m.norm(m.logmap(x, y)), rtol=1e-10, atol=1e-10)
        v = m.transp(x, y, u)
        assert m.check_vector_on_tangent(y, v)
        torch.testing.assert_close(m.inner(y, v), m.inner(x, u), rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(m.expmap(x, m.logmap0back(x)), m.origin(16, 5), rtol=0, atol=1e-10)
        unit = u / m.norm(u, keepdim=True)
        for t in (0.0, 0.3, 2.0):
            torch.testing.assert_close(m.dist(x, m.geodesic_unit(torch.tensor(t, dtype=F64), x, unit)),
                                       torch.full((16,), t, dtype=F64), rtol=1e-10, atol=1e-10)
        o = m.origin(4, 3)
        assert isinstance(o, geoopt.ManifoldTensor) and torch.equal(m.dist0(o), torch.zeros(4, dtype=F64))
        assert m.inner0(u).shape == (16,) and torch.equal(m.inner0(u), -u[:, 0] / math.sqrt(c))


def test_checks_refuse_what_is_off_the_manifold():
    m = hypgeo.Lorentz(c=2.0)
    x = points(m)
    off = x.clone()
    off[0, 0] += 1.0
    ok, reason = m.check_point_on_manifold(off, explain=True)
    assert not ok and "projx" in reason
    assert m.check_point_on_manifold(m.projx(off))
    bad = tangent(m, x).clone()
    bad[0, 0] += 1.0
    ok, reason = m.check_vector_on_tangent(x, bad, explain=True)
    assert not ok and "<x, u>_L" in reason
    with pytest.raises(ValueError, match="non-finite"):
        m.assert_check_point_on_manifold(torch.full((2, 3), float("nan")))


@pytest.mark.parametrize("optim", [geoopt.optim.RiemannianAdam, geoopt.optim.RiemannianSGD])
def test_riemannian_optimisers_reach_a_target(optim):
    torch.manual_seed(11)
    m = hypgeo.Lorentz(c=0.8)
    target = m.expmap0(torch.tensor([[0.0, 2.0, -1.0, 0.5]]))
    p = geoopt.ManifoldParameter(m.expmap0(torch.tensor([[0.0, -1.0, 1.0, 0.0]])), manifold=m)
    opt = optim([p], lr=0.1 if optim is geoopt.optim.RiemannianAdam else 0.2)
    for _ in range(300):
        opt.zero_grad()
        loss = m.dist(p, target).pow(2).sum()
        loss.backward()
        opt.step()
    assert m.dist(p, target).item() < 1e-3
    assert m.check_point_on_manifold(p.detach())


def test_products_with_the_ball():
    torch.manual_seed(12)
    prod = geoopt.ProductManifold((hypgeo.Lorentz(c=1.5), 4), (hypgeo.PoincareBall(c=0.5), 2))
    x = prod.projx(torch.randn(8, 6))
    y = prod.projx(torch.randn(8, 6))
    d = prod.dist(x, y)
    lo, ball = prod.take_submanifold_value(x, 0), prod.take_submanifold_value(x, 1)
    want = torch.sqrt(lorentz.dist(lo, prod.take_submanifold_value(y, 0), c=1.5) ** 2
                      + hypgeo.poincare.dist(ball, prod.take_submanifold_value(y, 1), c=0.5) ** 2)
    torch.testing.assert_close(d, want)
    p = geoopt.ManifoldParameter(x.clone(), manifold=prod)
    opt = geoopt.optim.RiemannianAdam([p], lr=0.05)
    for _ in range(5):
        opt.zero_grad()
        prod.dist(p, y).sum().backward()
        opt.step()
    assert torch.isfinite(p).all() and prod.dist(p, y).sum() < d.sum()


def test_checkpoints_load_both_ways():
    ours = hypgeo.Lorentz(c=0.7)
    theirs = geoopt.Lorentz(k=1 / 0.7)
    assert set(ours.state_dict()) == set(theirs.state_dict()) == {"k"}
    theirs.load_state_dict(ours.state_dict())
    ours.load_state_dict(theirs.state_dict())
    torch.testing.assert_close(theirs.k, ours.k)
    assert ours.c.item() == 0.7  # the exact float64 c survives
    with pytest.raises(ValueError, match=r"k = 0\.5.*c = 0\.7"):
        ours.load_state_dict(geoopt.Lorentz(k=0.5).state_dict())
    learnable = hypgeo.Lorentz(c=0.7, learnable=True)
    learnable.load_state_dict(geoopt.Lorentz(k=0.5).state_dict())
    assert learnable.c.item() == pytest.approx(2.0)
    # a round trip through torch.save keeps the parameter and the manifold of a ManifoldParameter
    p = geoopt.ManifoldParameter(ours.random(3, 4), manifold=ours)
    module = torch.nn.Module()
    module.p, module.m = p, ours
    state = module.state_dict()
    assert set(state) == {"p", "m.k"}
    other = torch.nn.Module()
    other.p, other.m = geoopt.ManifoldParameter(torch.zeros(3, 4), manifold=hypgeo.Lorentz(c=0.7)), \
        hypgeo.Lorentz(c=0.7)
    other.load_state_dict(state)
    assert torch.equal(other.p, p)


def test_dtype_and_device_follow_to_and_c_stays_exact():
    m = hypgeo.Lorentz(c=0.7)
    assert m.dtype == torch.get_default_dtype()
    m = m.to(torch.float64)
    assert m.dtype == F64 and m.k.dtype == F64 and m.c.dtype == F64 and m.c.item() == 0.7
    m = m.half()
    assert m.k.dtype == torch.float16 and m.c.item() == 0.7
    assert m.device == torch.device("cpu")


def test_learnable_curvature_gets_a_finite_gradient():
    m = hypgeo.Lorentz(c=1.3, learnable=True)
    assert m.k.requires_grad and m.c.item() == pytest.approx(1.3)
    x = m.random(6, 4).detach()
    y = m.random(6, 4).detach()
    (m.dist(x, y).sum() + m.expmap(x, m.logmap(x, y)).sum()).backward()
    assert torch.isfinite(m.k.grad) and m.k.grad != 0


def test_random_points_and_bad_arguments():
    m = hypgeo.Lorentz(c=2.0)
    r = m.random_normal(50, 3, std=0.5)
    assert isinstance(r, geoopt.ManifoldTensor) and r.shape == (50, 3) and m.check_point_on_manifold(r)
    with pytest.raises(ValueError, match="dtype"):
        m.random(3, 3, dtype=torch.float64)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="c="):
            hypgeo.Lorentz(c=bad)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        hypgeo.Lorentz(c=torch.ones(2))
    assert "c=2" in repr(m)

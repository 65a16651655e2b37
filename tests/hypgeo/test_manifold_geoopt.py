"""hypgeo.PoincareBall as a drop-in for geoopt.PoincareBall.

The properties geoopt's own suite checks for negative curvature (its repository's tests/test_gyrovector_math.py,
test_manifold_basic.py, test_origin.py, test_product_manifold.py, test_rsgd.py / test_adam.py), restated here
for our ball -- scalar, batched ``(B, 1)`` and tiny (1e-15) curvatures, float32 and float64, learnable ``c``
with a finite gradient -- plus the drop-in items of issue 12: ``isinstance``, product manifolds, ``dtype``
following ``.to()``, checkpoints in both directions, exact identities. geoopt's ``c = 0`` (flat) cases are not
ours: the ball refuses ``c <= 0`` (docs/numerics.md).
"""

from __future__ import annotations

import math

import geoopt
import pytest
import torch

from hypgeo import PoincareBall
from hypgeo import poincare as P
from hypgeo._limits import max_radius
from hypgeo.nn import HypMLR, MobiusLinear, ToPoincare

F32, F64 = torch.float32, torch.float64
#: geoopt's tolerances: float32 (atol 5e-5, rtol 5e-4); float64 numpy's assert_allclose defaults (rtol 1e-7, atol 0)
TOL = {F32: dict(atol=5e-5, rtol=5e-4), F64: dict(atol=0.0, rtol=1e-7)}
CURVATURES = ["one", "scalar", "batched", "tiny"]


def make_c(kind: str, dtype) -> torch.Tensor:
    g = torch.Generator().manual_seed(7)
    return {
        "one": torch.tensor(1.0),
        "scalar": torch.tensor(0.37),
        "batched": 0.05 + torch.rand(100, 1, generator=g),
        "tiny": 10.0 ** torch.arange(-15, 1, dtype=F64)[:, None],
    }[kind].to(dtype)


@pytest.fixture(params=[F32, F64], ids=["float32", "float64"])
def dtype(request):
    return request.param


@pytest.fixture(params=CURVATURES)
def ball(request, dtype):
    return PoincareBall(c=make_c(request.param, dtype), learnable=True).to(dtype)


def points(ball, dtype, seed):
    """geoopt's fixture: random directions, norms uniform up to min(radius, 100), projected."""
    g = torch.Generator().manual_seed(seed)
    n = ball.c.shape[0] if ball.c.dim() else 100
    a = torch.randn(n, 10, generator=g, dtype=F64) - 1
    a = a / a.norm(dim=-1, keepdim=True) * ball.radius.detach().double().clamp_max(100) * torch.rand(n, 10, generator=g, dtype=F64)
    return ball.projx(a.to(dtype)).detach().requires_grad_(True)


def grads_finite(out, *tensors, ball):
    out.sum().backward()
    for t in tensors:
        assert torch.isfinite(t.grad).all()
    assert torch.isfinite(ball.isp_c.grad).all()


def close(a, b, dtype, **kw):
    torch.testing.assert_close(a.detach(), b.detach(), **{**TOL[dtype], **kw})


# ------------------------------------------------------------------------------------------ gyrovector algebra
def test_left_cancellation(ball, dtype):
    a, b = points(ball, dtype, 0), points(ball, dtype, 1)
    res = ball.mobius_add(-a, ball.mobius_add(a, b))
    close(res, b, dtype)
    grads_finite(res, a, b, ball=ball)


def test_zero_is_an_exact_identity(ball, dtype):
    """Exact (geoopt is; old code: one ulp off in 8 % of float32 elements)."""
    a = points(ball, dtype, 2)
    zero = torch.zeros_like(a)
    assert torch.equal(ball.mobius_add(a, zero), a) and torch.equal(ball.mobius_add(zero, a), a)
    assert torch.equal(ball.mobius_sub(a, zero), a)
    assert torch.equal(ball.expmap0(zero), zero) and torch.equal(ball.expmap(a, zero), a)
    grads_finite(ball.mobius_add(zero, a) + ball.mobius_add(a, zero), a, ball=ball)


def test_negative_cancellation_and_negation(ball, dtype):
    a, b = points(ball, dtype, 3), points(ball, dtype, 4)
    assert torch.equal(ball.mobius_add(a, -a), torch.zeros_like(a))
    close(ball.mobius_add(-b, -a), -ball.mobius_add(b, a), dtype, atol=1e-7 if dtype == F32 else 1e-12)
    grads_finite(ball.mobius_add(-b, -a), a, b, ball=ball)


@pytest.mark.parametrize("n", range(5))
def test_n_additions_are_scalar_multiplication(ball, dtype, n):
    a = points(ball, dtype, 5)
    y = torch.zeros_like(a)
    for _ in range(n):
        y = ball.mobius_add(a, y)
    nt = torch.tensor(float(n), dtype=dtype, requires_grad=True)
    ny = ball.mobius_scalar_mul(nt, a)
    close(y, ny, dtype, atol=4e-5 if dtype == F32 else 1e-5, rtol=1e-3)
    grads_finite(ny, a, nt, ball=ball)


@pytest.mark.parametrize("shape", ["scalar", "rows"])
def test_scalar_multiplication_distributes_and_associates(ball, dtype, shape):
    a = points(ball, dtype, 6)
    g = torch.Generator().manual_seed(8)
    r1, r2 = ((torch.rand((a.shape[0], 1) if shape == "rows" else (), generator=g) * 2 - 1).to(dtype).requires_grad_() for _ in range(2))
    res = ball.mobius_scalar_mul(r1 + r2, a)
    close(ball.mobius_add(ball.mobius_scalar_mul(r1, a), ball.mobius_scalar_mul(r2, a)), res, dtype, rtol=1e-4, atol=5e-6 if dtype == F32 else 1e-7)
    close(ball.mobius_scalar_mul(r1, ball.mobius_scalar_mul(r2, a)), ball.mobius_scalar_mul(r1 * r2, a), dtype, rtol=1e-5 if dtype == F32 else 1e-7, atol=1e-5 if dtype == F32 else 1e-7)
    x1 = a / a.norm(dim=-1, keepdim=True)
    x2 = ball.mobius_scalar_mul(abs(r1), a) / ball.mobius_scalar_mul(r1, a).norm(dim=-1, keepdim=True)
    close(x1, x2, dtype, rtol=1e-5 if dtype == F32 else 1e-7, atol=1e-6 if dtype == F32 else 1e-10)
    grads_finite(res, a, r1, r2, ball=ball)


def test_coaddition_and_cosubtraction_invert(ball, dtype):
    a, b = points(ball, dtype, 9), points(ball, dtype, 10)
    close(ball.mobius_sub(ball.mobius_coadd(a, b), b), a, dtype, atol=5e-5, rtol=0)
    ah = ball.mobius_cosub(ball.mobius_add(a, b), b)
    close(ah, a, dtype, atol=1e-5, rtol=0)
    grads_finite(ah, a, b, ball=ball)


# ------------------------------------------------------------------------------------------------ geodesics
def test_geodesic_ends_and_equal_segments(ball, dtype):
    a, b = points(ball, dtype, 11), points(ball, dtype, 12)
    ends = dict(rtol=1e-5, atol=5e-5) if dtype == F32 else dict(rtol=1e-7, atol=1e-10)
    close(ball.geodesic(torch.tensor(0.0, dtype=dtype), a, b), a, dtype, **ends)
    close(ball.geodesic(torch.tensor(1.0, dtype=dtype), a, b), b, dtype, **ends)
    t = torch.linspace(0, 1, 13, dtype=dtype).view(13, 1, 1)
    gam = ball.geodesic(t, a, b)
    seg = ball.dist(gam[:-1], gam[1:], keepdim=True)
    close(seg, (ball.dist(a, b, keepdim=True) / 12).expand_as(seg), dtype, rtol=1e-5, atol=5e-3)
    grads_finite(seg, a, b, ball=ball)


def test_geodesic_unit_has_unit_speed(ball, dtype):
    a, u = points(ball, dtype, 13), points(ball, dtype, 14)
    t = torch.linspace(0, 1, 13, dtype=dtype).view(13, 1, 1)
    gam = ball.geodesic_unit(t, a, u)
    d = ball.dist(gam[:1], gam, keepdim=True)
    close(d, t.expand_as(d), dtype, atol=2e-4 if dtype == F32 else 1e-10, rtol=5e-5 if dtype == F32 else 1e-7)
    grads_finite(d, a, u, ball=ball)


def test_expmap_logmap_invert(ball, dtype):
    a, b = points(ball, dtype, 15), points(ball, dtype, 16)
    bh = ball.expmap(a, ball.logmap(a, b))
    close(bh, b, dtype, **(dict(rtol=1e-5, atol=5e-5) if dtype == F32 else {}))
    v = ball.logmap0(a)
    close(ball.expmap0(v), a, dtype, **(dict(atol=1e-5, rtol=1e-5) if dtype == F32 else {}))
    close(ball.norm(torch.zeros_like(v), v, keepdim=True), ball.dist0(a, keepdim=True), dtype)
    grads_finite(bh + ball.dist0(a, keepdim=True), a, b, ball=ball)


def test_steps_to_infinity_and_back(ball, dtype):
    """geoopt's 'add infinity and beyond': 100 rounds of huge steps, scalings and transports stay finite and end
    on the boundary. geoopt also expects the last huge step back to land near ``-a``: that holds for its boundary
    at radius 6.2, where float32 resolves a boundary point's direction to 1e-5 hyperbolic units; at our radius
    16.6 the same rounding of a direction is 0.3 units, the transported vector turns by up to 12 degrees, and the
    step back ends elsewhere on the boundary (a property of the range, listed in docs/numerics.md)."""
    a, b = points(ball, dtype, 17).detach(), points(ball, dtype, 18).detach()
    infty = b * 1e7
    for _ in range(100):
        z = ball.projx(ball.expmap(a, infty, project=False))
        assert torch.isfinite(z).all()
        z = ball.projx(ball.mobius_scalar_mul(torch.tensor(1000.0, dtype=dtype), z, project=False))
        assert torch.isfinite(z).all()
        infty = ball.transp(a, z, infty)
        assert torch.isfinite(infty).all()
        a = z
    z = ball.expmap(a, -infty)
    assert torch.isfinite(z).all()
    r = (ball.dist0(z.double()) * ball.c.detach().double().sqrt().squeeze(-1)).min()
    assert r > max_radius(1.0, dtype) - 1.5, r  # float64 boundary points measure 35.8-37 (docs/numerics.md)


# ------------------------------------------------------------------------------------------- linear maps
def test_matvec_zero_and_fn_apply(ball, dtype):
    a = points(ball, dtype, 19)
    z = ball.mobius_matvec(a.new_zeros(3, 10), a)
    assert torch.equal(z, torch.zeros_like(z))
    g = torch.Generator().manual_seed(20)
    m, m2 = (torch.randn(10, 10, generator=g).to(dtype) for _ in range(2))
    y = ball.mobius_fn_apply(lambda x: x @ m.T, a)
    close(y, ball.mobius_matvec(m, a), dtype, atol=1e-5 if dtype == F32 else 0.0)
    chain = ball.mobius_fn_apply_chain(a, lambda x: x @ m.T, lambda x: x @ m2.T)
    close(chain, ball.mobius_matvec(m2, ball.mobius_matvec(m, a)), dtype, atol=1e-5 if dtype == F32 else 0.0)
    grads_finite(y + chain, a, ball=ball)


def test_pointwise_mul_is_a_diagonal_matvec(ball, dtype):
    a = points(ball, dtype, 21)
    w = torch.rand(10, generator=torch.Generator().manual_seed(22)).to(dtype)
    close(ball.mobius_pointwise_mul(w, a), ball.mobius_matvec(torch.diag(w), a), dtype)


# ------------------------------------------------------------------------------------------------ transport
def test_transport_preserves_inner_products(ball, dtype):
    a, b = points(ball, dtype, 23), points(ball, dtype, 24)
    g = torch.Generator().manual_seed(25)
    v0, u0 = (torch.rand(a.shape, generator=g).to(dtype) + 1e-5 for _ in range(2))
    zero = torch.zeros_like(a)
    va, ua = ball.transp0(a, v0), ball.transp0(a, u0)
    close(ball.inner(a, va, ua, keepdim=True), ball.inner(zero, v0, u0, keepdim=True), dtype, atol=1e-6, rtol=1e-6)
    close(va, ball.transp(zero, a, v0), dtype, atol=1e-6, rtol=1e-6)
    v1, u1 = ball.transp(a, b, v0), ball.transp(a, b, u0)
    close(ball.inner(b, v1, u1, keepdim=True), ball.inner(a, v0, u0, keepdim=True), dtype, atol=1e-6, rtol=1e-6)
    grads_finite(ball.inner(b, v1, u1), a, b, ball=ball)


# ------------------------------------------------------------------------------------------ planes, sproj
def test_distance_to_the_plane_through_a_along_the_normal(ball, dtype):
    a = points(ball, dtype, 26)
    v = torch.rand(a.shape, generator=torch.Generator().manual_seed(27)).to(dtype).requires_grad_()
    vr = v / ball.norm(a, v, keepdim=True)
    z = ball.expmap(a, vr)
    close(ball.dist2plane(z, a, vr), ball.dist(a, z), dtype, atol=2e-4, rtol=1e-4)
    grads_finite(ball.dist2plane(z, a, vr) + ball.dist(a, z), a, v, ball=ball)


def test_stereographic_projection_round_trip_and_antipode(ball, dtype):
    a = points(ball, dtype, 28)
    back = ball.sproj(ball.inv_sproj(a))
    close(back, a, dtype, atol=1e-5, rtol=0)
    assert torch.equal(ball.antipode(a), -a)
    grads_finite(back, a, ball=ball)


# ---------------------------------------------------------------------------------------------- midpoints
@pytest.mark.parametrize("lincomb", [True, False])
@pytest.mark.parametrize("variant", ["all", "reduce0", "weighted", "zero", "zero_sum_posweight"])
def test_weighted_midpoint(lincomb, variant):
    ball = PoincareBall(c=1.0, learnable=True)
    a = ball.random(2, 3, 10).detach().requires_grad_(True)
    if variant == "zero_sum_posweight":
        a = ball.expmap0(torch.eye(3, 10)).detach().requires_grad_(True)
        w = torch.rand(3, generator=torch.Generator().manual_seed(29))
        mid = ball.weighted_midpoint(a, lincomb=lincomb, weights=w - w.mean(), posweight=True)
        assert mid.shape == (10,)
    elif variant == "all":
        mid = ball.weighted_midpoint(a, lincomb=lincomb)
        assert mid.shape == (10,)
    else:
        w = {"reduce0": None, "weighted": torch.rand(2, 3), "zero": torch.zeros(2, 3)}[variant]
        mid = ball.weighted_midpoint(a, w, reducedim=[0], lincomb=lincomb)
        assert mid.shape == (3, 10)
        if variant == "zero":
            assert torch.allclose(mid, torch.zeros_like(mid))
    assert torch.isfinite(mid).all()
    mid.sum().backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(ball.isp_c.grad).all()
    if variant not in ("zero", "zero_sum_posweight"):
        assert ball.isp_c.grad != 0


# ------------------------------------------------------------------- geoopt's math-level gradient checks
def test_project_and_maps_have_finite_gradients_over_all_magnitudes():
    """geoopt's test_project_k_grad (and its tanh / artanh / arsinh gradient checks): inputs of magnitude 1e-15..1
    (and 0), one curvature per row from 1e-15 to 1, gradients finite for the inputs and the curvature."""
    mags = 10.0 ** torch.arange(-15, 1, dtype=F64)
    inp = torch.cat([-mags.flip(0), torch.zeros(1, dtype=F64), mags]).requires_grad_()
    vec = inp[:, None] * torch.ones(inp.shape[0], 10, dtype=F64)
    c = torch.cat([mags.flip(0), mags[-1:], mags]).detach().requires_grad_()
    ball = PoincareBall(c=c[:, None].detach())
    outs = [P.project(vec, c=c[:, None]), P.expmap0(vec, c=c[:, None]), P.logmap0(P.project(vec, c=c[:, None]), c=c[:, None])]
    sum(o.sum() for o in outs).backward()
    assert torch.isfinite(inp.grad).all() and torch.isfinite(c.grad).all()
    assert torch.isfinite(ball.projx(vec)).all()


# ---------------------------------------------- geoopt's test_manifold_basic: the ball as a Riemannian manifold
def _basic_case():
    """geoopt's poincare_case: a float64 point of norm tanh(|e|) and a tangent vector, in dimension 3."""
    g = torch.Generator().manual_seed(42)
    ex, ev = (torch.randn(3, generator=g, dtype=F64) / 3 for _ in range(2))
    return torch.tanh(ex.norm()) * ex / ex.norm(), ev


@pytest.mark.parametrize("scaled", [False, True], ids=["ball", "Scaled"])
@pytest.mark.parametrize("seed", range(3))
def test_manifold_basic_properties(scaled, seed):
    """projx keeps an inside point, proju is the identity (the tangent space is R^n) and passes the tangent check,
    every batched call (projx, proju, retr, transp_follow_retr) equals the call on each item, expmap / logmap
    invert to 1e-6, logmap(x, x) = 0, and dist(x, expmap(x, v)) equals norm(x, v) to geoopt's 1e-7 relative;
    for the ball and for geoopt.Scaled(ball, 2)."""
    torch.manual_seed(seed)
    ball = PoincareBall().double()
    m = geoopt.Scaled(ball, 2) if scaled else ball
    x, v = _basic_case()
    torch.testing.assert_close(m.projx(x), x, atol=1e-6, rtol=0)
    m.assert_check_point_on_manifold(m.projx(x * 10))
    pv = m.proju(x, v)
    m.assert_check_vector_on_tangent(x, pv)
    torch.testing.assert_close(pv, v, atol=1e-6, rtol=0)
    xs, vs = torch.stack([x] * 4), torch.stack([v] * 4)
    w = torch.randn(4, 3, dtype=F64)
    ys, qs = m.retr(xs, m.proju(xs, vs)), m.transp_follow_retr(xs, m.proju(xs, vs), m.proju(xs, w))
    m.assert_check_point_on_manifold(ys)
    m.assert_check_vector_on_tangent(ys, qs)
    for i in range(4):
        torch.testing.assert_close(m.projx(xs * 10)[i], m.projx(x * 10), atol=1e-7, rtol=0)
        torch.testing.assert_close(ys[i], m.retr(x, v), atol=1e-5, rtol=0)
        torch.testing.assert_close(qs[i], m.transp_follow_retr(x, v, w[i]), atol=1e-5, rtol=0)
    u = m.proju(xs, torch.randn(3, dtype=F64))
    y = m.expmap(xs, u)
    torch.testing.assert_close(m.expmap(xs, m.logmap(xs, y)), y, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(m.logmap(xs, xs), torch.zeros_like(xs), atol=1e-6, rtol=0)
    torch.testing.assert_close(m.dist(x, m.expmap(x, v)), m.norm(x, v), rtol=1e-7, atol=0)


def test_origin_of_a_product_with_the_ball():
    """geoopt's test_origin product case: the origin of a product holding our ball is on the product."""
    pm = geoopt.ProductManifold((geoopt.Sphere(), 10), (PoincareBall(), 3), (geoopt.Stiefel(), (20, 2)), (geoopt.Euclidean(), 43))
    pm.assert_check_point_on_manifold(pm.origin(20, pm.n_elements))


# --------------------------------------------------------------------------------- the manifold as an object
def test_is_a_geoopt_poincare_ball_and_works_in_products():
    """Old code: not a geoopt.PoincareBall; dtype always float64, so ProductManifold refused it beside float32
    manifolds; StereographicProductManifold refused it as not Stereographic."""
    ball = PoincareBall()
    assert isinstance(ball, geoopt.PoincareBall) and isinstance(ball, geoopt.Stereographic)
    pm = geoopt.ProductManifold((ball, 3), (geoopt.PoincareBall(), 2), (geoopt.Euclidean(), 1))
    x = pm.random(4, pm.n_elements)
    pm.assert_check_point_on_manifold(pm.projx(x))
    assert pm.dist(x, pm.projx(x.flip(0))).shape == (4,)
    spm = geoopt.StereographicProductManifold((ball, 3), (geoopt.PoincareBall(), 2))
    y = spm.random(4, 5)
    assert spm.mobius_add(y, y).shape == (4, 5) and torch.isfinite(spm.dist(y, y.flip(0))).all()
    with pytest.raises(ValueError, match="same dtype"):
        geoopt.ProductManifold((PoincareBall(), 2), (PoincareBall().double(), 2))
    assert geoopt.utils.ismanifold(ball, geoopt.Stereographic)


def test_dtype_and_device_follow_to():
    ball = PoincareBall(c=0.7)
    assert ball.dtype == torch.get_default_dtype()
    assert ball.double().dtype == F64 and ball.float().dtype == F32 and ball.half().dtype == torch.float16
    assert ball.c.item() == 0.7 and ball.device == torch.device("cpu")


def test_batched_curvature():
    """Old code: PoincareBall(c of shape (B, 1)) raised ValueError."""
    c = torch.tensor([[0.5], [1.0], [4.0]], dtype=F64)
    ball = PoincareBall(c=c)
    x = ball.random(3, 5, dtype=F64)
    for i in range(3):
        one = PoincareBall(c=float(c[i]))
        torch.testing.assert_close(ball.dist0(x)[i], one.dist0(x[i]), rtol=1e-12, atol=0)
        torch.testing.assert_close(ball.expmap(x, x)[i], one.expmap(x[i], x[i]), rtol=1e-12, atol=0)
    assert torch.isfinite(PoincareBall(c=c, learnable=True).c).all()


def test_checkpoints_load_both_ways():
    """Old code: our fixed ball saved ``fixed_c``, so a geoopt checkpoint (``isp_c``) did not load. A fixed ball
    takes geoopt's checkpoint of its own ``c`` and refuses another (geoopt's ball adopts it)."""
    theirs = geoopt.PoincareBall(c=0.3)
    ours = PoincareBall(c=0.3)
    ours.load_state_dict(theirs.state_dict())
    assert ours.c.item() == 0.3  # geoopt's float32 isp_c of 0.3 is 0.3 to its rounding: the exact c stays
    with pytest.raises(ValueError, match=r"isp_c: .*c=0\.3\d*, this ball has c=2\.0"):  # geoopt's 0.3000001
        PoincareBall(c=2.0).load_state_dict(theirs.state_dict())
    back = geoopt.PoincareBall(c=5.0)
    back.load_state_dict(PoincareBall(c=0.8).state_dict())
    assert back.c.item() == pytest.approx(0.8, rel=1e-6)
    learn = PoincareBall(c=1.0, learnable=True)
    learn.load_state_dict(geoopt.PoincareBall(c=0.6, learnable=True).state_dict())
    assert learn.c.item() == pytest.approx(0.6, rel=1e-6)


def test_origin_and_scaled_manifold():
    ball = PoincareBall()
    o = ball.origin(3, 10, 10)
    ball.assert_check_point_on_manifold(o)
    assert o.manifold is ball
    with pytest.raises(ValueError):
        ball.origin(())
    scaled = geoopt.Scaled(ball, 2)
    x = ball.random(4, 3, dtype=F64)
    torch.testing.assert_close(scaled.dist(x, x.flip(0)), 2 * ball.dist(x, x.flip(0)))
    scaled.assert_check_point_on_manifold(scaled.projx(x * 10))


@pytest.mark.parametrize("optim", ["sgd", "adam"])
def test_riemannian_optimisers_reach_a_target(optim):
    ball = PoincareBall(c=1.0)
    torch.manual_seed(0)
    target = ball.random(5, 3, dtype=F64)
    x = geoopt.ManifoldParameter(ball.random(5, 3, dtype=F64), manifold=ball)
    cls = geoopt.optim.RiemannianSGD if optim == "sgd" else geoopt.optim.RiemannianAdam
    opt = cls([x], lr=0.05)
    for _ in range(600):
        opt.zero_grad()
        ball.dist2(x, target).sum().backward()
        opt.step()
    assert ball.dist(x, target).max() < 1e-3
    ball.assert_check_point_on_manifold(x)


# ------------------------------------------------------------------------------------ layers keep their c
@pytest.mark.parametrize("make", [lambda c: ToPoincare(c=c), lambda c: MobiusLinear(4, 3, c=c), lambda c: HypMLR(4, 3, c=c)])
def test_layers_keep_c_in_their_state_dict_and_refuse_another(make):
    """Old code: a layer's fixed c was not in its state dict, so loading weights into a layer built with another
    c silently changed its outputs."""
    a, b = make(0.5), make(2.0)
    key = next(k for k in a.state_dict() if k.endswith("curvature.c"))
    assert a.state_dict()[key].dtype == F64 and float(a.state_dict()[key]) == 0.5
    with pytest.raises(ValueError, match=key.replace(".", r"\.") + r".*c=0\.5.*c=2\.0"):
        b.load_state_dict(a.state_dict())
    make(0.5).load_state_dict(a.state_dict())
    assert float(a.half().state_dict()[key]) == 0.5  # stays float64 through a cast

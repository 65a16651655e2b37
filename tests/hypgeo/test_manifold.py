"""hypgeo.PoincareBall: geoopt parity, curvature handling, the outside-the-ball policy, Riemannian optimisers."""

import math

import geoopt
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import hypgeo.manifold
from hypgeo import PoincareBall, lorentz, poincare
from hypgeo._limits import NORM64_ROUNDING, inside_ball, max_norm
from hypgeo.distributions import WrappedNormal

C = 0.7
D = 5


@pytest.fixture
def balls():
    """Our ball and geoopt's with the same curvature, both built in float64 (geoopt's softplus-parametrised c
    then equals C to float64 rounding)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        ours, ref = PoincareBall(c=C), geoopt.PoincareBall(c=C)
    finally:
        torch.set_default_dtype(old)
    return ours, ref


def _points(gen, *shape, max_scaled_norm=0.9):
    v = torch.randn(*shape, D, generator=gen, dtype=torch.float64)
    r = torch.rand(*shape, 1, generator=gen, dtype=torch.float64) * max_scaled_norm
    return v / v.norm(dim=-1, keepdim=True) * r / math.sqrt(C)


def _inputs():
    gen = torch.Generator().manual_seed(0)
    x, y, z = _points(gen, 6), _points(gen, 6), _points(gen, 6)
    u = torch.randn(6, D, generator=gen, dtype=torch.float64) * 0.3
    v = torch.randn(6, D, generator=gen, dtype=torch.float64) * 0.3
    return gen, x, y, z, u, v


def ref_inv_sproj(x):
    """geoopt's inverse stereographic projection of ``x`` (hyperboloid points, time last), in float64."""
    return geoopt.manifolds.stereographic.math.inv_sproj(x, k=torch.tensor(-C, dtype=torch.float64))


def _parity_cases():
    gen, x, y, z, u, v = _inputs()
    xs = _points(gen, 3, 4)
    w = torch.rand(3, 4, generator=gen, dtype=torch.float64) + 0.1
    w_signed = w * torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=torch.float64)
    m_square = torch.randn(D, D, generator=gen, dtype=torch.float64) * 0.5
    m_wide = torch.randn(3, D, generator=gen, dtype=torch.float64) * 0.5
    t = torch.rand(6, 1, generator=gen, dtype=torch.float64)
    r = torch.rand(6, 1, generator=gen, dtype=torch.float64) * 3
    small_u = u * 0.1  # retr = projx(x + u): keep x + u inside so both libraries compare the same thing
    return {
        "dist": [((x, y), {}), ((x, y), {"keepdim": True}), ((x.T, y.T), {"dim": 0})],
        "dist2": [((x, y), {})],
        "dist0": [((x,), {}), ((x,), {"keepdim": True})],
        "dist2plane": [
            ((x, y, u), {}),
            ((x, y, u), {"signed": True}),
            ((x, y, u), {"scaled": True, "keepdim": True}),
        ],
        "egrad2rgrad": [((x, u), {})],
        "expmap": [((x, u), {}), ((x, u), {"project": False})],
        "expmap0": [((u,), {})],
        "logmap": [((x, y), {})],
        "logmap0": [((x,), {})],
        "expmap_transp": [((x, u, v), {})],
        "transp_follow_expmap": [((x, u, v), {})],
        "retr": [((x, small_u), {})],
        "retr_transp": [((x, small_u, v), {})],
        "transp_follow_retr": [((x, small_u, v), {})],
        "transp": [((x, y, v), {})],
        "transp0": [((y, v), {})],
        "transp0back": [((y, v), {})],
        "geodesic": [((t, x, y), {}), ((torch.tensor(0.3, dtype=torch.float64), x, y), {})],
        "gyration": [((x, y, z), {})],
        # keepdim=True only: geoopt 0.5.1's inner broadcasts (6, 1) * (6,) to (6, 6) when keepdim=False.
        "inner": [((x, u, v), {"keepdim": True}), ((x, u), {"keepdim": True})],
        "component_inner": [((x, u, v), {})],
        "norm": [((x, u), {}), ((x, u), {"keepdim": True})],
        "lambda_x": [((x,), {}), ((x,), {"keepdim": True})],
        "mobius_add": [((x, y), {}), ((x.T, y.T), {"dim": 0})],
        "mobius_sub": [((x, y), {})],
        "mobius_scalar_mul": [((r, x), {}), ((torch.tensor(2.5, dtype=torch.float64), x), {})],
        "mobius_matvec": [((m_square, x), {}), ((m_wide, x), {})],
        "mobius_fn_apply": [((lambda a, s: s * torch.tanh(a), x, 0.5), {})],
        "mobius_fn_apply_chain": [((x, torch.tanh, lambda a: 2.0 * a), {})],
        "projx": [((x,), {})],
        "proju": [((x, u[:1]), {})],
        "weighted_midpoint": [
            ((xs,), {"reducedim": [1]}),
            ((xs, w), {"reducedim": [1]}),
            ((xs, w), {"reducedim": [0, 1]}),
            ((xs, w), {"reducedim": [1], "keepdim": True}),
            ((xs, w), {"reducedim": [0], "lincomb": True}),
            ((xs, w_signed), {"reducedim": [1], "posweight": True}),
            ((xs[0],), {}),
        ],
        "mobius_coadd": [((x, y), {})],
        "mobius_cosub": [((x, y), {})],
        "mobius_pointwise_mul": [((u[0], x), {})],
        "geodesic_unit": [((t, x, u), {}), ((torch.tensor(1.7, dtype=torch.float64), x, u), {})],
        "sproj": [((ref_inv_sproj(x),), {})],
        "inv_sproj": [((x,), {})],
        "antipode": [((x,), {})],
        "pack_point": [((x,), {})],
        "unpack_tensor": [((x,), {})],
    }


# Shared public names that are not compared value-for-value above, with the test that covers each.
NOT_VALUE_COMPARED = {
    "c": "test_curvature_attributes",
    "k": "test_curvature_attributes",
    "radius": "test_curvature_attributes",
    "dtype": "test_curvature_attributes",
    "device": "test_curvature_attributes",
    "name": "test_class_attributes",
    "ndim": "test_class_attributes",
    "reversible": "test_class_attributes",
    "random": "test_random_samplers_match_geoopt",
    "random_normal": "test_random_samplers_match_geoopt",
    "wrapped_normal": "test_random_samplers_match_geoopt",
    "origin": "test_random_samplers_match_geoopt",
    "check_point": "test_check_point_raises_with_the_norm",
    "assert_check_point": "test_check_point_raises_with_the_norm",
    "check_point_on_manifold": "test_check_point_raises_with_the_norm",
    "assert_check_point_on_manifold": "test_check_point_raises_with_the_norm",
    "check_vector": "test_tangent_checks",
    "assert_check_vector": "test_tangent_checks",
    "check_vector_on_tangent": "test_tangent_checks",
    "assert_check_vector_on_tangent": "test_tangent_checks",
}


def _public(cls):
    module_names = set(dir(torch.nn.Module))
    return {n for n in dir(cls) if not n.startswith("_") and n not in module_names}


def test_every_shared_public_name_is_covered():
    shared = _public(PoincareBall) & _public(geoopt.PoincareBall)
    covered = set(_parity_cases()) | set(NOT_VALUE_COMPARED)
    assert shared - covered == set()
    assert covered - shared == set()


def test_every_geoopt_name_is_offered_and_none_runs_geoopt_code():
    """Old code: seven geoopt methods were missing (antipode, geodesic_unit, inv_sproj, mobius_coadd,
    mobius_cosub, mobius_pointwise_mul, sproj). Ours subclasses geoopt's ball, so every method geoopt's
    Stereographic / PoincareBall defines must be overridden here, with geoopt's parameter names and order."""
    import inspect

    assert _public(geoopt.PoincareBall) - _public(PoincareBall) == set()
    ours = {k for cls in PoincareBall.__mro__ if cls.__module__.startswith("hypgeo") for k in cls.__dict__}
    for cls in (geoopt.Stereographic, geoopt.PoincareBall):
        for name, attr in cls.__dict__.items():
            if name.startswith("__") or name in ("name", "ndim", "reversible"):
                continue
            assert name in ours, name
            if callable(attr):
                theirs = list(inspect.signature(attr).parameters)
                mine = list(inspect.signature(getattr(PoincareBall, name)).parameters)
                assert mine[: len(theirs)] == theirs, (name, mine, theirs)


@pytest.mark.parametrize("name", sorted(_parity_cases()))
def test_method_matches_geoopt(balls, name):
    ours, ref = balls
    for args, kwargs in _parity_cases()[name]:
        got, want = getattr(ours, name)(*args, **kwargs), getattr(ref, name)(*args, **kwargs)
        got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert g.shape == w.shape, (name, kwargs)
            assert g.dtype == torch.float64
            torch.testing.assert_close(g, w, rtol=1e-9, atol=1e-12, msg=lambda m: f"{name}{kwargs}: {m}")


def test_class_attributes():
    ball = PoincareBall()
    assert ball.name == "PoincareBall"
    assert ball.ndim == 1 and ball.reversible is False
    assert isinstance(ball, geoopt.Manifold)


def test_curvature_attributes():
    """The state is geoopt's (``isp_c``, old code: a ``fixed_c`` buffer), the dtype follows ``.to()`` (old code:
    always float64), and a fixed c is still used exactly."""
    fixed = PoincareBall(c=0.5)
    assert list(fixed.state_dict()) == ["isp_c"] and list(geoopt.PoincareBall(c=0.5).state_dict()) == ["isp_c"]
    assert not any(p.requires_grad for p in fixed.parameters())
    assert fixed.c.item() == 0.5 and fixed.k.item() == -0.5
    assert fixed.radius.item() == pytest.approx(2**0.5)
    assert fixed.c.dtype == torch.float64 and fixed.device == torch.device("cpu")
    assert fixed.dtype == torch.get_default_dtype()
    assert PoincareBall(c=0.7).c.item() == 0.7  # exact, not the float32 neighbour of 0.7
    # Casting a model that holds the ball changes its dtype (as geoopt's) but does not round a fixed c.
    for cast, dtype in ((torch.nn.Module.half, torch.float16), (torch.nn.Module.double, torch.float64),
                        (lambda m: m.to(torch.bfloat16), torch.bfloat16)):
        casted = cast(torch.nn.Sequential(PoincareBall(c=0.7)))[0]
        assert casted.dtype == dtype and casted.c.dtype == torch.float64 and casted.c.item() == 0.7
    learn = PoincareBall(c=2.0, learnable=True)
    assert [n for n, _ in learn.named_parameters()] == ["isp_c"]
    assert learn.c.item() == pytest.approx(2.0, rel=1e-6)
    assert learn.dtype == torch.get_default_dtype() and learn.double().c.dtype == torch.float64
    assert torch.equal(learn.k, -learn.c)
    # Large c: the inverse softplus must not overflow.
    assert PoincareBall(c=500.0, learnable=True).c.item() == pytest.approx(500.0, rel=1e-6)
    # State dicts round-trip; a fixed ball refuses another c (the rule: tests/hypgeo/test_curvature_loading.py).
    other = PoincareBall(c=1.0)
    with pytest.raises(ValueError, match=r"isp_c: .*c=0\.5, this ball has c=1\.0"):
        other.load_state_dict(fixed.state_dict())
    assert other.c.item() == 1.0
    same = PoincareBall(c=0.5)
    same.load_state_dict(fixed.state_dict())
    assert same.c.item() == 0.5  # the same checkpointed value keeps the exact c


def test_learnable_curvature_gets_gradients_and_stays_positive():
    ball = PoincareBall(c=1.0, learnable=True)
    x = torch.tensor([[0.3, 0.4], [-0.5, 0.1]])
    y = torch.tensor([[0.0, -0.6], [0.2, 0.2]])
    ball.dist(x, y).sum().backward()
    assert ball.isp_c.grad is not None and ball.isp_c.grad.abs().item() > 0
    # The distance grows with c at fixed coordinates: a gradient step downhill must lower c, never below 0.
    opt = torch.optim.SGD(ball.parameters(), lr=100.0)
    for _ in range(5):
        opt.zero_grad()
        ball.dist(x, y).sum().backward()
        opt.step()
        assert ball.c.item() > 0
    assert ball.c.item() < 1.0
    # A fixed ball passes no gradient to c.
    fixed = PoincareBall(c=1.0)
    fixed.dist(x, y).sum()
    assert not fixed.c.requires_grad


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), -0.5])
def test_bad_curvature_is_rejected_with_its_value(bad):
    with pytest.raises(ValueError, match=f"c={bad!r}"):
        PoincareBall(c=bad)
    with pytest.raises(ValueError, match=f"c={bad!r}"):
        PoincareBall(c=torch.tensor(bad), learnable=True)


def test_non_scalar_curvature_is_rejected():
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        PoincareBall(c=torch.tensor([1.0, 2.0]))
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        PoincareBall(c=torch.ones(2, 2))


def test_check_point_raises_with_the_norm():
    ball = PoincareBall(c=4.0)  # radius 0.5
    inside = torch.tensor([[0.1, 0.2], [0.0, 0.49]])
    assert ball.check_point(inside) is True
    assert ball.check_point(inside, explain=True) == (True, None)
    outside = torch.tensor([[0.1, 0.2], [0.3, 0.4], [0.0, 3.0]])
    with pytest.raises(ValueError, match=r"norm 3\.0.*radius 1/sqrt\(c\) = 0\.5.*2 of 3 points"):
        ball.check_point(outside)
    with pytest.raises(ValueError, match=r"norm nan"):
        ball.check_point(torch.tensor([[float("nan"), 0.0]]))
    with pytest.raises(ValueError, match="not valid"):
        ball.check_point(torch.tensor(0.1))  # no manifold dimension
    ok, reason = ball.check_point_on_manifold(outside, explain=True)
    assert ok is False and "norm 3.0" in reason
    assert ball.check_point_on_manifold(inside)
    with pytest.raises(ValueError, match=r"norm 3\.0"):
        ball.assert_check_point_on_manifold(outside)
    # geoopt's ManifoldTensor only checks the shape at construction, so raw data may be projected afterwards.
    p = geoopt.ManifoldParameter(outside.clone(), manifold=ball)
    with torch.no_grad():
        p.proj_()
    assert ball.check_point(p) is True


#: Rescaled norms sqrt(c)|x| around the sphere, in float64 steps: 1 - 2**-53 is the largest float below 1, and
#: 1 + k eps the k-th float above it.
_EPS64 = torch.finfo(torch.float64).eps
_AROUND_ONE = [1 - 2 * _EPS64, 1 - _EPS64, 1 - _EPS64 / 2, 1.0, 1 + _EPS64, 1 + 3 * _EPS64, 1 + 4 * _EPS64,
               1 + 5 * _EPS64, 1 + 16 * _EPS64, math.inf, math.nan]


@pytest.mark.parametrize("c", [1.0, 4.0])
def test_the_inside_checks_are_one_definition(c):
    """PoincareBall.check_point, the input checks of hypgeo.lorentz and the loc and support checks of
    hypgeo.distributions all apply hypgeo._limits.inside_ball: the open ball (no slack) for the first two, the
    slack NORM64_ROUNDING (4 eps of float64) for the third. Points on one axis and sqrt(c) = 1 or 2, so every
    rescaled norm below is exact."""
    ball = PoincareBall(c=c)
    support = WrappedNormal(torch.zeros(2, dtype=torch.float64), 0.5, c=c).support
    for r in _AROUND_ONE:
        x = torch.tensor([[r / math.sqrt(c), 0.0]], dtype=torch.float64)
        rn = torch.tensor(r, dtype=torch.float64)
        strict = bool(inside_ball(rn))
        tolerant = bool(inside_ball(rn, slack=NORM64_ROUNDING))
        assert strict == (r < 1), r  # NaN and Inf are outside
        assert tolerant == (r < 1 + 4 * _EPS64), r
        assert ball.check_point_on_manifold(x) is strict, r
        for convert in (lorentz.poincare_to_lorentz, lorentz.poincare_to_klein, lorentz.klein_to_poincare):
            try:
                convert(x, c=c)
                converted = True
            except ValueError:
                converted = False
            assert converted is strict, (convert.__name__, r)
        try:
            WrappedNormal(x[0], 0.5, c=c)
            built = True
        except ValueError:
            built = False
        assert built is tolerant, r
        assert bool(support.check(x)) is tolerant, r  # what log_prob checks a value against (validate_args)


@pytest.mark.parametrize("slack", [-1e-16, math.inf, math.nan, "0", True])
def test_inside_ball_refuses_a_bad_slack(slack):
    with pytest.raises(ValueError, match="slack"):
        inside_ball(torch.zeros(3, dtype=torch.float64), slack=slack)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_projx_maps_outside_points_onto_the_dtype_boundary(dtype):
    ball = PoincareBall(c=C)
    x = torch.tensor([[0.1, 0.2, 0.0], [30.0, -40.0, 0.0], [1.0 / math.sqrt(C), 0.0, 0.0]], dtype=dtype)
    p = ball.projx(x)
    assert torch.equal(p[0], x[0])
    bound = max_norm(C, dtype)
    n = p.double().norm(dim=-1)
    assert (n[1:] <= bound * (1 + 2 * torch.finfo(dtype).eps)).all() and (n[1:] < 1 / math.sqrt(C)).all()
    torch.testing.assert_close(p[1] / n[1], x[1].double() / x[1].double().norm(), check_dtype=False)
    assert ball.check_point(p) is True
    # The boundary is far out: radius >= 16 (float32) / 36 (float64).
    assert ball.dist0(p[1:]).min().item() * math.sqrt(C) >= (16.0 if dtype == torch.float32 else 36.0)


def test_points_built_by_the_ball_stay_inside_it():
    ball = PoincareBall()
    huge = torch.full((4, 8), 1e6)
    far = ball.projx(huge)
    for p in (ball.expmap0(huge), ball.expmap(torch.zeros(4, 8), huge), ball.mobius_add(far, far)):
        assert torch.isfinite(p).all()
        assert ball.check_point(p) is True


def test_tangent_checks():
    ball = PoincareBall()
    x, u = torch.zeros(3, 2), torch.ones(3, 2)
    assert ball.check_vector(u) and ball.check_vector_on_tangent(x, u)
    ok, reason = ball.check_vector_on_tangent(x, torch.tensor([[float("inf"), 0.0]]), explain=True)
    assert ok is False and "non-finite" in reason
    with pytest.raises(ValueError, match="non-finite"):
        ball.assert_check_vector_on_tangent(x, torch.tensor([[float("inf"), 0.0]]))
    ball.assert_check_vector(u)
    with pytest.raises(ValueError):
        ball.assert_check_vector(torch.tensor(1.0))


def test_random_samplers_match_geoopt(balls):
    ours, ref = balls
    for name in ("random", "random_normal"):
        torch.manual_seed(3)
        a = getattr(ours, name)(4, D, std=0.7, dtype=torch.float64)
        torch.manual_seed(3)
        b = getattr(ref, name)(4, D, std=0.7, dtype=torch.float64)
        assert isinstance(a, geoopt.ManifoldTensor) and a.manifold is ours
        torch.testing.assert_close(a.data, b.data, rtol=1e-9, atol=1e-12)
    mean = ours.random(D, dtype=torch.float64)
    torch.manual_seed(4)
    a = ours.wrapped_normal(4, D, mean=mean.data, std=0.3)
    torch.manual_seed(4)
    b = ref.wrapped_normal(4, D, mean=mean.data, std=0.3)
    torch.testing.assert_close(a.data, b.data, rtol=1e-9, atol=1e-12)
    o = ours.origin(2, D)
    assert torch.equal(o, ref.origin(2, D)) and isinstance(o, geoopt.ManifoldTensor)
    assert ours.random(3, D, dtype=torch.float32).dtype == torch.float32


def test_transp0back_inverts_transp0():
    ball = PoincareBall(c=C)
    _, x, _, _, u, _ = _inputs()
    torch.testing.assert_close(ball.transp0back(x, ball.transp0(x, u)), u)


def test_weighted_midpoint_rejects_bad_reducedim():
    ball = PoincareBall()
    with pytest.raises(ValueError, match="reducedim=\\[2\\]"):
        ball.weighted_midpoint(torch.zeros(3, 4, 2), reducedim=[2])


def _optimise(ball, opt_cls, steps, dtype, **opt_kw):
    target = torch.tensor([0.5, -0.3, 0.6], dtype=dtype)
    p = geoopt.ManifoldParameter(torch.tensor([-0.2, 0.1, 0.05], dtype=dtype), manifold=ball)
    opt = opt_cls([p], **opt_kw)
    losses, path = [], []
    for _ in range(steps):
        opt.zero_grad()
        loss = ball.dist(p, target) ** 2
        loss.backward()
        opt.step()
        losses.append(loss.item())
        path.append(p.detach().clone())
    return losses, path, target


@pytest.mark.parametrize(
    "opt_cls, kw", [(geoopt.optim.RiemannianAdam, {"lr": 0.05}), (geoopt.optim.RiemannianSGD, {"lr": 0.05})]
)
def test_riemannian_optimisers_reach_a_target(opt_cls, kw):
    ball = PoincareBall(c=1.0)
    losses, path, target = _optimise(ball, opt_cls, 150, torch.float32, **kw)
    assert losses[-1] < 1e-3 * losses[0]
    assert all(ball.check_point(q) for q in path)
    assert ball.dist(path[-1], target).item() < 0.05


@pytest.mark.parametrize(
    "opt_cls, kw",
    [
        (geoopt.optim.RiemannianAdam, {"lr": 0.1}),
        (geoopt.optim.RiemannianAdam, {"lr": 0.1, "stabilize": 2, "amsgrad": True}),
        (geoopt.optim.RiemannianSGD, {"lr": 0.02, "momentum": 0.9}),
        (geoopt.optim.RiemannianSGD, {"lr": 0.1}),
    ],
)
def test_optimiser_trajectory_matches_geoopt_in_float64(balls, opt_cls, kw):
    ours, ref = balls
    _, ours_path, _ = _optimise(ours, opt_cls, 8, torch.float64, **kw)
    _, ref_path, _ = _optimise(ref, opt_cls, 8, torch.float64, **kw)
    # The steps stay inside both libraries' boundaries, so both compute the same maths (no projection differs).
    assert max(q.norm().item() for q in ref_path) < 0.99 / math.sqrt(C)
    for step, (a, b) in enumerate(zip(ours_path, ref_path)):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12, msg=lambda m: f"step {step}: {m}")


def test_learnable_curvature_trains_with_riemannian_adam():
    ball = PoincareBall(c=1.0, learnable=True)
    p = geoopt.ManifoldParameter(torch.tensor([0.3, 0.2]), manifold=ball)
    opt = geoopt.optim.RiemannianAdam([p, *ball.parameters()], lr=0.05)
    target = torch.tensor(3.0)
    first = None
    for _ in range(60):
        opt.zero_grad()
        loss = (ball.dist0(p) - target) ** 2
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
    assert loss.item() < 0.1 * first
    assert ball.c.item() > 0 and ball.c.item() != pytest.approx(1.0)


def test_manifold_delegates_to_the_functional_ops():
    """The shell adds no maths: its results are the functional ops' results with its curvature."""
    ball = PoincareBall(c=C)
    _, x, y, _, u, _ = _inputs()
    x32, y32, u32 = x.float(), y.float(), u.float()
    assert torch.equal(ball.mobius_add(x32, y32), poincare.mobius_add(x32, y32, c=ball.c))
    assert torch.equal(ball.dist(x32, y32), poincare.dist(x32, y32, c=ball.c))
    assert torch.equal(ball.expmap(x32, u32), poincare.expmap(x32, u32, c=ball.c))
    assert torch.equal(ball.logmap0(x32), poincare.logmap0(x32, c=ball.c))
    for out in (ball.mobius_add(x32, y32), ball.dist(x32, y32), ball.egrad2rgrad(x32, u32)):
        assert out.dtype == torch.float32


def _geoopt_ball64(c: float) -> geoopt.PoincareBall:
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        return geoopt.PoincareBall(c=c)
    finally:
        torch.set_default_dtype(old)


@settings(max_examples=25)
@given(st.integers(0, 2**31 - 1), st.floats(0.1, 5.0), st.floats(0.05, 0.95), st.integers(1, 6))
def test_random_inputs_match_geoopt(seed, c, max_scaled_norm, d):
    """Across curvatures, dimensions and radii (up to sqrt(c)|x| = 0.95, where geoopt's float64 is accurate),
    the main operations agree with geoopt's."""
    ours, ref = PoincareBall(c=c), _geoopt_ball64(c)
    gen = torch.Generator().manual_seed(seed)

    def pts():
        v = torch.randn(4, d, generator=gen, dtype=torch.float64)
        r = torch.rand(4, 1, generator=gen, dtype=torch.float64) * max_scaled_norm
        return v / v.norm(dim=-1, keepdim=True) * r / math.sqrt(c)

    x, y, z = pts(), pts(), pts()
    # Tangent vectors of Riemannian norm about 1, so expmap stays well inside geoopt's float64 boundary
    # (radius 12.2/sqrt(c)), where the two libraries compute the same point.
    u = torch.randn(4, d, generator=gen, dtype=torch.float64) / ours.lambda_x(x, keepdim=True)
    m = torch.randn(3, d, generator=gen, dtype=torch.float64)
    calls = {
        "mobius_add": (x, y),
        "expmap": (x, u),
        "logmap": (x, y),
        "dist": (x, y),
        "transp": (x, y, u),
        "gyration": (x, y, z),
        "mobius_scalar_mul": (torch.tensor(1.7, dtype=torch.float64), x),
        "mobius_matvec": (m, x),
        "egrad2rgrad": (x, u),
        "dist2plane": (x, y, u),
    }
    for name, args in calls.items():
        got, want = getattr(ours, name)(*args), getattr(ref, name)(*args)
        if name == "mobius_matvec":
            # M x leaves the chosen radius: rows past geoopt's float64 boundary (sqrt(c)|y| = 1 - 1e-5, its projx
            # eps) are geoopt's clamp, not the formula (seed 2383, c = 1, d = 2: geoopt 2.5e-6 off a 50-digit
            # value that ours matches to 1e-16), so only the rows inside it are compared
            inside = math.sqrt(c) * got.norm(dim=-1) <= 1 - 1e-5
            got, want = got[inside], want[inside]
        torch.testing.assert_close(got, want, rtol=1e-8, atol=1e-10, msg=lambda msg: f"{name}: {msg}")


def test_geoopt_scaled_wraps_the_ball_like_geoopts(balls):
    """geoopt.Scaled reads the ScalingInfo registered on dist0/expmap0/logmap0/...: the same rules as geoopt's."""
    ours, ref = (geoopt.Scaled(b, scale=2.0) for b in balls)
    _, x, y, _, u, _ = _inputs()
    for name, args in {"dist": (x, y), "dist0": (x,), "expmap0": (u,), "logmap0": (x,), "expmap": (x, u)}.items():
        torch.testing.assert_close(getattr(ours, name)(*args), getattr(ref, name)(*args), rtol=1e-9, atol=1e-12)

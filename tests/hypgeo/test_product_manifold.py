"""geoopt's product manifolds over hypgeo balls (issue 33, item 7).

``geoopt.StereographicProductManifold`` (and the ``geoopt.ProductManifold`` it extends) cut a point of the product
into one slice per factor and call the factor's method on it with geoopt's keywords (``dim=-1``, ``keepdim``,
``project``, ``signed``, ``scaled``, ``explain``, ``atol``/``rtol``, ``dtype``/``device``/``seed``) and geoopt's
shapes: the slices keep the caller's batch axes (none, one or two here, and an unbatched operand beside a batched
one), ``mobius_scalar_mul``/``geodesic``/``geodesic_unit`` pass the multiplier whole, ``mobius_matvec`` passes the
diagonal block ``m[..., s, s]`` of a matrix that may itself be batched ``(..., D, D)``, ``wrapped_normal`` a
slice of the mean and of a per-coordinate ``std``. Every method that forwards to a factor, read from geoopt's
installed source (:func:`test_every_forwarding_method_has_a_case`), gives over ``hypgeo.PoincareBall`` factors
what the same product gives over ``geoopt.PoincareBall`` factors: same curvatures, float64, several layouts of
factor sizes; a Riemannian Adam run over the product moves the same way.
"""

from __future__ import annotations

import ast
import inspect
import textwrap

import geoopt
import pytest
import torch
from geoopt.manifolds import product as geoopt_product

import hypgeo

F64 = torch.float64
#: factor sizes of the products tested, with the curvatures of their balls (exact in binary)
LAYOUTS = {"one": ((3,), (0.5,)), "two": ((3, 2), (0.5, 2.0)), "three": ((1, 4, 2), (0.25, 1.5, 3.0))}
#: batch shapes of the points: none, one axis, two axes
BATCHES = [(), (4,), (2, 3)]
#: float64 agreement: both libraries are accurate to rounding at the radii used (at most about 3)
TOL = dict(rtol=1e-9, atol=1e-12)


def products(layout: str) -> tuple[geoopt.StereographicProductManifold, geoopt.StereographicProductManifold]:
    """The same product over geoopt's balls and over hypgeo's, every curvature a float64 value."""
    dims, cs = LAYOUTS[layout]
    theirs = geoopt.StereographicProductManifold(
        *[(geoopt.PoincareBall(c=torch.tensor(c, dtype=F64)), d) for c, d in zip(cs, dims)]
    )
    ours = geoopt.StereographicProductManifold(*[(hypgeo.PoincareBall(c), d) for c, d in zip(cs, dims)]).double()
    return theirs, ours


def _point(prod, batch, gen, scale=0.4):
    """Points of ``prod`` with factor radii up to about 3: the origin's exponential map of a random vector."""
    return prod.expmap0(torch.randn(*batch, prod.n_elements, generator=gen, dtype=F64) * scale)


def _data(prod, batch: tuple, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    n = prod.n_elements
    x, y, z = (_point(prod, batch, g) for _ in range(3))
    return dict(
        x=x, y=y, z=z, w=prod.logmap(x, y),
        u=torch.randn(*batch, n, generator=g, dtype=F64), v=torch.randn(*batch, n, generator=g, dtype=F64),
        u1=torch.randn(n, generator=g, dtype=F64),  # an unbatched operand beside batched points
        m=torch.randn(n, n, generator=g, dtype=F64), mb=torch.randn(*batch, n, n, generator=g, dtype=F64),
        t=torch.tensor(0.3, dtype=F64), tb=torch.rand(*batch, 1, generator=g, dtype=F64) * 2 - 0.5,
        far=torch.randn(*batch, n, generator=g, dtype=F64) * 10,
    )


def _seeded(fn):
    def call(P, d):
        torch.manual_seed(11)
        return fn(P, d)

    return call


# Each case: product method (its name in geoopt's source) -> calls of it, every call P, data -> result.
CASES = {
    "__init__": [lambda P, d: (P.name, P.n_elements, P.reversible, P.dtype)],
    "_check_point_on_manifold": [
        lambda P, d: P.check_point_on_manifold(d["x"]),
        lambda P, d: P.check_point_on_manifold(d["far"], atol=1e-7, rtol=1e-7),
    ],
    "_check_vector_on_tangent": [lambda P, d: P.check_vector_on_tangent(d["x"], d["u"])],
    "inner": [
        lambda P, d: P.inner(d["x"], d["u"], d["v"]),
        lambda P, d: P.inner(d["x"], d["u"], keepdim=True),
        lambda P, d: P.inner(d["x"], d["u1"]),
    ],
    "component_inner": [lambda P, d: P.component_inner(d["x"], d["u"], d["v"]),
                        lambda P, d: P.component_inner(d["x"], d["u"])],
    "projx": [lambda P, d: P.projx(d["x"])],  # outside points differ by design: hypgeo's boundary is dtype-aware
    "proju": [lambda P, d: P.proju(d["x"], d["u"]), lambda P, d: P.proju(d["x"], d["u1"])],
    # steps that stay short of geoopt's boundary (1 - 1e-5), which is not hypgeo's: along log_x(y), and a short u1
    "expmap": [lambda P, d: P.expmap(d["x"], 0.7 * d["w"]), lambda P, d: P.expmap(d["x"], 0.02 * d["u1"])],
    "retr": [lambda P, d: P.retr(d["x"], 0.01 * d["u"])],
    "logmap": [lambda P, d: P.logmap(d["x"], d["y"])],
    "transp": [lambda P, d: P.transp(d["x"], d["y"], d["v"])],
    "transp_follow_retr": [lambda P, d: P.transp_follow_retr(d["x"], 0.01 * d["u"], d["v"])],
    "transp_follow_expmap": [lambda P, d: P.transp_follow_expmap(d["x"], 0.7 * d["w"], d["v"])],
    "expmap_transp": [lambda P, d: P.expmap_transp(d["x"], 0.7 * d["w"], d["v"])],
    "retr_transp": [lambda P, d: P.retr_transp(d["x"], 0.01 * d["u"], d["v"])],
    "dist2": [lambda P, d: P.dist2(d["x"], d["y"]), lambda P, d: P.dist(d["x"], d["y"], keepdim=True)],
    "egrad2rgrad": [lambda P, d: P.egrad2rgrad(d["x"], d["u"])],
    "random_combined": [_seeded(lambda P, d: P.random(*d["x"].shape)),
                        _seeded(lambda P, d: P.random_combined(*d["x"].shape, dtype=F64))],
    "origin": [lambda P, d: P.origin(*d["x"].shape, dtype=F64)],
    "dist2plane": [
        lambda P, d: P.dist2plane(d["x"], d["y"], d["u"]),
        lambda P, d: P.dist2plane(d["x"], d["y"], d["u"], signed=True, scaled=True, keepdim=True),
    ],
    "_mobius_2_manifold_args": [
        lambda P, d: P.mobius_add(d["x"], d["y"]),
        lambda P, d: P.mobius_coadd(d["x"], d["y"], project=False),
        lambda P, d: P.mobius_sub(d["x"], d["y"]),
        lambda P, d: P.mobius_cosub(d["x"], d["y"]),
    ],
    "mobius_scalar_mul": [lambda P, d: P.mobius_scalar_mul(d["t"], d["x"]),
                          lambda P, d: P.mobius_scalar_mul(d["tb"], d["x"])],
    "mobius_pointwise_mul": [lambda P, d: P.mobius_pointwise_mul(d["u"], d["x"]),
                             lambda P, d: P.mobius_pointwise_mul(d["u1"], d["x"])],
    "mobius_matvec": [
        lambda P, d: P.mobius_matvec(d["m"], d["x"]),  # one matrix for every point
        lambda P, d: P.mobius_matvec(d["mb"], d["x"]),  # one matrix per point
        lambda P, d: P.mobius_matvec(d["mb"], d["x"][(0,) * (d["x"].dim() - 1)]),  # one point, batched matrices
    ],
    "wrapped_normal": [_seeded(lambda P, d: P.wrapped_normal(
        *d["x"].shape, mean=d["y"][(0,) * (d["y"].dim() - 1)], std=0.2 + d["u1"].abs()))],
    "geodesic": [lambda P, d: P.geodesic(d["t"], d["x"], d["y"]), lambda P, d: P.geodesic(d["tb"], d["x"], d["y"])],
    "geodesic_unit": [lambda P, d: P.geodesic_unit(d["t"], d["x"], d["u"]),
                      lambda P, d: P.geodesic_unit(d["tb"], d["x"], d["u"])],
    "dist0": [lambda P, d: P.dist0(d["x"]), lambda P, d: P.dist0(d["x"], keepdim=True)],
    "expmap0": [lambda P, d: P.expmap0(d["u"])],
    "logmap0": [lambda P, d: P.logmap0(d["x"])],
    "transp0": [lambda P, d: P.transp0(d["y"], d["u"])],
    "transp0back": [lambda P, d: P.transp0back(d["y"], d["u"])],
    "gyration": [lambda P, d: P.gyration(d["x"], d["y"], d["z"])],
    "antipode": [lambda P, d: P.antipode(d["x"])],
    "mobius_fn_apply": [lambda P, d: P.mobius_fn_apply(torch.mul, d["x"], 0.7),
                        lambda P, d: P.mobius_fn_apply(torch.clamp, d["x"], min=-0.2, max=0.3)],
    "mobius_fn_apply_chain": [lambda P, d: P.mobius_fn_apply_chain(d["x"], torch.tanh, lambda v: 2 * v)],
}


def _forwarding_methods() -> set[str]:
    """The methods of geoopt's two product classes that call a method of a factor (``manifold.<name>(...)`` or
    ``getattr(manifold, kind)(...)``), read from the installed source."""
    found = set()
    for cls in (geoopt_product.ProductManifold, geoopt_product.StereographicProductManifold):
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
        for fn in tree.body[0].body:
            if not isinstance(fn, ast.FunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.Call):
                    f = node.func
                    if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "manifold":
                        found.add(fn.name)
                    if isinstance(f, ast.Call) and isinstance(f.func, ast.Name) and f.func.id == "getattr":
                        found.add(fn.name)
    return found


def test_every_forwarding_method_has_a_case():
    """The table above is complete: a geoopt release that forwards another method fails here until it is tested."""
    forwarding = _forwarding_methods()
    assert {"mobius_matvec", "dist2plane", "inner", "random_combined", "__init__"} <= forwarding  # the reader works
    assert forwarding <= set(CASES), sorted(forwarding - set(CASES))


def _close(ours, theirs, where: str) -> None:
    if isinstance(theirs, tuple):
        assert isinstance(ours, tuple) and len(ours) == len(theirs), where
        for a, b in zip(ours, theirs):
            _close(a, b, where)
    elif isinstance(theirs, torch.Tensor):
        assert ours.shape == theirs.shape and ours.dtype == theirs.dtype, f"{where}: {ours.shape} vs {theirs.shape}"
        torch.testing.assert_close(ours, theirs, **TOL, msg=lambda m: f"{where}: {m}")
    else:
        assert ours == theirs, where


@pytest.mark.parametrize("layout", list(LAYOUTS))
@pytest.mark.parametrize("method", list(CASES))
def test_product_over_hypgeo_balls_matches_geoopts(method, layout):
    theirs, ours = products(layout)
    for batch in BATCHES:
        for i, call in enumerate(CASES[method]):
            data = _data(theirs, batch)
            expected = call(theirs, data)
            got = call(ours, data)
            _close(got, expected, f"{method} call {i}, layout {layout}, batch {batch}")
            if isinstance(got, geoopt.ManifoldTensor):
                assert got.manifold is ours


def test_outside_points_are_reported_and_projected_by_every_factor():
    """Points beyond a factor's ball: both products say so, and ``projx`` maps each factor's slice onto that
    factor's own boundary (hypgeo's is dtype-aware: radially onto ``1 - eps``, not geoopt's ``1 - 1e-5``)."""
    theirs, ours = products("three")
    far = torch.randn(5, ours.n_elements, dtype=F64, generator=torch.Generator().manual_seed(1)) * 10
    assert ours.check_point_on_manifold(far) is False and theirs.check_point_on_manifold(far) is False
    inside = ours.projx(far)
    assert ours.check_point_on_manifold(inside)
    for i, ball in enumerate(ours.manifolds):
        part = ours.take_submanifold_value
        torch.testing.assert_close(part(inside, i), ball.projx(part(far, i)), rtol=0, atol=0)


def test_batched_matvec_of_one_ball_is_geoopts_with_a_curvature_per_row():
    """The factor call itself: one matrix per vector (``m: (B, E, D)``, ``x: (B, D)``), the ball's curvature a
    scalar or one per row ``(B, 1)``; a batched ``m`` with the vectors on another axis is refused, as geoopt does."""
    g = torch.Generator().manual_seed(2)
    m = torch.randn(6, 2, 3, generator=g, dtype=F64)
    x = torch.randn(6, 3, generator=g, dtype=F64) * 0.3
    for c in (torch.tensor(0.7, dtype=F64), 0.1 + torch.rand(6, 1, generator=g, dtype=F64)):
        theirs, ours = geoopt.PoincareBall(c=c.clone()), hypgeo.PoincareBall(c)  # geoopt's overwrites its c
        torch.testing.assert_close(ours.mobius_matvec(m, x), theirs.mobius_matvec(m, x), **TOL)
    with pytest.raises(ValueError, match="dim=0"):
        hypgeo.PoincareBall(0.7).mobius_matvec(m, x.T, dim=0)


def test_riemannian_adam_over_a_product_of_hypgeo_balls():
    """``RiemannianAdam`` (``egrad2rgrad``, ``component_inner``, ``retr_transp``, ``projx`` through
    ``stabilize``) over a ``ManifoldParameter`` of the product: the same steps as over geoopt's balls, points
    stay in every factor, and the distance to the target falls."""
    runs = []
    for prod in products("three"):
        g = torch.Generator().manual_seed(5)
        start, target = (_point(prod, (4,), g) for _ in range(2))
        x = geoopt.ManifoldParameter(start.clone(), manifold=prod)
        opt = geoopt.optim.RiemannianAdam([x], lr=0.1, stabilize=1)
        before = prod.dist(x, target).sum().item()
        for _ in range(50):
            opt.zero_grad()
            prod.dist2(x, target).sum().backward()
            opt.step()
        assert prod.check_point_on_manifold(x)
        assert prod.dist(x, target).sum().item() < 0.5 * before
        runs.append(x.detach().clone())
    torch.testing.assert_close(runs[1], runs[0], rtol=1e-8, atol=1e-10)

"""One gradient at the boundary (issue 33, item 5): a step whose result saturates (lies on the boundary of the
dtype) has the same gradient in eager code, under ``torch.func`` and under ``torch.compile(fullgraph=True)``, to
the rounding of the result dtype, and its ``create_graph=True`` gradient is the same function, so second
derivatives are the derivatives of that gradient.

The rule (``hypgeo.poincare.expmap``'s docstring): a row whose result lies on the boundary of the dtype has the
gradient of ``poincare._expmap_traced``, the float64 form traced and transformed programs evaluate, in which a row
whose float64 endpoint reaches the boundary is its radial projection onto it (the upstream component along the
result contributes nothing). For the float32 reproducer ``expmap([[0.9999999]], [[-0.01]])`` the backward of the
one-shot formula is 2.4e6 and that of the unprojected float64 formula -0.0156; the rule's is 0 (the result is a
constant).
The other ops whose finishing rule caps a result at the boundary (``expmap0``, ``mobius_add``, ``project``)
differentiate their capped formula in every form, which agrees already. Rows that do not saturate keep their
values and gradients bit for bit (compared with the engine evaluation ``hypgeo._rowwise.shifted_rowwise`` of
expmap's formula, which computes them).
"""

import math
import os

import pytest
import torch

import hypgeo.poincare as P
from hypgeo._limits import max_radius
from hypgeo._numerics import Float64Curvature
from hypgeo._rowwise import shifted_rowwise, shifted_rowwise_reference

BACKEND = os.environ.get("HYPGEO_COMPILE_BACKEND", "aot_eager")
F32, F64 = torch.float32, torch.float64

#: saturating steps of expmap, ``(x, v, c)``: from the boundary back through the origin (1-D, tilted, generic), a
#: long step from inside, a step along the boundary, a step outward
EXPMAP_CASES = {
    "inward, 1-D": ([[0.9999999]], [[-0.01]], 1.0),
    "inward, tilted": ([[0.9999999, 0.0]], [[-0.01, 0.001]], 1.0),
    "inward, generic": ([[0.6, 0.79999]], [[-3e-3, -4e-3]], 1.0),
    "long, from inside": ([[0.3, 0.2, 0.1]], [[40.0, 10.0, -5.0]], 2.0),
    "along the boundary": ([[0.0, 0.999999]], [[0.002, 0.5]], 1.0),
    "outward": ([[0.5, -0.5, 0.2]], [[30.0, -30.0, 1.0]], 0.5),
}
#: the saturating inputs of the other capped ops, ``name: (op, c, inputs(R))``: ``R`` is the dtype's boundary
#: radius (:func:`hypgeo._limits.max_radius` at c = 1); two points at radius 0.6 R add up beyond it
OTHER_CASES = {
    "mobius_add, aligned": (P.mobius_add, 1.0, lambda r: ([[_norm_at(0.6 * r), 0.0]], [[_norm_at(0.6 * r), 0.0]])),
    "mobius_add, at an angle": (
        P.mobius_add,
        1.0,
        lambda r: ([[0.6 * _norm_at(0.6 * r), 0.8 * _norm_at(0.6 * r), 0.0]], [[_norm_at(0.6 * r), 0.0, 0.0]]),
    ),
    "expmap0, long": (P.expmap0, 0.7, lambda r: ([[30.0, -20.0, 5.0]],)),
    "project, outside": (P.project, 2.0, lambda r: ([[3.0, -2.0, 0.5]],)),
}


def _norm_at(radius):
    """The Euclidean norm of a point at hyperbolic distance ``radius`` from the origin (c = 1)."""
    return math.tanh(radius / 2.0)


#: tolerance relative to the largest component of each gradient: the rounding of the result dtype (the
#: saturated rows' gradients are evaluated in float64 and rounded to the dtype; the other ops' in their dtype)
RTOL = {F32: 1e-5, F64: 1e-9}

def _params(dtypes):
    return [pytest.param(name, dt, id=f"{name}-{str(dt)[6:]}") for name in EXPMAP_CASES for dt in dtypes]


def _case(name, dtype):
    x, v, c = EXPMAP_CASES[name]
    return torch.tensor(x, dtype=dtype), torch.tensor(v, dtype=dtype), c


def _upstream(shape, dtype, seed=1):
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def _eager(fn, inputs, g, create_graph=False):
    leaves = [t.clone().requires_grad_() for t in inputs]
    return torch.autograd.grad((fn(*leaves) * g).sum(), leaves, create_graph=create_graph)


def _func(fn, inputs, g):
    return torch.func.grad(lambda *a: (fn(*a) * g).sum(), argnums=tuple(range(len(inputs))))(*inputs)


def _compiled(fn, inputs, g):
    torch._dynamo.reset()
    compiled = torch.compile(lambda *a: (fn(*a) * g).sum(), fullgraph=True, backend=BACKEND)
    leaves = [t.clone().requires_grad_() for t in inputs]
    return torch.autograd.grad(compiled(*leaves), leaves)


def _close(got, want, dtype):
    for p, q in zip(got, want):
        assert torch.isfinite(p).all() and torch.isfinite(q).all(), (p, q)
        scale = float(q.detach().abs().max())
        err = float((p.detach().double() - q.detach().double()).abs().max())
        assert err <= RTOL[dtype] * max(scale, 1e-30), (err, scale, p, q)


def _expmap_fn(c):
    return lambda a, b: P.expmap(a, b, c=c)


def _on_boundary(y, c, dtype):
    """Whether every row of ``y`` lies on the boundary of ``dtype`` (at most ``2 eps`` inside ``1 - eps``)."""
    eps = torch.finfo(dtype).eps
    return bool((c**0.5 * torch.linalg.vector_norm(y.double(), dim=-1) >= 1.0 - 3.0 * eps).all())


@pytest.mark.parametrize(("name", "dtype"), _params([F32, F64]))
def test_expmap_saturated_gradient_eager_equals_torch_func(name, dtype):
    x, v, c = _case(name, dtype)
    assert _on_boundary(P.expmap(x, v, c=c), c, dtype)  # the step saturates
    g = _upstream(x.shape, dtype)
    _close(_eager(_expmap_fn(c), (x, v), g), _func(_expmap_fn(c), (x, v), g), dtype)


@pytest.mark.parametrize(("name", "dtype"), _params([F32]))
def test_expmap_saturated_gradient_eager_equals_compiled(name, dtype):
    x, v, c = _case(name, dtype)
    g = _upstream(x.shape, dtype)
    _close(_eager(_expmap_fn(c), (x, v), g), _compiled(_expmap_fn(c), (x, v), g), dtype)


@pytest.mark.parametrize(("name", "dtype"), _params([F32, F64]))
def test_expmap_saturated_create_graph_gradient_equals_first_order(name, dtype):
    """The differentiable backward (``create_graph=True``) is the same function as the first-order one, so a
    Hessian-vector product differentiates the gradient the optimizer sees."""
    x, v, c = _case(name, dtype)
    g = _upstream(x.shape, dtype)
    _close(_eager(_expmap_fn(c), (x, v), g, create_graph=True), _eager(_expmap_fn(c), (x, v), g), dtype)


def test_issue_reproducer_gradient_of_a_constant_result():
    """The issue's reproducer: in one dimension the saturated result is the constant boundary point ``-(1 - eps)``
    for every ``x`` near it, so its gradient is 0 (to the rounding of the float64 evaluation) in every form (the
    one-shot formula's backward is 2.4e6 there, the unprojected float64 formula's -0.0156)."""
    x, v = torch.tensor([[0.9999999]]), torch.tensor([[-0.01]])
    g = torch.ones_like(x)
    fn = _expmap_fn(1.0)
    for gx in (_eager(fn, (x, v), g)[0], _func(fn, (x, v), g)[0], _compiled(fn, (x, v), g)[0]):
        assert abs(float(gx)) <= 1e-6, float(gx)


def _mixed_batch(dtype):
    """Saturating rows (0, 2) beside ordinary ones (1, 3), width 2."""
    x = torch.tensor([[0.9999999, 0.0], [0.1, 0.2], [0.6, 0.79999], [-0.3, 0.1]], dtype=dtype)
    v = torch.tensor([[-0.01, 0.001], [0.3, -0.1], [-3e-3, -4e-3], [0.2, 0.2]], dtype=dtype)
    return x, v


def _engine(x, v, c=1.0):
    """expmap's formula as the engine evaluates it (the fast Function, its finishing rule and backward)."""
    return shifted_rowwise(P._EXPMAP, -1, x=x, v=v, c=c, dtype=torch.promote_types(x.dtype, v.dtype))


def _unprojected(x, v):
    """expmap's traced form without the saturated rows' projection: the float64 formula, rounded, moved inside."""
    z = shifted_rowwise_reference(P._EXPMAP, -1, x=x.to(F64), v=v.to(F64), c=1.0, dtype=F64)
    return P._inside(z.to(x.dtype), Float64Curvature.of(1.0), -1)


@pytest.mark.parametrize("dtype", [F32, F64], ids=["float32", "float64"])
def test_expmap_ordinary_rows_bit_identical(dtype):
    """Values and gradients of the rows that do not saturate are the engine's, bit for bit: in a batch of
    ordinary rows, and beside saturated rows (the upstream gradient of the saturated rows does not reach them);
    under torch.func they are those of the float64 formula without the projection."""
    g = _upstream((4, 2), dtype, seed=2)
    x, v = _mixed_batch(dtype)
    # a batch of ordinary rows only, and a bigger random one
    xr = P.expmap0(0.2 * torch.randn(64, 5, generator=torch.Generator().manual_seed(4), dtype=dtype))
    vr = 0.2 * torch.randn(64, 5, generator=torch.Generator().manual_seed(5), dtype=dtype)
    gr = _upstream((64, 5), dtype, seed=6)
    assert float(torch.linalg.vector_norm(P.expmap(xr, vr).double(), dim=-1).max()) < 0.999  # none saturates
    for xs, vs, gs in ((x[[1, 3]], v[[1, 3]], g[[1, 3]]), (xr, vr, gr)):
        assert torch.equal(P.expmap(xs, vs), _engine(xs, vs))
        for a, b in zip(_eager(P.expmap, (xs, vs), gs), _eager(_engine, (xs, vs), gs)):
            assert torch.equal(a, b)
    # a random batch in which most rows saturate: the others are the engine's rows
    xm = P.project(0.9 * torch.randn(64, 5, generator=torch.Generator().manual_seed(4), dtype=dtype))
    vm = torch.randn(64, 5, generator=torch.Generator().manual_seed(5), dtype=dtype)
    inner = ~torch.tensor([_on_boundary(y, 1.0, dtype) for y in _engine(xm, vm).unsqueeze(1)])
    assert 0 < int(inner.sum()) < 64
    for a, b in zip(_eager(P.expmap, (xm, vm), gr), _eager(_engine, (xm, vm), gr)):
        assert torch.equal(a[inner], b[inner])
    # traced and transformed programs: the float64 formula unprojected (the form without the rule)
    for xs, vs, gs in ((xr, vr, gr), (xm[inner], vm[inner], gr[inner])):
        assert torch.equal(torch.func.vmap(P.expmap)(xs, vs), torch.func.vmap(_unprojected)(xs, vs))
        for a, b in zip(_func(P.expmap, (xs, vs), gs), _func(_unprojected, (xs, vs), gs)):
            assert torch.equal(a, b)
    # beside saturated rows
    assert torch.equal(P.expmap(x, v), _engine(x, v))
    mixed = _eager(P.expmap, (x, v), g)
    alone = _eager(_engine, (x[[1, 3]], v[[1, 3]]), g[[1, 3]])
    for a, b in zip(mixed, alone):
        assert torch.equal(a[[1, 3]], b)


@pytest.mark.parametrize("dtype", [F32, F64], ids=["float32", "float64"])
def test_expmap_mixed_batch_broadcast_and_learnable_curvature(dtype):
    """Saturated rows beside ordinary ones, a start point broadcast against several steps, and a learnable
    curvature (its gradient included): eager equals torch.func."""
    x, v = _mixed_batch(dtype)
    g = _upstream(x.shape, dtype, seed=2)
    _close(_eager(P.expmap, (x, v), g), _func(P.expmap, (x, v), g), dtype)
    _close(_eager(P.expmap, (x[:1], v), g), _func(P.expmap, (x[:1], v), g), dtype)
    c = torch.tensor([[1.0], [1.5], [1.0], [0.5]], dtype=F64)
    fn = lambda a, b, k: P.expmap(a, b, c=k)  # noqa: E731
    _close(_eager(fn, (x, v, c), g), _func(fn, (x, v, c), g), dtype)


@pytest.mark.parametrize("name", ["long, from inside", "along the boundary", "outward"])
def test_expmap_saturated_second_derivatives(name):
    """gradgradcheck in float64 on saturating steps (curvature included), and a Hessian-vector product of a
    gradient penalty against finite differences of the first-order gradient."""
    x, v, c = _case(name, F64)
    c = torch.tensor(c, dtype=F64, requires_grad=True)
    x, v = x.requires_grad_(), v.requires_grad_()
    fn = lambda a, b, k: P.expmap(a, b, c=k)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (x, v, c), eps=1e-7, atol=1e-6, rtol=1e-5)
    assert torch.autograd.gradgradcheck(fn, (x, v, c), eps=1e-7, atol=1e-5, rtol=1e-4)
    w = _upstream(x.shape, F64, seed=3)
    grads = torch.autograd.grad((fn(x, v, c) * w).sum(), (x, v), create_graph=True)
    hvp = torch.autograd.grad(sum(gr.square().sum() for gr in grads), (x, v))
    dirs = [_upstream(t.shape, F64, seed=7 + i) for i, t in enumerate((x, v))]
    h = 1e-7

    def penalty_at(s):
        moved = [(t + s * d).detach().requires_grad_() for t, d in zip((x, v), dirs)]
        gs = torch.autograd.grad((fn(*moved, c) * w).sum(), moved)
        return sum(gr.square().sum() for gr in gs)

    fd = (penalty_at(h) - penalty_at(-h)) / (2 * h)
    torch.testing.assert_close(sum((a * d).sum() for a, d in zip(hvp, dirs)), fd, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("dtype", [F32, F64], ids=["float32", "float64"])
@pytest.mark.parametrize("name", sorted(OTHER_CASES))
def test_other_capped_ops_one_gradient(name, dtype):
    """expmap0, mobius_add and project differentiate their capped formula in every form (the radial projection's
    derivative in exact arithmetic, well conditioned there): eager, torch.func, compiled and the create_graph
    backward agree."""
    op, c, raw = OTHER_CASES[name]
    fn = lambda *a: op(*a, c=c)  # noqa: E731
    inputs = tuple(torch.tensor(t, dtype=F64).to(dtype) for t in raw(max_radius(1.0, dtype)))
    assert _on_boundary(fn(*inputs), c, dtype)
    g = _upstream(inputs[0].shape, dtype)
    eager = _eager(fn, inputs, g)
    _close(eager, _func(fn, inputs, g), dtype)
    _close(eager, _eager(fn, inputs, g, create_graph=True), dtype)
    if dtype == F32:
        _close(eager, _compiled(fn, inputs, g), dtype)

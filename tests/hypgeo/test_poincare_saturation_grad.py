"""One gradient at the boundary (issue 33, item 5): a step of ``expmap`` that saturates (its exact endpoint lies on
or beyond the boundary of the dtype) has the same gradient in eager code, under ``torch.func`` and under
``torch.compile``, to the rounding of the result dtype.

The rule (docs/numerics.md, "The gradient of a saturated result"): a saturated row is the radial projection of the
exact endpoint onto the boundary, and its gradient is that projection's: the component of the upstream gradient
along the result contributes nothing, the rest passes through the derivative of the float64 formula. Eager rows
that ``expmap`` recomputes (ill-conditioned steps, :func:`hypgeo.poincare._expmap_fixup`) take the gradient of
that float64 evaluation, which traced and transformed programs run for the whole op. Before, the float32 reproducer
``expmap([[0.9999999]], [[-0.01]])`` had the eager gradient 2.4e6 and -0.0156 under torch.func and torch.compile
(exact: 0, the result is the constant ``-(1 - eps)``).
"""

import os

import pytest
import torch

import hypgeo.poincare as P

BACKEND = os.environ.get("HYPGEO_COMPILE_BACKEND", "aot_eager")

#: saturating steps, ``(x, v, c)``: from the boundary back through the origin (1-D and with a tilt), from near the
#: boundary across it, a long step from inside, a step along the boundary
CASES = {
    "inward, 1-D": ([[0.9999999]], [[-0.01]], 1.0),
    "inward, tilted": ([[0.9999999, 0.0]], [[-0.01, 0.001]], 1.0),
    "inward, generic": ([[0.6, 0.79999]], [[-3e-3, -4e-3]], 1.0),
    "long, from inside": ([[0.3, 0.2, 0.1]], [[40.0, 10.0, -5.0]], 2.0),
    "along the boundary": ([[0.0, 0.999999]], [[0.002, 0.5]], 1.0),
    "outward": ([[0.5, -0.5, 0.2]], [[30.0, -30.0, 1.0]], 0.5),
}
#: tolerance relative to the largest gradient component of each input: the rounding of the result dtype times the
#: conditioning of the step (eager rows that are neither recomputed nor saturated keep the fast formula's gradient,
#: measured within 1.2e-6 of the float64 form's on these cases in float32, 1.3e-10 in float64)
RTOL = {torch.float32: 1e-5, torch.float64: 1e-9}


def _loss(x, v, c, g):
    return (P.expmap(x, v, c=c) * g).sum()


def _eager(x, v, c, g):
    x, v = x.clone().requires_grad_(), v.clone().requires_grad_()
    _loss(x, v, c, g).backward()
    return x.grad, v.grad


def _close(a, b, dtype):
    for p, q in zip(a, b):
        assert torch.isfinite(p).all() and torch.isfinite(q).all()
        scale = float(q.abs().max())
        err = float((p.double() - q.double()).abs().max())
        assert err <= RTOL[dtype] * max(scale, 1e-30), (err, scale, p, q)


def _case(name, dtype):
    x, v, c = CASES[name]
    return torch.tensor(x, dtype=dtype), torch.tensor(v, dtype=dtype), c


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_saturating_step_eager_gradient_equals_torch_func(name, dtype):
    x, v, c = _case(name, dtype)
    out = P.expmap(x, v, c=c)
    assert float(P.project(out, c=c).double().norm()) == float(out.double().norm())  # on the boundary (inside it)
    g = torch.randn(x.shape, generator=torch.Generator().manual_seed(1), dtype=dtype)
    want = torch.func.grad(lambda a, b: _loss(a, b, c, g), argnums=(0, 1))(x, v)
    _close(_eager(x, v, c, g), want, dtype)


@pytest.mark.parametrize("dtype", [torch.float32], ids=["float32"])
def test_one_dimensional_saturated_step_has_gradient_zero(dtype):
    """The issue's reproducer: the result is the constant boundary point, so eager and torch.func give exactly 0.
    (In float64 the one-shot formula that gives the gradient floors the step's own gap at ``eps/2``, so it does not
    reach float64's boundary for this step and its gradient is that formula's rounding, 0.05; eager and torch.func
    agree on it, the test above.)"""
    x, v, c = _case("inward, 1-D", dtype)
    g = torch.ones_like(x)
    assert _eager(x, v, c, g)[0].tolist() == [[0.0]]
    assert torch.func.grad(lambda a: _loss(a, v, c, g))(x).tolist() == [[0.0]]


def test_saturating_rows_in_a_batch_broadcast_and_tensor_curvature():
    """Saturated rows beside ordinary ones: the ordinary rows keep the fast gradient (bit for bit, as computed
    without the saturated rows); with broadcasting inputs or a learnable curvature the whole op takes the float64
    form's gradient, equal to torch.func's."""
    x = torch.tensor([[0.9999999, 0.0], [0.1, 0.2], [0.6, 0.79999], [-0.3, 0.1]])
    v = torch.tensor([[-0.01, 0.001], [0.3, -0.1], [-3e-3, -4e-3], [0.2, 0.2]])
    g = torch.randn(x.shape, generator=torch.Generator().manual_seed(2))
    gx, gv = _eager(x, v, 1.0, g)
    ox, ov = _eager(x[[1, 3]], v[[1, 3]], 1.0, g[[1, 3]])
    assert torch.equal(gx[[1, 3]], ox) and torch.equal(gv[[1, 3]], ov)
    _close((gx, gv), torch.func.grad(lambda a, b: _loss(a, b, 1.0, g), argnums=(0, 1))(x, v), torch.float32)
    # broadcasting: one start point, several steps
    x1 = x[:1]
    gb = _eager(x1, v, 1.0, g)
    _close(gb, torch.func.grad(lambda a, b: _loss(a, b, 1.0, g), argnums=(0, 1))(x1, v), torch.float32)
    # a learnable curvature
    c = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    xe, ve = x.clone().requires_grad_(), v.clone().requires_grad_()
    _loss(xe, ve, c, g).backward()
    want = torch.func.grad(lambda a, b, k: _loss(a, b, k, g), argnums=(0, 1, 2))(x, v, c.detach())
    _close((xe.grad, ve.grad), want[:2], torch.float32)
    assert torch.isfinite(c.grad) and float((c.grad - want[2]).abs()) <= 1e-5 * max(1.0, float(want[2].abs()))


@pytest.mark.parametrize("dtype", [torch.float32], ids=["float32"])
def test_saturating_steps_compiled_gradient_equals_eager(dtype):
    """Compiled (fullgraph, one compilation per width): the saturating cases of width 2 batched, and the 1-D one."""
    for names in (["inward, tilted", "inward, generic", "along the boundary"], ["inward, 1-D"]):
        xs, vs, _ = zip(*(_case(n, dtype) for n in names))
        x, v = torch.cat(xs), torch.cat(vs)
        g = torch.randn(x.shape, generator=torch.Generator().manual_seed(3), dtype=dtype)
        torch._dynamo.reset()
        compiled = torch.compile(lambda a, b: _loss(a, b, 1.0, g), fullgraph=True, backend=BACKEND)
        xc, vc = x.clone().requires_grad_(), v.clone().requires_grad_()
        compiled(xc, vc).backward()
        _close(_eager(x, v, 1.0, g), (xc.grad, vc.grad), dtype)

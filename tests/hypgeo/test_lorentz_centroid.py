"""hypgeo.lorentz.centroid, the Lorentz centroid of Law et al. (ICML 2019), as properties.

Measured and asserted: float32 clusters of 1 to 6 points at radii up to 15 (spreads 1e-4 to 10, random positive
weights) within one float32 epsilon (relative, of the returned space part) of a 50-digit mpmath evaluation of
``s / sqrt(-c <s, s>_L)`` on the same inputs, plus an absolute floor ``16 eps64 sum_i w_i |x_i,s| / sum_i w_i``
(the float64 rounding of the weighted sum of the space parts, which cancels when the points surround the
origin); in float64 the textbook ``s0^2 - |s_s|^2`` puts the centroid of two points 1e-3 apart at radius 15 more
than 1e-4 (relative) off. The
centroid lies on the hyperboloid to the rounding of its time coordinate in every float dtype, is the point itself
for ``N = 1``, is invariant under permutations of the points, is the midpoint of two points symmetric about it,
has finite first and second derivatives (at symmetric configurations and zero weights too), compiles as one graph
and runs on meta tensors; bad shapes raise a ``ValueError`` naming them.
"""

import math

import mpmath
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hypgeo import lorentz

EPS32 = torch.finfo(torch.float32).eps
EPS64 = torch.finfo(torch.float64).eps


def ref_centroid(x: torch.Tensor, w: torch.Tensor, c: float) -> list:
    """50-digit ``s_s / sqrt(-c <s, s>_L)`` of the points whose space parts are the rows of ``x[:, 1:]``."""
    with mpmath.workdps(50):
        c = mpmath.mpf(c)
        rows = [[mpmath.mpf(v) for v in row[1:]] for row in x.double().tolist()]
        ws = [mpmath.mpf(v) for v in w.double().tolist()]
        s_s = [sum(wi * row[j] for wi, row in zip(ws, rows)) for j in range(len(rows[0]))]
        s0 = sum(wi * mpmath.sqrt(1 / c + sum(v * v for v in row)) for wi, row in zip(ws, rows))
        q = c * (s0 * s0 - sum(v * v for v in s_s))
        return [v / mpmath.sqrt(q) for v in s_s]


@st.composite
def clusters(draw, max_radius: float):
    """``N`` points scattered by up to ``spread`` around a centre at radius ``r`` (float64), positive weights."""
    d = draw(st.integers(2, 5))
    n = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    r = draw(st.floats(0.0, max_radius))
    spread = 10 ** draw(st.floats(-4, 1))
    c = 10 ** draw(st.floats(-2, 2))
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(d, generator=g, dtype=torch.float64)
    centre = torch.cat([torch.zeros(1, dtype=torch.float64), u / u.norm() * math.sinh(r) / math.sqrt(c)])
    steps = torch.randn(n, d + 1, generator=g, dtype=torch.float64)
    steps[:, 0] = 0.0
    steps = steps / steps.norm(dim=-1, keepdim=True) * spread / math.sqrt(c)
    points = lorentz.expmap(centre.expand(n, -1), lorentz.transp0(centre, steps, c=c), c=c)
    w = torch.rand(n, generator=g, dtype=torch.float64) + 0.01
    return points, w, c, r + spread


def floor(x: torch.Tensor, w: torch.Tensor) -> float:
    """``16 eps64 sum_i w_i |x_i,s| / sum_i w_i``: the float64 rounding of the weighted sum of the space parts,
    over a lower bound of its normaliser (``-c <s, s>_L = sum_ij w_i w_j cosh(sqrt(c) d_ij) >= (sum_i w_i)^2``)."""
    return 16 * EPS64 * float((w.double() * x[:, 1:].double().norm(dim=-1)).sum() / w.double().sum())


@settings(max_examples=150, deadline=None)
@given(clusters(15.0))
def test_float32_centroid_within_one_epsilon_of_the_reference_to_radius_15(case):
    x, w, c, r = case
    x, w = x.float(), w.float()
    got = lorentz.centroid(x, w, c=c)
    assert got.dtype == torch.float32 and got.shape == x.shape[1:]
    want = ref_centroid(x, w, c)
    with mpmath.workdps(50):
        err = mpmath.sqrt(sum((mpmath.mpf(a) - b) ** 2 for a, b in zip(got[1:].double().tolist(), want)))
        size = mpmath.sqrt(sum(b * b for b in want))
    assert err <= EPS32 * size + floor(x, w)


def test_the_textbook_normalisation_loses_what_centroid_keeps():
    """At radius 15, two points 1e-3 apart along the radius: with ``s0^2 - |s_s|^2`` in float64 the centroid is
    more than 1e-4 (about 2000 float32 epsilons) off; ``centroid`` is within one float32 epsilon."""
    r, sep = 15.0, 1e-3
    x = torch.tensor([[0.0, math.sinh(r), 0.0], [0.0, math.sinh(r + sep), 0.0]]).float()
    w = torch.ones(2)
    want = ref_centroid(x, w, 1.0)
    p = lorentz.project(x.double())
    s = p.sum(0)
    textbook = s[1] / torch.sqrt((s[0] ** 2 - s[1] ** 2).clamp_min(1e-300))
    assert abs(textbook.item() - float(want[0])) > 1e-4 * float(want[0])
    got = lorentz.centroid(x, w)
    assert abs(got[1].item() - float(want[0])) <= EPS32 * float(want[0])


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32, torch.float64])
def test_on_the_hyperboloid_in_every_dtype(dtype):
    torch.manual_seed(0)
    x = lorentz.expmap0(torch.randn(8, 5, 4, dtype=torch.float64) * 2).to(dtype)
    w = torch.rand(8, 5).to(dtype)
    got = lorentz.centroid(x, w, c=0.7)
    assert got.dtype == dtype and got.shape == (8, 4)
    exact = torch.sqrt(1 / 0.7 + got[:, 1:].double().square().sum(-1))
    eps = torch.finfo(dtype).eps
    assert torch.all((got[:, 0].double() - exact).abs() <= (0.5 * eps + 4 * EPS64) * exact)


def test_one_point_is_its_own_centroid():
    torch.manual_seed(1)
    for dtype in (torch.float32, torch.float64):
        x = lorentz.expmap0(torch.randn(16, 1, 4, dtype=torch.float64) * 5).to(dtype)
        got = lorentz.centroid(x, torch.rand(16, 1, dtype=dtype) + 0.1, c=1.0)
        eps = torch.finfo(dtype).eps
        assert torch.all((got[:, 1:] - x[:, 0, 1:]).norm(dim=-1) <= 2 * eps * x[:, 0, 1:].norm(dim=-1))


def test_permutation_invariant():
    torch.manual_seed(2)
    x = lorentz.expmap0(torch.randn(3, 9, 5, dtype=torch.float64) * 3, c=2.0)
    w = torch.rand(3, 9, dtype=torch.float64)
    perm = torch.randperm(9)
    a = lorentz.centroid(x, w, c=2.0)
    b = lorentz.centroid(x[:, perm], w[:, perm], c=2.0)
    torch.testing.assert_close(a, b, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(lorentz.centroid(x, c=2.0), lorentz.centroid(x[:, perm], c=2.0), rtol=1e-13, atol=1e-13)


def test_midpoint_of_two_symmetric_points():
    """``exp_m(v)`` and ``exp_m(-v)`` have the centroid ``m`` (equal weights): the geodesic midpoint."""
    torch.manual_seed(3)
    for c in (0.3, 1.0, 5.0):
        m = lorentz.expmap0(torch.randn(32, 4, dtype=torch.float64) * 2 / math.sqrt(c), c=c)
        v = lorentz.transp0(m, torch.randn(32, 4, dtype=torch.float64) / math.sqrt(c), c=c)
        pair = torch.stack([lorentz.expmap(m, v, c=c), lorentz.expmap(m, -v, c=c)], dim=-2)
        got = lorentz.centroid(pair, c=c)
        assert lorentz.dist(got, m, c=c).max() <= 1e-12
        d = lorentz.dist(pair[:, 0], pair[:, 1], c=c)
        torch.testing.assert_close(lorentz.dist(got, pair[:, 0], c=c), d / 2, rtol=1e-12, atol=1e-12)


def test_weights_scale_invariant_and_uniform_by_default():
    torch.manual_seed(4)
    x = lorentz.expmap0(torch.randn(6, 4, dtype=torch.float64))
    w = torch.rand(6, dtype=torch.float64)
    torch.testing.assert_close(lorentz.centroid(x, 7.0 * w), lorentz.centroid(x, w), rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(lorentz.centroid(x), lorentz.centroid(x, torch.ones(6, dtype=torch.float64)),
                               rtol=0, atol=0)


def test_dims_keepdim_broadcast_and_promotion():
    torch.manual_seed(5)
    x = lorentz.expmap0(torch.randn(2, 3, 7, 4))
    assert lorentz.centroid(x).shape == (2, 3, 4)
    assert lorentz.centroid(x, keepdim=True).shape == (2, 3, 1, 4)
    w = torch.rand(7, dtype=torch.float64)  # broadcast over the leading dims
    out = lorentz.centroid(x, w)
    assert out.shape == (2, 3, 4) and out.dtype == torch.float64
    moved = x.transpose(-1, -2)  # (2, 3, 4, 7): coordinates along -2, points along -1
    torch.testing.assert_close(lorentz.centroid(moved, w, dim=-2, reducedim=-1), out, rtol=1e-6, atol=1e-6)


def test_gradients():
    torch.manual_seed(6)
    x = torch.randn(2, 4, 3, dtype=torch.float64, requires_grad=True)
    w = (torch.rand(2, 4, dtype=torch.float64) + 0.1).requires_grad_(True)
    c = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda a, b, k: lorentz.centroid(a, b, c=k), (x, w, c))
    torch.autograd.gradgradcheck(lambda a, b, k: lorentz.centroid(a, b, c=k), (x, w, c))
    # symmetric about the origin (the sum's space part is 0) and all-zero weights: finite gradients
    p = torch.tensor([[[0.0, 2.0, -1.0], [0.0, -2.0, 1.0]]], dtype=torch.float64, requires_grad=True)
    z = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    out = lorentz.centroid(p)
    assert torch.equal(out[..., 1:], torch.zeros(1, 2, dtype=torch.float64))
    (out.sum() + lorentz.centroid(p, z).sum()).backward()
    assert torch.isfinite(p.grad).all() and torch.isfinite(z.grad).all()


def test_bad_arguments_are_named():
    x = torch.ones(3, 5, 4)
    with pytest.raises(ValueError, match=r"weights of shape \(4,\)"):
        lorentz.centroid(x, torch.ones(4))
    with pytest.raises(ValueError, match="distinct dim=-1 and reducedim=-1"):
        lorentz.centroid(x, reducedim=-1)
    with pytest.raises(ValueError, match="c=-2.0"):
        lorentz.centroid(x, c=-2.0)
    with pytest.raises(ValueError, match="at least 2 coordinates"):
        lorentz.centroid(torch.ones(3, 1))


def test_compiles_as_one_graph_and_runs_on_meta_tensors():
    torch.manual_seed(7)
    x, w = torch.randn(4, 6, 5) * 10, torch.rand(4, 6)
    compiled = torch.compile(lambda a, b: lorentz.centroid(a, b, c=0.5), fullgraph=True)
    assert torch.equal(compiled(x, w), lorentz.centroid(x, w, c=0.5))
    out = lorentz.centroid(torch.empty(4, 6, 5, device="meta"), torch.empty(4, 6, device="meta"))
    assert out.device.type == "meta" and out.shape == (4, 5)


def test_derivatives_at_a_point_exactly_at_the_origin():
    """A point at the origin gets the derivatives of a point 1e-9 away (to 1e-6)."""
    y = lorentz.expmap0(torch.tensor([[0.0, 1.0, -2.0, 0.5], [0.0, 0.2, 0.3, 0.0]], dtype=torch.float64))
    w = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    fn = lambda a: lorentz.centroid(torch.cat([a, y]), w, c=0.5)  # noqa: E731
    at = torch.autograd.functional.jacobian(fn, torch.zeros(1, 4, dtype=torch.float64))
    by = torch.autograd.functional.jacobian(fn, torch.tensor([[0.0, 1e-9, 0.0, 0.0]], dtype=torch.float64))
    torch.testing.assert_close(at, by, rtol=1e-6, atol=1e-6)

"""Non-finite inputs propagate, row by row: a row of an input that holds NaN or +-Inf gives a result row that is not
all finite, and every other row is exactly what it is without that row; no op raises for a non-finite value.

The ops whose result is a per-row function of the gap ``1 - c|x|^2`` alone (``conformal_factor``, ``inner``,
``norm``, ``transp0``) used to floor the ``-inf`` gap of a row with an infinite coordinate like that of a finite
point far outside the ball and return a finite number; they propagate it as NaN
(``hypgeo._boundary.input_gap``), while finite points far outside keep finite results (tested below)."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import hypgeo.poincare as P

C = 0.7
ROWS, D = 6, 3


def _points(seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    def ball():
        x = torch.randn(ROWS, D, generator=g, dtype=torch.float64)
        return x / x.norm(dim=-1, keepdim=True) * torch.rand(ROWS, 1, generator=g, dtype=torch.float64) * 0.9 / math.sqrt(C)
    return ball(), ball(), torch.randn(ROWS, D, generator=g, dtype=torch.float64)


#: op name -> the op of (x, y, v), x the argument the non-finite value goes into
OPS = {
    "mobius_add": lambda x, y, v: P.mobius_add(x, y, c=C),
    "mobius_add (second)": lambda x, y, v: P.mobius_add(y, x, c=C),
    "mobius_sub": lambda x, y, v: P.mobius_sub(x, y, c=C),
    "mobius_coadd": lambda x, y, v: P.mobius_coadd(x, y, c=C),
    "mobius_scalar_mul": lambda x, y, v: P.mobius_scalar_mul(1.7, x, c=C),
    "mobius_pointwise_mul": lambda x, y, v: P.mobius_pointwise_mul(v, x, c=C),
    "gyration": lambda x, y, v: P.gyration(x, y, v, c=C),
    "conformal_factor": lambda x, y, v: P.conformal_factor(x, c=C),
    "expmap": lambda x, y, v: P.expmap(x, v, c=C),
    "expmap (tangent)": lambda x, y, v: P.expmap(y, x, c=C),
    "logmap": lambda x, y, v: P.logmap(x, y, c=C),
    "expmap0": lambda x, y, v: P.expmap0(x, c=C),
    "logmap0": lambda x, y, v: P.logmap0(x, c=C),
    "dist": lambda x, y, v: P.dist(x, y, c=C),
    "dist0": lambda x, y, v: P.dist0(x, c=C),
    "parallel_transport": lambda x, y, v: P.parallel_transport(x, y, v, c=C),
    "transp0": lambda x, y, v: P.transp0(x, v, c=C),
    "inner": lambda x, y, v: P.inner(x, v, c=C),
    "norm": lambda x, y, v: P.norm(x, v, c=C),
    "project": lambda x, y, v: P.project(x, c=C),
    "geodesic": lambda x, y, v: P.geodesic(0.3, x, y, c=C),
    "dist2plane": lambda x, y, v: P.dist2plane(x, y, v, c=C),
}


def _check(name, seed, row, col, bad):
    op = OPS[name]
    x, y, v = _points(seed)
    clean = op(x, y, v)
    x_bad = x.clone()
    x_bad[row, col] = bad
    out = op(x_bad, y, v)
    assert out.shape == clean.shape
    others = [r for r in range(ROWS) if r != row]
    assert torch.equal(out[others], clean[others]), name  # the other rows are untouched
    assert not torch.isfinite(out[row]).all(), (name, out[row])  # the bad row is not passed off as finite


@pytest.mark.parametrize("name", sorted(OPS))
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), row=st.integers(0, ROWS - 1), col=st.integers(0, D - 1))
def test_a_nan_row_stays_nan_and_alone(name, seed, row, col):
    _check(name, seed, row, col, math.nan)


@pytest.mark.parametrize("name", sorted(OPS))
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), row=st.integers(0, ROWS - 1), col=st.integers(0, D - 1),
       bad=st.sampled_from([math.inf, -math.inf]))
def test_an_infinite_row_stays_non_finite_and_alone(name, seed, row, col, bad):
    _check(name, seed, row, col, bad)


GAP_OPS = {
    "conformal_factor": lambda x, v: P.conformal_factor(x, c=C),
    "inner": lambda x, v: P.inner(x, v, c=C),
    "inner (two vectors)": lambda x, v: P.inner(x, v, v.flip(-1), c=C),
    "norm": lambda x, v: P.norm(x, v, c=C),
    "transp0": lambda x, v: P.transp0(x, v, c=C),
}


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32, torch.float64], ids=str)
@pytest.mark.parametrize("name", sorted(GAP_OPS))
def test_gap_ops_keep_finite_far_points_finite_and_propagate_infinities(name, dtype):
    """The four ops that read only the gap: a finite point anywhere outside the ball (up to the dtype's largest
    float, whose float64 squared norm overflows in float64) gives a finite result; a row with an infinite
    coordinate gives NaN, and the other rows are bit-identical to the result without it."""
    big = torch.finfo(dtype).max
    x = torch.tensor([[0.1, -0.2, 0.3], [big, big, -big], [3.0, 0.0, 0.0], [0.0, 0.5, 0.0]], dtype=dtype)
    v = torch.tensor([[0.3, 0.1, -0.2]], dtype=dtype).expand(4, 3)
    clean = GAP_OPS[name](x, v)
    if dtype == torch.float16 and name.startswith("inner"):  # lambda^2 = 1.7e7 of a far point exceeds float16
        assert torch.isfinite(clean[[0, 3]]).all()  # (the points outside: honestly inf)
    else:
        assert torch.isfinite(clean).all(), clean
    for bad in (math.inf, -math.inf):
        xb = x.clone()
        xb[3, 1] = bad
        out = GAP_OPS[name](xb, v)
        assert not torch.isfinite(out[3]).all()
        assert torch.equal(out[:3], clean[:3])

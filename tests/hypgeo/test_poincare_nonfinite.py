"""Non-finite inputs propagate, row by row: a row of an input that holds NaN or +-Inf gives a result row that is not
all finite, and every other row is exactly what it is without that row; no op raises for a non-finite value.

Four ops break the rule for an infinite coordinate (never for NaN): they treat the row as a point far outside the
ball, whose gap to the boundary is floored (docs/numerics.md), and return a finite number. They are strict xfails
below, so the day they propagate the test says so."""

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


#: the ops that return a finite value for a row with an infinite coordinate (the floored gap of a far point)
INF_TO_FINITE = ("conformal_factor", "inner", "norm", "transp0")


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


@pytest.mark.parametrize("name", [
    n if n not in INF_TO_FINITE else pytest.param(n, marks=pytest.mark.xfail(
        strict=True, reason="an infinite coordinate is taken as a far point outside the ball: finite result"))
    for n in sorted(OPS)])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), row=st.integers(0, ROWS - 1), col=st.integers(0, D - 1),
       bad=st.sampled_from([math.inf, -math.inf]))
def test_an_infinite_row_stays_non_finite_and_alone(name, seed, row, col, bad):
    _check(name, seed, row, col, bad)

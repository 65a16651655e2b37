"""Mixed dtypes follow torch's type promotion in every hypgeo.poincare op: the result has the promoted dtype, and
its boundary and accuracy are those of the promoted dtype (old code: the first argument's dtype decided the
boundary, ``dist(y32, x64)`` was 17.9 where the truth is 19.9, and ``cdist(x32, y64)`` raised torch's error)."""

from __future__ import annotations

import math

import pytest
import torch

from hypgeo import poincare as P
from hypgeo._limits import boundary_margin

F32, F64 = torch.float32, torch.float64


def _pt(r, seed, d=4, dtype=F64):
    u = torch.randn(3, d, generator=torch.Generator().manual_seed(seed), dtype=F64)
    return (math.tanh(r / 2) * u / u.norm(dim=-1, keepdim=True)).to(dtype)


# every op, called with its first tensor in float32 and another in float64
MIXED = {
    "mobius_add": lambda a, b: P.mobius_add(a, b),
    "mobius_sub": lambda a, b: P.mobius_sub(a, b),
    "mobius_coadd": lambda a, b: P.mobius_coadd(a, b),
    "mobius_cosub": lambda a, b: P.mobius_cosub(a, b),
    "mobius_scalar_mul": lambda a, b: P.mobius_scalar_mul(torch.full((3, 1), 0.5, dtype=b.dtype), a),
    "mobius_matvec": lambda a, b: P.mobius_matvec(torch.eye(4, dtype=b.dtype), a),
    "mobius_pointwise_mul": lambda a, b: P.mobius_pointwise_mul(torch.ones(4, dtype=b.dtype), a),
    "gyration": lambda a, b: P.gyration(a, b, a),
    "conformal_factor": None,
    "expmap": lambda a, b: P.expmap(a, b),
    "logmap": lambda a, b: P.logmap(a, b),
    "expmap0": None,
    "logmap0": None,
    "mobius_fn_apply": None,  # one point; fn's own promotions are its own
    "mobiusify": None,
    "dist": lambda a, b: P.dist(a, b),
    "dist0": None,
    "cdist": lambda a, b: P.cdist(a, b),
    "parallel_transport": lambda a, b: P.parallel_transport(a, b, a),
    "transp0": lambda a, b: P.transp0(a, b),
    "inner": lambda a, b: P.inner(a, b, a),
    "norm": lambda a, b: P.norm(a, b),
    "project": None,
    "geodesic": lambda a, b: P.geodesic(0.5, a, b),
    "weighted_midpoint": lambda a, b: P.weighted_midpoint(a, torch.ones(3, dtype=b.dtype)),
    "attention_midpoint": lambda a, b: P.attention_midpoint(a, torch.ones(2, 3, dtype=b.dtype)),
    "dist2plane": lambda a, b: P.dist2plane(a, b, a),
}


def test_every_op_is_listed():
    assert set(MIXED) == set(P.__all__)


@pytest.mark.parametrize("name", sorted(k for k, v in MIXED.items() if v is not None))
def test_result_has_the_promoted_dtype_and_the_float64_values(name):
    a, b = _pt(2.0, 0), _pt(3.0, 1)
    a32 = a.float()
    for first, second in ((a32, b), (a32.double(), b)):
        out = MIXED[name](first, second)
        assert out.dtype == F64, (name, out.dtype)
    torch.testing.assert_close(MIXED[name](a32, b), MIXED[name](a32.double(), b), rtol=1e-12, atol=1e-12)
    out = MIXED[name](b.float(), a32.half())  # float32 with float16: float32
    assert out.dtype == F32, name


def test_distance_and_boundary_are_those_of_the_promoted_dtype():
    y = _pt(12.0, 2).float()
    x = -_pt(8.0, 3)
    exact = P.dist(y.double(), x)
    assert P.dist(y, x).dtype == F64
    torch.testing.assert_close(P.dist(y, x), exact, rtol=1e-14, atol=0)
    torch.testing.assert_close(P.dist(x, y), exact, rtol=1e-14, atol=0)
    # a sum landing beyond float32's boundary but inside float64's is not capped at float32's
    far = _pt(30.0, 4)
    s = P.mobius_add(torch.zeros(3, 4, dtype=F32), far)
    assert s.dtype == F64 and torch.equal(s, far)
    assert (torch.linalg.vector_norm(s, dim=-1) > 1 - boundary_margin(F32)).all()


def test_cdist_with_mixed_dtypes():
    x, y = _pt(5.0, 5).float(), _pt(9.0, 6)
    d = P.cdist(x, y)
    assert d.dtype == F64 and d.shape == (3, 3)
    torch.testing.assert_close(d, P.cdist(x.double(), y), rtol=0, atol=0)


SINGLE = {
    "conformal_factor": lambda a, c: P.conformal_factor(a, c=c),
    "expmap0": lambda a, c: P.expmap0(a, c=c),
    "logmap0": lambda a, c: P.logmap0(a, c=c),
    "mobius_fn_apply": lambda a, c: P.mobius_fn_apply(torch.tanh, a, c=c),
    "mobiusify": lambda a, c: P.mobiusify(torch.tanh)(a, c=c),
    "dist0": lambda a, c: P.dist0(a, c=c),
    "project": lambda a, c: P.project(a, c=c),
}


@pytest.mark.parametrize("name", sorted(P.__all__))
def test_a_float64_curvature_does_not_promote(name):
    """The curvature is a parameter, not an operand: a float64 tensor ``c`` (what a fixed-c ball holds, whatever
    the points' dtype) leaves a float32 result float32, with float32's boundary."""
    a = _pt(2.0, 7).float()
    b = _pt(3.0, 8).float()
    c = torch.tensor(0.7, dtype=F64)
    out = SINGLE[name](a, c) if name in SINGLE else _with_c(name, a, b, c)
    assert out.dtype == F32, (name, out.dtype)


def _with_c(name, a, b, c):
    """``MIXED[name]``'s call on two float32 tensors with the curvature ``c``."""
    calls = {
        "mobius_add": lambda: P.mobius_add(a, b, c=c), "mobius_sub": lambda: P.mobius_sub(a, b, c=c),
        "mobius_coadd": lambda: P.mobius_coadd(a, b, c=c), "mobius_cosub": lambda: P.mobius_cosub(a, b, c=c),
        "mobius_scalar_mul": lambda: P.mobius_scalar_mul(0.5, a, c=c),
        "mobius_matvec": lambda: P.mobius_matvec(torch.eye(4), a, c=c),
        "mobius_pointwise_mul": lambda: P.mobius_pointwise_mul(torch.ones(4), a, c=c),
        "gyration": lambda: P.gyration(a, b, a, c=c), "expmap": lambda: P.expmap(a, b, c=c),
        "logmap": lambda: P.logmap(a, b, c=c), "dist": lambda: P.dist(a, b, c=c), "cdist": lambda: P.cdist(a, b, c=c),
        "parallel_transport": lambda: P.parallel_transport(a, b, a, c=c), "transp0": lambda: P.transp0(a, b, c=c),
        "inner": lambda: P.inner(a, b, a, c=c), "norm": lambda: P.norm(a, b, c=c),
        "geodesic": lambda: P.geodesic(0.5, a, b, c=c), "weighted_midpoint": lambda: P.weighted_midpoint(a, torch.ones(3), c=c),
        "attention_midpoint": lambda: P.attention_midpoint(a, torch.ones(2, 3), c=c),
        "dist2plane": lambda: P.dist2plane(a, b, a, c=c),
    }
    return calls[name]()

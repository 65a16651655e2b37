"""Bad input to hypgeo.poincare: invalid curvature, mismatched dimensions, invalid radius."""

import math

import numpy as np
import pytest
import torch

from hypgeo import poincare as P
from hypgeo._limits import max_norm

X = torch.full((2, 3), 0.1)
Y = torch.full((2, 3), -0.2)

CALLS = {
    "mobius_add": lambda c: P.mobius_add(X, Y, c=c),
    "mobius_sub": lambda c: P.mobius_sub(X, Y, c=c),
    "mobius_scalar_mul": lambda c: P.mobius_scalar_mul(2.0, X, c=c),
    "mobius_matvec": lambda c: P.mobius_matvec(torch.eye(3), X, c=c),
    "mobius_coadd": lambda c: P.mobius_coadd(X, Y, c=c),
    "mobius_cosub": lambda c: P.mobius_cosub(X, Y, c=c),
    "mobius_pointwise_mul": lambda c: P.mobius_pointwise_mul(X[0], X, c=c),
    "gyration": lambda c: P.gyration(X, Y, X, c=c),
    "conformal_factor": lambda c: P.conformal_factor(X, c=c),
    "expmap": lambda c: P.expmap(X, Y, c=c),
    "logmap": lambda c: P.logmap(X, Y, c=c),
    "expmap0": lambda c: P.expmap0(X, c=c),
    "logmap0": lambda c: P.logmap0(X, c=c),
    "mobius_fn_apply": lambda c: P.mobius_fn_apply(torch.tanh, X, c=c),
    "mobiusify": lambda c: P.mobiusify(torch.tanh)(X, c=c),
    "dist": lambda c: P.dist(X, Y, c=c),
    "dist0": lambda c: P.dist0(X, c=c),
    "cdist": lambda c: P.cdist(X, Y, c=c),
    "parallel_transport": lambda c: P.parallel_transport(X, Y, X, c=c),
    "transp0": lambda c: P.transp0(X, Y, c=c),
    "inner": lambda c: P.inner(X, Y, c=c),
    "norm": lambda c: P.norm(X, Y, c=c),
    "project": lambda c: P.project(X, c=c),
    "geodesic": lambda c: P.geodesic(0.5, X, Y, c=c),
    "weighted_midpoint": lambda c: P.weighted_midpoint(X, c=c),
    "attention_midpoint": lambda c: P.attention_midpoint(X, torch.ones(4, 2), c=c),
    "dist2plane": lambda c: P.dist2plane(X, Y, X, c=c),
}


def test_every_public_op_is_covered():
    assert sorted(CALLS) == sorted(P.__all__)


@pytest.mark.parametrize("name", sorted(CALLS))
@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, -math.inf])
def test_invalid_float_curvature_raises_naming_the_value(name, bad):
    with pytest.raises(ValueError, match=r"curvature c .*" + (r"nan" if bad != bad else repr(bad).replace("(", r"\(").replace(")", r"\)").replace("-", r"\-"))):
        CALLS[name](bad)


@pytest.mark.parametrize("name", ["mobius_add", "expmap0", "dist", "cdist", "project"])
def test_invalid_tensor_curvature_raises_naming_the_value(name):
    with pytest.raises(ValueError, match=r"-2\.0"):  # one per row; cdist: one per batch element, (..., 1, 1)
        CALLS[name](torch.tensor([1.0, -2.0]).reshape((2, 1, 1) if name == "cdist" else (2, 1)))
    with pytest.raises(ValueError, match="nan"):
        CALLS[name](torch.tensor(float("nan")))
    with pytest.raises(ValueError, match="floating-point"):
        CALLS[name](torch.tensor(1))


@pytest.mark.parametrize("bad", ["1.0", None, True, [1.0]])
def test_non_numeric_curvature_raises(bad):
    with pytest.raises(ValueError, match="curvature c"):
        P.dist0(X, c=bad)


def test_valid_curvatures_are_accepted():
    assert torch.isfinite(P.dist(X, Y, c=2)).all()  # an int is fine
    c = torch.tensor([[0.5], [2.0]])
    ref = torch.stack([P.dist(X[i], Y[i], c=float(c[i])) for i in range(2)])
    torch.testing.assert_close(P.dist(X, Y, c=c), ref)


MISMATCHED = {
    "mobius_add": lambda: P.mobius_add(X, torch.zeros(2, 4)),
    "mobius_sub": lambda: P.mobius_sub(X, torch.zeros(2, 4)),
    "mobius_coadd": lambda: P.mobius_coadd(X, torch.zeros(2, 4)),
    "mobius_pointwise_mul": lambda: P.mobius_pointwise_mul(X, torch.zeros(2, 4)),
    "gyration": lambda: P.gyration(X, X, torch.zeros(2, 4)),
    "expmap": lambda: P.expmap(X, torch.zeros(2, 4)),
    "logmap": lambda: P.logmap(X, torch.zeros(4)),
    "dist": lambda: P.dist(X, torch.zeros(2, 4)),
    "cdist": lambda: P.cdist(X, torch.zeros(2, 4)),
    "parallel_transport": lambda: P.parallel_transport(X, X, torch.zeros(2, 4)),
    "transp0": lambda: P.transp0(X, torch.zeros(2, 4)),
    "inner": lambda: P.inner(X, X, torch.zeros(2, 4)),
    "norm": lambda: P.norm(X, torch.zeros(2, 4)),
    "dist2plane": lambda: P.dist2plane(X, X, torch.zeros(2, 4)),
    "geodesic": lambda: P.geodesic(0.5, X, torch.zeros(2, 4)),
}


@pytest.mark.parametrize("name", sorted(MISMATCHED))
def test_mismatched_vector_dimensions_raise(name):
    with pytest.raises(ValueError, match=r"dim=-1.*\(2, 3\).*4"):
        MISMATCHED[name]()


def test_other_shape_errors():
    with pytest.raises(ValueError, match=r"m of shape \(3, 4\).*size 4.*size 3"):
        P.mobius_matvec(torch.zeros(3, 4), X)
    with pytest.raises(ValueError, match=r"matrix m"):
        P.mobius_matvec(torch.zeros(3), X)
    with pytest.raises(ValueError, match=r"cdist needs"):
        P.cdist(torch.zeros(3), X)
    with pytest.raises(ValueError, match=r"same axis"):
        P.weighted_midpoint(X, dim=-1, reducedim=1)
    with pytest.raises(ValueError, match=r"attention_midpoint needs .*\(2, 3\).*\(4, 3\)"):
        P.attention_midpoint(X, torch.ones(4, 3))
    with pytest.raises(ValueError, match=r"dim=5 is out of range"):
        P.dist(X, Y, dim=5)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_invalid_max_radius_raises_naming_it(bad):
    with pytest.raises(ValueError, match="max_radius"):
        P.project(X, max_radius=bad)
    with pytest.raises(ValueError, match="max_radius"):
        P.project(X, max_radius="2")


def test_max_norm_is_below_the_sphere_in_the_dtype():
    for dtype in (torch.float32, torch.float64):
        for c in (1e-6, 1.0, 1e3):
            m = max_norm(c, dtype)
            assert m * math.sqrt(c) < 1.0
            assert torch.tensor(m * math.sqrt(c), dtype=dtype) < 1.0


# every op with a vector axis, called with dim=d and the given points (float or not)
def _with_dim(x, d):
    return {
        "mobius_add": lambda: P.mobius_add(x, x, dim=d),
        "mobius_sub": lambda: P.mobius_sub(x, x, dim=d),
        "mobius_scalar_mul": lambda: P.mobius_scalar_mul(2.0, x, dim=d),
        "mobius_matvec": lambda: P.mobius_matvec(torch.eye(3), x, dim=d),
        "mobius_coadd": lambda: P.mobius_coadd(x, x, dim=d),
        "mobius_cosub": lambda: P.mobius_cosub(x, x, dim=d),
        "mobius_pointwise_mul": lambda: P.mobius_pointwise_mul(X[0], x, dim=d),
        "gyration": lambda: P.gyration(x, x, x, dim=d),
        "conformal_factor": lambda: P.conformal_factor(x, dim=d),
        "expmap": lambda: P.expmap(x, x, dim=d),
        "logmap": lambda: P.logmap(x, x, dim=d),
        "expmap0": lambda: P.expmap0(x, dim=d),
        "logmap0": lambda: P.logmap0(x, dim=d),
        "mobius_fn_apply": lambda: P.mobius_fn_apply(torch.tanh, x, dim=d),
        "mobiusify": lambda: P.mobiusify(torch.tanh)(x, dim=d),
        "dist": lambda: P.dist(x, x, dim=d),
        "dist0": lambda: P.dist0(x, dim=d),
        "parallel_transport": lambda: P.parallel_transport(x, x, x, dim=d),
        "transp0": lambda: P.transp0(x, x, dim=d),
        "inner": lambda: P.inner(x, x, dim=d),
        "norm": lambda: P.norm(x, x, dim=d),
        "project": lambda: P.project(x, dim=d),
        "geodesic": lambda: P.geodesic(0.5, x, x, dim=d),
        "weighted_midpoint": lambda: P.weighted_midpoint(x, dim=d),
        "dist2plane": lambda: P.dist2plane(x, x, x, dim=d),
    }


# the two ops without a dim keyword take (..., N, D) inputs
NO_DIM = {"cdist", "attention_midpoint"}


def test_every_op_with_a_dim_is_listed():
    assert set(_with_dim(X, -1)) | NO_DIM == set(P.__all__)


@pytest.mark.parametrize("name", sorted(_with_dim(X, -1)))
@pytest.mark.parametrize("bad", [2, -3, 7])
def test_out_of_range_dim_raises_value_error_naming_it(name, bad):
    """Old code: IndexError from torch for the single-input ops (expmap0, dist0, ...)."""
    with pytest.raises(ValueError, match=rf"dim={bad} is out of range for \w+ of shape \((2, 3|3,)\)"):
        _with_dim(X, bad)[name]()


@pytest.mark.parametrize("name", sorted(_with_dim(X, -1)))
@pytest.mark.parametrize("dtype", [torch.int64, torch.int32, torch.bool])
def test_integer_points_raise_value_error_naming_the_dtype(name, dtype):
    """Old code: torch's raw vector_norm / matmul errors."""
    with pytest.raises(ValueError, match=rf"must be a floating-point tensor, got dtype {dtype}"):
        _with_dim(torch.ones(2, 3, dtype=dtype), -1)[name]()


@pytest.mark.parametrize("name", sorted(NO_DIM))
def test_integer_points_raise_in_the_pairwise_ops(name):
    xi = torch.ones(2, 3, dtype=torch.int64)
    call = {"cdist": lambda: P.cdist(xi, X), "attention_midpoint": lambda: P.attention_midpoint(xi, torch.ones(4, 2))}
    with pytest.raises(ValueError, match="must be a floating-point tensor"):
        call[name]()


def test_non_tensor_points_raise_type_error():
    with pytest.raises(TypeError, match="x must be a torch.Tensor, got list"):
        P.dist0([[0.1, 0.2]])


@pytest.mark.parametrize("name", sorted(CALLS))
def test_curvature_not_one_per_row_raises(name):
    """A c of shape (N,) against (N, D) points broadcast to (N, N) (old code: dist returned an (N, N) matrix);
    cdist and attention_midpoint take one curvature per batch element, (..., 1, 1)."""
    with pytest.raises(ValueError, match=r"curvature c of shape \(2,\) does not broadcast as \(\.\.\., 1"):
        CALLS[name](torch.tensor([1.0, 2.0]))
    if name in NO_DIM:
        with pytest.raises(ValueError, match=r"curvature c of shape \(2, 1\) does not broadcast as \(\.\.\., 1, 1\)"):
            CALLS[name](torch.tensor([[1.0], [2.0]]))


@pytest.mark.parametrize("name", sorted(CALLS))
@pytest.mark.parametrize("kind", [np.float16, np.float32, np.float64, np.int64, int])
def test_numpy_and_python_number_curvatures_are_accepted(name, kind):
    """Old code refused np.float32 (not a float subclass) while accepting np.float64."""
    torch.testing.assert_close(CALLS[name](kind(2)), CALLS[name](2.0), rtol=0, atol=0)


@pytest.mark.parametrize("bad", [np.float32(-1.0), np.float64("nan"), np.bool_(True)])
def test_invalid_numpy_curvatures_raise(bad):
    with pytest.raises(ValueError, match="curvature c"):
        P.dist0(X, c=bad)

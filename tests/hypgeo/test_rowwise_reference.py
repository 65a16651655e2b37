"""The fast eager form of every row-wise op (hypgeo._rowwise.rowwise / shifted_rowwise: hand-written autograd
Functions) against its plain-autograd reference form (rowwise_reference / shifted_rowwise_reference), the test
oracle: values and first derivatives (inputs and a tensor curvature) agree in float64, for random shapes,
broadcasting inputs, hyperbolic radii up to 5 and curvatures; also on large inputs, which take the chunked norms."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hypgeo import poincare as P
from hypgeo._rowwise import RowOp, rowwise, rowwise_reference, shifted_rowwise, shifted_rowwise_reference
from tests.hypgeo.strategies import CURVATURES, points, shapes, tangents

F64 = torch.float64


def _r(rows):
    """A differentiable per-row multiplier for mobius_scalar_mul."""
    return torch.linspace(-1.5, 2.0, math.prod(rows), dtype=F64).reshape(rows).requires_grad_(True)


def _cap(c):
    """project's cap m on sqrt(c)|x|: a tensor derived from c (as when max_radius is given)."""
    return torch.clamp_max(0.4 * torch.sqrt(c), 0.9)


# declaration -> kinds of its inputs (p: points, v: tangent vectors) and its params by name from (c, per-row shape)
ROW_OPS = {
    "mobius_add": (P._MOBIUS_ADD, "pp", lambda c, rows: {"c": c, "dtype": F64}),
    "mobius_sub": (P._MOBIUS_SUB, "pp", lambda c, rows: {"c": c, "dtype": F64}),
    "mobius_coadd": (P._MOBIUS_COADD, "pp", lambda c, rows: {"c": c, "dtype": F64}),
    "mobius_scalar_mul": (P._SCALAR_MUL, "p", lambda c, rows: {"c": c, "dtype": F64, "r": _r(rows)}),
    "expmap0": (P._EXPMAP0, "v", lambda c, rows: {"c": c, "dtype": F64}),
    "logmap0": (P._LOGMAP0, "p", lambda c, rows: {"c": c, "dtype": F64}),
    "logmap": (P._LOGMAP, "pp", lambda c, rows: {"c": c, "dtype": F64}),
    "dist": (P._DIST, "pp", lambda c, rows: {"c": c, "dtype": F64}),
    "dist0": (P._DIST0, "p", lambda c, rows: {"c": c, "dtype": F64}),
    "project": (P._PROJECT, "p", lambda c, rows: {"c": c, "m": _cap(c)}),
    "onto_gap_floor": (P._ONTO_GAP_FLOOR, "p", lambda c, rows: {"c": c, "m": _cap(c)}),
}


def test_every_row_op_of_poincare_is_covered():
    tables = {v for k, v in vars(P).items() if isinstance(v, RowOp)}
    assert tables == {t for t, _, _ in ROW_OPS.values()}


def test_a_declaration_is_read_by_name():
    """A call names every input and param of the op (ValueError naming what is missing or unknown), and a
    declaration whose formula or finishing rule reads other params than it declares is refused at once."""
    x = torch.zeros(2, 3, dtype=F64)
    with pytest.raises(ValueError, match=r"mobius_add takes inputs \('x', 'y'\).*missing \['dtype'\], unknown \['z'\]"):
        rowwise(P._MOBIUS_ADD, -1, x=x, y=x, c=1.0, z=F64)
    with pytest.raises(ValueError, match=r"formula _rf_project takes the keywords \('c', 'm'\)"):
        RowOp(name="bad", formula=P._rf_project, inputs=("x",), params=("c",), vectors={"x": {"x": 1}}, result=("x",))
    with pytest.raises(ValueError, match=r"result \('y',\) must name distinct vectors"):
        RowOp(name="bad", formula=P._rf_project, inputs=("x",), params=("c", "m"), vectors={"x": {"x": 1}}, result=("y",))


def _compare(fast_fn, ref_fn, leaves, w_seed=0):
    fast, ref = fast_fn(), ref_fn()
    torch.testing.assert_close(fast, ref, rtol=1e-12, atol=1e-13)
    w = torch.randn(fast.shape, generator=torch.Generator().manual_seed(w_seed), dtype=F64)
    g_fast = torch.autograd.grad((fast * w).sum(), leaves, allow_unused=True, retain_graph=True)
    g_ref = torch.autograd.grad((ref * w).sum(), leaves, allow_unused=True)
    for a, b in zip(g_fast, g_ref):
        if a is None or b is None:  # an input one form does not use must have a zero gradient in the other
            assert (a if b is None else b) is None or (a if b is None else b).abs().max() == 0
            continue
        # a scalar leaf (the curvature) sums one term per row: its rounding is relative to the terms, not to
        # the sum, which cancels; 1e-8 relative covers sums of up to ~1e3 terms of either sign
        rtol = 1e-8 if a.dim() == 0 else 1e-9
        torch.testing.assert_close(a, b, rtol=rtol, atol=1e-11)


@pytest.mark.parametrize("name", sorted(ROW_OPS))
@settings(max_examples=15, deadline=None)
@given(data=st.data(), shape=shapes(max_dim=16), c=CURVATURES, broadcast=st.booleans())
def test_fast_form_matches_reference(name, data, shape, c, broadcast):
    op, kinds, make_params = ROW_OPS[name]
    bigs = {}
    for i, (name_, kind) in enumerate(zip(op.inputs, kinds)):
        s = shape if not (broadcast and i == 1) else (2,) + shape
        t = data.draw(points(s, c, max_r=5.0 / math.sqrt(c))) if kind == "p" else data.draw(tangents(s))
        bigs[name_] = t.requires_grad_(True)
    ct = torch.tensor(c, dtype=F64, requires_grad=True)
    rows = torch.broadcast_shapes(*(b.shape for b in bigs.values()))[:-1] + (1,)
    params = make_params(ct, rows)
    leaves = list(bigs.values()) + [p for p in params.values() if isinstance(p, torch.Tensor) and p.requires_grad]
    _compare(lambda: rowwise(op, -1, **bigs, **params), lambda: rowwise_reference(op, -1, **bigs, **params), leaves)


@settings(max_examples=25, deadline=None)
@given(data=st.data(), shape=shapes(max_dim=16), c=CURVATURES, broadcast=st.booleans())
def test_fast_expmap_matches_reference(data, shape, c, broadcast):
    x = data.draw(points(shape, c, max_r=5.0 / math.sqrt(c))).requires_grad_(True)
    v = data.draw(tangents((2,) + shape if broadcast else shape, hi=0.5)).requires_grad_(True)
    ct = torch.tensor(c, dtype=F64, requires_grad=True)
    _compare(
        lambda: shifted_rowwise(P._EXPMAP, -1, x=x, v=v, c=ct, dtype=F64),
        lambda: shifted_rowwise_reference(P._EXPMAP, -1, x=x, v=v, c=ct, dtype=F64),
        [x, v, ct],
    )


@pytest.mark.parametrize("name", ["mobius_add", "logmap", "dist", "expmap0", "expmap"])
def test_fast_form_matches_reference_on_chunked_inputs(name):
    """70,000 x 8 rows: the eager norms run in cache-sized chunks."""
    g = torch.Generator().manual_seed(3)
    x = (torch.randn(70_000, 8, generator=g, dtype=F64) * 0.1).requires_grad_(True)
    y = (torch.randn(70_000, 8, generator=g, dtype=F64) * 0.1).requires_grad_(True)
    params = {"c": 0.8, "dtype": F64}
    if name == "expmap":
        fast = lambda: shifted_rowwise(P._EXPMAP, -1, x=x, v=y, **params)  # noqa: E731
        ref = lambda: shifted_rowwise_reference(P._EXPMAP, -1, x=x, v=y, **params)  # noqa: E731
    else:
        op = ROW_OPS[name][0]
        bigs = dict(zip(op.inputs, (x, y)))
        fast = lambda: rowwise(op, -1, **bigs, **params)  # noqa: E731
        ref = lambda: rowwise_reference(op, -1, **bigs, **params)  # noqa: E731
    _compare(fast, ref, [x, y] if name in ("mobius_add", "logmap", "dist", "expmap") else [x])

"""Row blocks of the eager engine (hypgeo._rowwise._row_blocks): with more than one intra-op thread, ops on many
rows evaluate their per-row float64 sections block by block (no ATen parallel region per per-row op). The blocks
must change nothing: values and input gradients equal the one-piece evaluation bit for bit, curvature gradients
to rounding, with the exact identities and the final clamp applied per block, and ops fall back to one piece
where blocks do not apply (broadcast inputs, a per-row curvature, one thread).

The block size is lowered to a few rows here, so small tensors take many blocks."""

from __future__ import annotations

import itertools

import pytest
import torch

import hypgeo._rowwise as R
from hypgeo import poincare as P
from hypgeo._limits import boundary_margin

F32, F64 = torch.float32, torch.float64

OPS = {
    "mobius_add": lambda x, y, u, c: P.mobius_add(x, y, c=c),
    "mobius_sub": lambda x, y, u, c: P.mobius_sub(x, y, c=c),
    "mobius_coadd": lambda x, y, u, c: P.mobius_coadd(x, y, c=c),
    "mobius_scalar_mul": lambda x, y, u, c: P.mobius_scalar_mul(1.7, x, c=c),
    "expmap": lambda x, y, u, c: P.expmap(x, u, c=c),
    "expmap0": lambda x, y, u, c: P.expmap0(u, c=c),
    "logmap": lambda x, y, u, c: P.logmap(x, y, c=c),
    "logmap0": lambda x, y, u, c: P.logmap0(x, c=c),
    "dist": lambda x, y, u, c: P.dist(x, y, c=c),
    "dist0": lambda x, y, u, c: P.dist0(x, c=c),
    "project": lambda x, y, u, c: P.project(x * 5, c=c),
}

POINT_OPS = {"mobius_add", "mobius_sub", "mobius_coadd", "mobius_scalar_mul", "expmap", "expmap0", "project"}


def _inputs(dtype):
    """Points, points and tangent vectors ``(23, 5)``, with zero rows (the exact identities), points beyond the
    sphere (the final clamp) and long steps from near the boundary (expmap's float64 recomputation)."""
    g = torch.Generator().manual_seed(1)
    x, y = (torch.randn(23, 5, generator=g, dtype=F64) * 0.3 for _ in range(2))
    u = torch.randn(23, 5, generator=g, dtype=F64) * 3.0
    x[3], y[5], u[7] = 0.0, 0.0, 0.0
    x[9] *= 10.0
    x[13] = torch.tensor([1 - 1e-6, 0, 0, 0, 0], dtype=F64)
    u[13] = torch.tensor([-1e7, 0, 0, 0, 0], dtype=F64)
    y[15] = -x[15]
    return [t.to(dtype).requires_grad_() for t in (x, y, u)]


def _run(name, dtype, ctensor, block, monkeypatch):
    monkeypatch.setattr(R, "_ROW_BLOCK", block)
    x, y, u = _inputs(dtype)
    c = torch.tensor(0.8, dtype=F64, requires_grad=True) if ctensor else 0.8
    out = OPS[name](x, y, u, c)
    weights = torch.linspace(-1.0, 2.0, out.numel(), dtype=out.dtype).view(out.shape)
    (out * weights).sum().backward()
    return out.detach(), [t.grad for t in (x, y, u)], c.grad if ctensor else None


@pytest.mark.parametrize("name,dtype,ctensor", list(itertools.product(OPS, [F32, F64], [False, True])))
def test_blocks_give_the_one_piece_values_and_gradients(name, dtype, ctensor, monkeypatch):
    monkeypatch.setattr(R, "_intra_op_threads", lambda: 2)
    used = []
    blocks = R._row_blocks
    monkeypatch.setattr(R, "_row_blocks", lambda *a: used.append(blocks(*a)) or used[-1])
    out, grads, gc = _run(name, dtype, ctensor, 4, monkeypatch)
    assert used and all(b is not None and len(b) == 6 for b in used)  # 23 rows in blocks of 4
    ref, ref_grads, ref_gc = _run(name, dtype, ctensor, 1 << 40, monkeypatch)
    assert torch.equal(out, ref)
    for a, b in zip(grads, ref_grads):
        assert (a is None) == (b is None) and (a is None or torch.equal(a, b))
    if ctensor:
        torch.testing.assert_close(gc, ref_gc, rtol=1e-12, atol=0)
    if name in POINT_OPS:  # inside after the per-block clamp
        assert (torch.linalg.vector_norm(out.to(F64), dim=-1) * 0.8**0.5 <= 1 - boundary_margin(dtype)).all()


def test_blocks_apply_only_where_they_change_nothing(monkeypatch):
    monkeypatch.setattr(R, "_intra_op_threads", lambda: 2)
    monkeypatch.setattr(R, "_ROW_BLOCK", 4)
    x = torch.zeros(23, 5)
    assert R._row_blocks((x, x), (1.0, F32), -1) is not None
    assert R._row_blocks((x, x[:1]), (1.0, F32), -1) is None  # broadcast inputs
    assert R._row_blocks((x, x), (torch.ones(23, 1), F32), -1) is None  # a per-row curvature
    assert R._row_blocks((x.t(), x.t()), (1.0, F32), -1) is None  # not contiguous
    assert R._row_blocks((x, x), (1.0, F32), 0) is None  # reduced over another axis
    assert R._row_blocks((x[:4], x[:4]), (1.0, F32), -1) is None  # one block of rows
    monkeypatch.setattr(R, "_intra_op_threads", lambda: 1)
    assert R._row_blocks((x, x), (1.0, F32), -1) is None  # one thread: no parallel region to avoid

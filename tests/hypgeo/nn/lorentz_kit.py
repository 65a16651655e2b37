"""Shared checks of the tests of the hyperboloid's layers (test_lorentz_*): points up to a given hyperbolic radius,
the on-the-sheet contract, errors measured in the tangent space at the origin (a helper module, not a test
module)."""

from __future__ import annotations

import math

import torch

from hypgeo import lorentz
from tests.hypgeo.strategies import directions


def far_lorentz(shape: tuple[int, ...], max_r: float, *, seed: int = 0, c: float = 1.0, dtype=torch.float32):
    """Lorentz points ``shape = (..., D + 1)`` at hyperbolic radii uniform in ``[0, max_r]``, a quarter of the rows
    exactly at ``max_r``: space part :math:`\\sinh(\\sqrt c r) u / \\sqrt c` in float64 rounded to ``dtype``, the
    time coordinate from the rounded space part."""
    g = torch.Generator().manual_seed(seed)
    r = torch.rand(*shape[:-1], 1, generator=g, dtype=torch.float64) * max_r
    r = torch.where(torch.rand(r.shape, generator=g, dtype=torch.float64) < 0.25, max_r, r)
    u = directions((*shape[:-1], shape[-1] - 1), seed + 1, torch.float64)
    return lorentz.from_space((torch.sinh(math.sqrt(c) * r) / math.sqrt(c) * u).to(dtype), c=c)


def on_sheet_gap(y: torch.Tensor, c: float = 1.0) -> float:
    """Largest ``|<y, y>_L + 1/c| / y_0^2`` over the rows of ``y`` (float64 arithmetic on the rounded values)."""
    y = y.detach().double()
    inner = (y[..., 1:] ** 2).sum(-1) - y[..., 0] ** 2
    return float(((inner + 1.0 / c).abs() / y[..., 0] ** 2).max())


def assert_on_sheet(y: torch.Tensor, c: float = 1.0) -> None:
    """Every row finite, on the upper sheet, with ``|<y, y>_L + 1/c| <= (2 eps(dtype) + (D + 2) eps64) y_0^2``:
    the time coordinate is the float64 one of the rounded space part (within an ulp), rounded once (so ``y_0^2``
    within 2 eps), and the check's own float64 squares and sum of ``D + 1`` terms round by at most
    ``(D + 2) eps64 y_0^2`` (which matters for float64 outputs only)."""
    assert torch.isfinite(y).all(), "non-finite output"
    assert bool((y[..., 0] > 0).all()), "a point off the upper sheet"
    bound = 2 * torch.finfo(y.dtype).eps + (y.shape[-1] + 1) * torch.finfo(torch.float64).eps
    assert on_sheet_gap(y, c) <= bound, (on_sheet_gap(y, c), bound)


def tangent_error(y: torch.Tensor, ref: torch.Tensor, c: float = 1.0) -> float:
    """Largest error of ``y`` against ``ref`` in the tangent space at the origin, relative to
    ``max(|log0 ref|, 1)``."""
    ty, tr = lorentz.logmap0(y.detach().double(), c=c), lorentz.logmap0(ref.detach().double(), c=c)
    return float(((ty - tr).norm(dim=-1) / tr.norm(dim=-1).clamp_min(1.0)).max())


def logit_error(y: torch.Tensor, ref: torch.Tensor) -> float:
    """Largest error of logits relative to ``max(|ref|, 1)``."""
    y, ref = y.detach().double(), ref.detach().double()
    return float(((y - ref).abs() / ref.abs().clamp_min(1.0)).max())

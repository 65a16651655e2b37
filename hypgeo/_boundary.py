"""The boundary of the ball: the floored gap ``1 - c|x|^2`` of an input, the factor that moves a result of known
gap back onto the default boundary, and :func:`clamp_inside_`, the last step of every op that returns a point
(the boundary itself: :func:`hypgeo._limits.boundary_margin`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from hypgeo._limits import ONE_PASS_SHRINK, TINY, boundary_margin, gap_floor, min_gap
from hypgeo._norms import eager_norm64
from hypgeo._ratios import capped_ratio
from hypgeo._tracing import plain_autograd

if TYPE_CHECKING:  # an annotation only: hypgeo._numerics imports this module's names
    from hypgeo._numerics import Float64Curvature

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported


def gap(sq_norm: Tensor, cv: Float64Curvature, dtype: torch.dtype) -> Tensor:
    """The gap ``1 - c|x|^2`` (float64) from a float64 squared norm, floored at :func:`gap_floor` so that points
    on or outside the sphere give finite results. ``2 / gap`` is the conformal factor ``lambda_x``."""
    return torch.clamp_min(1.0 - cv.c * sq_norm, gap_floor(dtype))


def input_gap(x: Tensor, sq_norm: Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> Tensor:
    """:func:`gap` of the input ``x`` from its float64 squared norm, NaN on the rows of ``x`` that hold an infinite
    coordinate (:func:`gap` floors the ``-inf`` of such a row to a finite number, as for a finite point far
    outside the ball): the ops whose result is a per-row function of the gap alone (``conformal_factor``,
    ``inner``, ``norm``, ``transp0``) then propagate the infinity as NaN, row by row, and finite points anywhere
    keep finite results.

    Below float64 the float64 squared norm of a finite row is finite (at most ``D (3.4e38)^2``), so ``inf`` there
    means an infinite coordinate: one per-row test. A finite float64 row of norm beyond ``1.3e154`` has an
    infinite float64 square too; for float64 inputs, the rows of infinite squared norm (only where there are any,
    a host read; traced programs and meta tensors: every row) are checked coordinate by coordinate."""
    g = gap(sq_norm, cv, dtype)
    bad = torch.isinf(sq_norm)
    if x.dtype == torch.float64:
        if plain_autograd(x) or x.is_meta:
            bad = bad & torch.isinf(x).any(dim=dim, keepdim=True)
        elif bool(bad.any()):
            bad = bad & torch.isinf(x.detach()).any(dim=dim, keepdim=True)
        else:
            return g
    return torch.where(bad, torch.nan, g)


def boundary_scale(g: Tensor, dtype: torch.dtype) -> Tensor:
    """Factor ``<= 1`` that moves a point of gap ``g = 1 - c|y|^2`` (float64) back onto the default boundary
    when it lies beyond it: ``sqrt((1 - min_gap) / max(1 - g, 1 - min_gap))``; exactly 1 inside."""
    inner = 1.0 - min_gap(dtype)
    return capped_ratio(inner, 1.0 - g)


#: Passes of :func:`clamp_inside_` before it gives up (pass ``i > 0`` shrinks the offending rows by at least
#: ``1 - 2^(i-2) eps``; one to three passes suffice, see its docstring).
_INSIDE_PASSES = 10


def clamp_inside_(y: Tensor, sqrt_c: float | Tensor, m: float | Tensor, dim: int = -1) -> Tensor:
    r"""The last step of every op that returns a point: rows of ``y`` whose *rounded* coordinates have
    ``sqrt(c)|y| > m`` (measured in float64, exactly as :func:`hypgeo.poincare.project` measures) are scaled
    radially back to at most ``m``; every other row is left bit for bit. In place (the result is ``y``), except
    when ``y`` requires grad: then a new tensor with the corrected values, whose gradient is that of multiplying
    each corrected row by its (constant) factor.

    Why it is needed: the per-row factors of the ops are computed so that the exact result lies inside the
    boundary, but forming ``a x + b y`` in the input dtype rounds each coordinate, and where the two terms nearly
    cancel the rounded point can land a few float steps beyond ``m``. A row beyond ``m`` is multiplied by
    ``m / |y|``, then re-measured and, while still beyond ``m`` (the factor may round to 1, and the float64 norm
    itself rounds by a few ulps in float64), by ``min(m / |y|, 1 - eps/2)``, ``min(m / |y|, 1 - eps)``, ...: one
    to three passes in practice, so a corrected point loses at most a few float steps of range (near the float32
    boundary one float step of a coordinate is already 0.3 units of hyperbolic radius). Only the offending rows
    are gathered and re-measured, so the common case costs one float64 norm pass. ``y`` must be a fresh buffer
    owned by the caller. Where :func:`plain_autograd` holds (and on the meta device) a single pass is written out of
    place, without the data-dependent test.
    """
    eps = boundary_margin(y.dtype)
    if plain_autograd(y, sqrt_c, m) or y.is_meta:  # one pass, no data-dependent test
        with torch.no_grad():
            n = sqrt_c * torch.linalg.vector_norm(y.detach(), dim=dim, keepdim=True, dtype=torch.float64)
            f = torch.where(n > m, (m / torch.clamp_min(n, TINY)) * ONE_PASS_SHRINK[y.dtype], 1.0).to(y.dtype)
        return y * f if not y.is_meta else y.mul_(f)
    with torch.no_grad():
        n = sqrt_c * eager_norm64(y.detach(), dim)
        bad = n > m
        if not bool(bad.any()):
            return y
        # only the offending rows from here on (a gather, a few passes over them, a scatter)
        rows = bad.expand(n.shape).movedim(dim, -1)[..., 0] if n.dim() else bad
        yl = y.detach().movedim(dim, -1)
        sub = yl[rows]
        sc = torch.broadcast_to(torch.as_tensor(sqrt_c, dtype=torch.float64, device=y.device), n.shape)
        sc = sc.movedim(dim, -1)[..., 0][rows].unsqueeze(-1)
        mm = torch.broadcast_to(torch.as_tensor(m, dtype=torch.float64, device=y.device), n.shape)
        mm = mm.movedim(dim, -1)[..., 0][rows].unsqueeze(-1)
        for i in range(_INSIDE_PASSES):
            nn_ = sc * torch.linalg.vector_norm(sub, dim=-1, keepdim=True, dtype=torch.float64)
            still = nn_ > mm
            if not bool(still.any()):
                break
            ratio = mm / torch.clamp_min(nn_, TINY)
            if i > 0:  # m/n rounded to 1 in the dtype: force a step, 1 - eps/2, 1 - eps, ... (representable)
                ratio = torch.clamp_max(ratio, 1.0 - eps * 2.0 ** (i - 2))
            sub = sub * torch.where(still, ratio, 1.0).to(y.dtype)
        else:
            raise RuntimeError(f"clamp_inside_: a point of norm {nn_.max().item()!r} could not be moved inside m={m!r}")
    if y.requires_grad:
        # values: exactly the corrected rows; gradient: that of multiplying each row by its (constant) factor
        with torch.no_grad():
            f = torch.ones(n.shape, dtype=y.dtype, device=y.device)
            scale = torch.linalg.vector_norm(sub, dim=-1, keepdim=True, dtype=torch.float64) / torch.clamp_min(
                torch.linalg.vector_norm(yl[rows], dim=-1, keepdim=True, dtype=torch.float64), TINY
            )
            f.movedim(dim, -1)[rows] = scale.to(y.dtype)
            vals = y.detach().clone()
            vals.movedim(dim, -1)[rows] = sub
        z = y * f
        return vals + (z - z.detach())  # z - z.detach() is exactly 0: the values stay vals
    y.movedim(dim, -1)[rows] = sub
    return y

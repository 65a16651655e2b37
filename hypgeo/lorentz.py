r"""Conversions between the Poincare ball and the Lorentz (hyperboloid) and Klein models.

All three models describe the same hyperbolic space of curvature :math:`-c` (``c > 0``):

* Poincare ball :math:`\mathbb{D}^n_c = \{x \in \mathbb{R}^n : c\|x\|^2 < 1\}`;
* Lorentz model (upper sheet of the hyperboloid)
  :math:`\mathbb{L}^n_c = \{y \in \mathbb{R}^{n+1} : \langle y, y\rangle_L = -1/c,\ y_0 > 0\}` with the Minkowski
  product :math:`\langle u, v\rangle_L = -u_0 v_0 + \sum_{i \ge 1} u_i v_i`; the time coordinate :math:`y_0` comes
  first along ``dim``;
* Klein (Beltrami-Klein) ball :math:`\mathbb{K}^n_c = \{k \in \mathbb{R}^n : c\|k\|^2 < 1\}`, where geodesics are
  straight chords.

Shapes: a Poincare or Klein point is ``(..., D)``, a Lorentz point ``(..., D + 1)`` (along ``dim``).

Numerics: every map below divides by a factor that vanishes at the boundary (:math:`1 - c\|x\|^2` or
:math:`1 - c\|k\|^2`). The squared norm and that factor are computed in float64 whatever the input dtype, so a
float32 point close to the boundary keeps the digits its coordinates actually carry; the result is cast back to the
input dtype. Float32 Klein coordinates crowd towards the boundary twice as fast as Poincare ones
(:math:`1 - \sqrt{c}\|k\| \approx (1 - \sqrt{c}\|x\|)^2 / 2`), so a float32 Klein point cannot be farther than
about 8.7 from the origin; convert in float64 when radii beyond that matter.

Validation: inputs are checked (curvature finite and positive, Poincare/Klein points strictly inside the ball,
Lorentz points on the upper sheet) and a ``ValueError`` names the offending value. The checks read tensor values,
so they synchronise with the device; these conversions are meant for model boundaries, not inner loops.
"""

from __future__ import annotations

import torch

from hypgeo._boundary import clamp_inside_
from hypgeo._limits import TINY, boundary_margin, inside_ball
from hypgeo._norms import sq_norm64
from hypgeo._numerics import Float64Curvature, as_curvature

__all__ = [
    "poincare_to_lorentz",
    "lorentz_to_poincare",
    "poincare_to_klein",
    "klein_to_poincare",
    "lorentz_inner",
    "lorentz_dist",
]


def _check_inside(sq_norm: torch.Tensor, cv: Float64Curvature, what: str) -> torch.Tensor:
    """Return ``c * |x|^2`` (float64) from a float64 squared norm; raise if a point is not inside the open ball
    (:func:`hypgeo._limits.inside_ball` with no slack, on the square ``c|x|^2`` whose gap the maps divide by)."""
    cx2 = cv.c * sq_norm
    bad = ~inside_ball(cx2.detach())
    if bool(bad.any()):
        c_all = torch.as_tensor(cv.c, dtype=torch.float64).detach().expand_as(cx2)
        c_val = c_all[bad].flatten()[0].item()
        norm = (cx2.detach()[bad].flatten()[0] / c_val).sqrt().item()
        hint = "; project it first (hypgeo.poincare.project)" if what == "Poincare" else ""
        raise ValueError(
            f"{what} point has norm {norm!r}, outside the open ball of radius 1/sqrt(c) = {c_val ** -0.5!r}{hint}"
        )
    return cx2


def _to_ball(y64: torch.Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> torch.Tensor:
    """Round a float64 ball point to ``dtype``, then move rows the rounding put beyond the default boundary
    ``sqrt(c)|x| <= 1 - eps(dtype)`` back inside (:func:`hypgeo._boundary.clamp_inside_`; a constant for autograd)."""
    sc = cv.sqrt_c.detach() if isinstance(cv.sqrt_c, torch.Tensor) else cv.sqrt_c
    return clamp_inside_(y64.to(dtype), sc, 1.0 - boundary_margin(dtype), dim)  # y64 is a fresh buffer either way


def poincare_to_lorentz(x: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Map a Poincare-ball point to the hyperboloid.

    .. math::
        y_0 = \frac{1}{\sqrt{c}} \frac{1 + c\|x\|^2}{1 - c\|x\|^2}, \qquad
        y_{1:} = \frac{2x}{1 - c\|x\|^2}

    (the inverse of the stereographic projection from :math:`(-1/\sqrt{c}, 0, \dots, 0)`).

    Args:
        x: ``(..., D)`` points with ``c|x|^2 < 1``.
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D + 1)`` points on the upper sheet, time coordinate first along ``dim``.

    Raises:
        ValueError: ``c`` not finite or <= 0, or a point on or outside the boundary.
    """
    cv = as_curvature(c)
    cx2 = _check_inside(sq_norm64(x, dim), cv, "Poincare")
    gap = 1.0 - cx2
    time = (1.0 + cx2) / (gap * cv.sqrt_c)
    space = 2.0 * x.double() / gap
    return torch.cat([time.expand_as(space.narrow(dim, 0, 1)), space], dim=dim).to(x.dtype)


def lorentz_to_poincare(y: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Map a hyperboloid point to the Poincare ball (stereographic projection).

    .. math::
        x = \frac{y_{1:}}{1 + \sqrt{c}\, y_0}, \qquad y_0 = \sqrt{1/c + \|y_{1:}\|^2}

    The time coordinate is recomputed from the space coordinates with the constraint
    :math:`\langle y, y\rangle_L = -1/c`, so a point a rounding error off the sheet is first moved onto it along
    the time axis; the result satisfies :math:`\sqrt{c}\|x\| < 1` before rounding, and the rounded result lies inside
    the default boundary of the dtype (:func:`hypgeo._boundary.clamp_inside_`).

    Args:
        y: ``(..., D + 1)`` points on the upper sheet (``y_0 > 0``), time coordinate first along ``dim``.
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D)`` Poincare-ball points.

    Raises:
        ValueError: ``c`` not finite or <= 0, fewer than 2 coordinates, or a point with ``y_0 <= 0`` (lower sheet)
            or non-finite coordinates.
    """
    cv = as_curvature(c)
    if y.size(dim) < 2:
        raise ValueError(f"a Lorentz point needs at least 2 coordinates along dim={dim}, got shape {tuple(y.shape)}")
    time = y.narrow(dim, 0, 1).detach()
    bad = ~(time > 0) | ~torch.isfinite(y.detach()).all(dim=dim, keepdim=True)
    if bool(bad.any()):
        raise ValueError(
            f"Lorentz point has time coordinate {time[bad].flatten()[0].item()!r} (or non-finite coordinates); "
            "only the upper sheet y_0 > 0 is a model of hyperbolic space"
        )
    space = y.narrow(dim, 1, y.size(dim) - 1).double()
    cs2 = cv.c * (space * space).sum(dim=dim, keepdim=True)
    # 1 + sqrt(c) y_0 with y_0 from the constraint: sqrt(c) y_0 = sqrt(1 + c |y_space|^2).
    return _to_ball(space / (1.0 + torch.sqrt(1.0 + cs2)), cv, y.dtype, dim)


def poincare_to_klein(x: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Map a Poincare-ball point to the Klein ball.

    .. math::
        k = \frac{2x}{1 + c\|x\|^2}

    Args:
        x: ``(..., D)`` points with ``c|x|^2 < 1``.
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D)`` Klein points (float32 results beyond radius about 8.7 round onto the boundary).

    Raises:
        ValueError: ``c`` not finite or <= 0, or a point on or outside the boundary.
    """
    cv = as_curvature(c)
    cx2 = _check_inside(sq_norm64(x, dim), cv, "Poincare")
    return (2.0 * x.double() / (1.0 + cx2)).to(x.dtype)


def klein_to_poincare(k: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Map a Klein-ball point to the Poincare ball.

    .. math::
        x = \frac{k}{1 + \sqrt{1 - c\|k\|^2}}

    Args:
        k: ``(..., D)`` points with ``c|k|^2 < 1``.
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D)`` Poincare-ball points, inside the default boundary of the dtype after rounding.

    Raises:
        ValueError: ``c`` not finite or <= 0, or a point on or outside the boundary.
    """
    cv = as_curvature(c)
    ck2 = _check_inside(sq_norm64(k, dim), cv, "Klein")
    return _to_ball(k.double() / (1.0 + torch.sqrt(1.0 - ck2)), cv, k.dtype, dim)


def lorentz_inner(u: torch.Tensor, v: torch.Tensor, *, dim: int = -1, keepdim: bool = False) -> torch.Tensor:
    r"""Minkowski inner product :math:`\langle u, v\rangle_L = -u_0 v_0 + \sum_{i \ge 1} u_i v_i`.

    Args:
        u: ``(..., D + 1)`` vector, time coordinate first along ``dim``.
        v: ``(..., D + 1)`` vector broadcastable with ``u``, same layout.
        dim: the coordinate dimension.
        keepdim: keep ``dim`` (with size 1) in the result.

    Returns:
        ``(...)`` (or ``(..., 1)`` with ``keepdim``), accumulated in float64 and cast to the inputs' dtype.
    """
    uv = u.double() * v.double()
    n = uv.size(dim)
    res = uv.narrow(dim, 1, n - 1).sum(dim=dim, keepdim=True) - uv.narrow(dim, 0, 1)
    res = res.to(torch.promote_types(u.dtype, v.dtype))
    return res if keepdim else res.squeeze(dim)


def lorentz_dist(
    x: torch.Tensor, y: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1, keepdim: bool = False
) -> torch.Tensor:
    r"""Geodesic distance on the hyperboloid.

    The textbook form :math:`d = \operatorname{arcosh}(-c\langle x, y\rangle_L)/\sqrt{c}` loses every digit for
    nearby points (arcosh is ill-conditioned at 1). Since
    :math:`\langle x - y, x - y\rangle_L = -2/c - 2\langle x, y\rangle_L = \tfrac{4}{c}\sinh^2(\sqrt{c}\, d / 2)`,
    the same distance is

    .. math::
        d(x, y) = \frac{2}{\sqrt{c}} \operatorname{arsinh}\Big(\frac{\sqrt{c}}{2}
        \sqrt{\max(\langle x - y, x - y\rangle_L, 0)}\Big),

    which is accurate at small distances and agrees with the arcosh form at large ones. Computed in float64;
    the gradient at ``x = y`` is 0.

    Args:
        x: ``(..., D + 1)`` point on the upper sheet, time coordinate first along ``dim``.
        y: ``(..., D + 1)`` point broadcastable with ``x``, same layout.
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.
        keepdim: keep ``dim`` (with size 1) in the result.

    Returns:
        ``(...)`` distances (``(..., 1)`` with ``keepdim``) in the promoted dtype of ``x`` and ``y``.

    Raises:
        ValueError: ``c`` not finite or <= 0.
    """
    cv = as_curvature(c)
    diff = x.double() - y.double()
    # Floored (not at 0) so that the gradient at x = y is 0 rather than NaN; rounding can make q slightly < 0.
    q = lorentz_inner(diff, diff, dim=dim, keepdim=True).clamp_min(TINY * TINY)
    d = (2.0 / cv.sqrt_c) * torch.asinh(0.5 * cv.sqrt_c * q.sqrt())
    d = d.to(torch.promote_types(x.dtype, y.dtype))
    return d if keepdim else d.squeeze(dim)

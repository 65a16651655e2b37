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

**Which point a Lorentz tensor stands for.** A float tensor rarely satisfies :math:`\langle y, y\rangle_L = -1/c`
exactly, so "the point" needs a rule, and here it is: a tensor ``y`` stands for the point of the upper sheet whose
*space part* is :math:`y_{1:}`, with the time coordinate :math:`y_0 = \sqrt{1/c + \|y_{1:}\|^2}` recomputed in
float64 wherever an op needs it; the given :math:`y_0` is not read (:func:`lorentz_to_poincare`, :func:`dist`,
:func:`dist0`, :func:`logmap0`). Every point an op returns has its space part computed first and its time
coordinate computed from the *rounded* space part, so it lies on the hyperboloid to the rounding of its own time
coordinate (:func:`project` applies the rule to any tensor). A tangent vector at the origin
:math:`o = (1/\sqrt{c}, 0, \dots, 0)` has :math:`v_0 = 0`; :func:`expmap0` reads only :math:`v_{1:}`.

**Distances without cancellation.** In hyperbolic polar coordinates (:math:`\sqrt{c}\,\|y_{1:}\| = \sinh r`,
direction :math:`u`), :math:`\cosh(\sqrt{c} d) = \cosh r_x \cosh r_y - \sinh r_x \sinh r_y \cos\theta`, i.e.

.. math::
    \sinh^2\frac{\sqrt{c}\, d}{2} = \sinh^2\frac{r_x - r_y}{2} + \sinh r_x \sinh r_y \sin^2\frac{\theta}{2},

a sum of two non-negative terms: nothing cancels, whatever the radius. Both are computed from the exact difference
:math:`\Delta = x_{1:} - y_{1:}` (exact in float64 for float32 inputs): :math:`\sinh(r_x - r_y) = \sqrt{c}\,
\langle \Delta, \Sigma\rangle / (\|x_{1:}\| \sqrt{c} y_0 + \|y_{1:}\| \sqrt{c} x_0)` with
:math:`\Sigma = x_{1:} + y_{1:}`, and :math:`2 \sin(\theta/2) = \|u_x - u_y\|` with
:math:`u_x - u_y = (\Delta \|y_{1:}\| - y_{1:} \delta) / (\|x_{1:}\| \|y_{1:}\|)`,
:math:`\delta = \|x_{1:}\| - \|y_{1:}\| = \langle \Delta, \Sigma\rangle / (\|x_{1:}\| + \|y_{1:}\|)`
(for nearby points; when :math:`\|\Delta\|` exceeds the smaller norm, from the unit vectors directly).
The textbook :math:`\operatorname{arcosh}(-c \langle x, y\rangle_L)` (and the chord form
:math:`\langle x - y, x - y\rangle_L`) subtracts products of size :math:`e^{2r}` to get one of size
:math:`d^2`: in float64 it keeps no digit of a distance of 1e-3 at radius 15. What the float64 arithmetic of the
polar form still rounds: for float32 inputs (whose differences are exact in float64) the radial component of
:math:`u_x - u_y`, which enters squared, so the relative error stays below :math:`\varepsilon_{32} +
\varepsilon_{64}^2 e^{2r}` (1.02 float32 epsilons to radius 26, 1e-5 to radius 30); for float64 inputs the
rounding of :math:`\Delta` itself, which enters linearly, about :math:`\varepsilon_{64} e^{r}` (1e-5 to radius
21 by the tested bound). The bounds and the inputs they were tested on are in tests/hypgeo/test_lorentz_ops.py.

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
from hypgeo._limits import LORENTZ_SPACE_MAX64, boundary_margin, inside_ball, largest
from hypgeo._norms import plain_norm64, sq_norm64
from hypgeo._numerics import Float64Curvature, as_curvature

__all__ = [
    "poincare_to_lorentz",
    "lorentz_to_poincare",
    "poincare_to_klein",
    "klein_to_poincare",
    "lorentz_inner",
    "project",
    "dist",
    "dist0",
    "cdist",
    "expmap0",
    "logmap0",
    "transp0",
    "transp0back",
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


def _norm64(x: torch.Tensor, dim: int, source: torch.dtype | None = None) -> torch.Tensor:
    """Euclidean norm over ``dim`` in float64, ``(..., 1)``; 0 at 0, with first and second derivatives 0 there
    (:func:`hypgeo._norms.plain_norm64`). ``source`` is the dtype the values came from (default ``x.dtype``): a
    float64 row is scaled by its largest coordinate first (``m |x / m|``, ``m`` a constant for autograd), so rows
    beyond ``1e154`` (whose squares overflow) and below ``1e-154`` (whose squares underflow) keep their norm;
    values from a narrower dtype (squares between 1e-90 and 1e77) need no scaling."""
    if (source or x.dtype) != torch.float64:
        return plain_norm64(x, dim)
    m = x.detach().abs().amax(dim=dim, keepdim=True)
    m = torch.where(m > 0, m, torch.ones_like(m))
    return m * plain_norm64(x / m, dim)


def _space(y: torch.Tensor, dim: int) -> torch.Tensor:
    """The space part ``y[1:]`` along ``dim``; a Lorentz tensor needs at least 2 coordinates."""
    if y.dim() == 0 or y.size(dim) < 2:
        raise ValueError(f"a Lorentz point needs at least 2 coordinates along dim={dim}, got shape {tuple(y.shape)}")
    return y.narrow(dim, 1, y.size(dim) - 1)


def _with_time(space: torch.Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> torch.Tensor:
    r"""The point of float64 space part ``space``: the space part rounded to ``dtype`` first, then
    :math:`y_0 = \operatorname{hypot}(1/\sqrt{c}, \|y_{1:}\|)` of the *rounded* space part (float64, then rounded),
    so the point is on the hyperboloid to the rounding of :math:`y_0`."""
    rounded = space.to(dtype)
    time = torch.hypot(1.0 / cv.sqrt_c * torch.ones_like(rounded.narrow(dim, 0, 1), dtype=torch.float64),
                       _norm64(rounded, dim))
    return torch.cat([time.to(dtype), rounded], dim=dim)


def _ratio_near_zero(z: torch.Tensor, fn, series_z2: float) -> torch.Tensor:
    """``fn(z) / z`` for ``z >= 0`` (float64), with the series ``1 + series_z2 z^2`` below ``z = 1e-4`` (its next
    term is below 1e-17) so that 0 gives 1 and the gradient there is 0, not NaN."""
    small = z < 1e-4
    safe = torch.where(small, torch.ones_like(z), z)
    return torch.where(small, 1.0 + series_z2 * z * z, fn(safe) / safe)


def project(y: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""The point ``y`` stands for (module docstring): the space part kept, the time coordinate recomputed,
    :math:`y_0 = \sqrt{1/c + \|y_{1:}\|^2}` (float64, from the space part as given).

    Args:
        y: ``(..., D + 1)`` tensor, time coordinate first along ``dim`` (its value is not read).
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D + 1)`` in ``y``'s dtype, on the hyperboloid to the rounding of its time coordinate.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    return _with_time(_space(y, dim).double(), cv, y.dtype, dim)


def dist0(y: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1, keepdim: bool = False) -> torch.Tensor:
    r"""Distance from the origin :math:`o = (1/\sqrt{c}, 0, \dots, 0)`:
    :math:`d(o, y) = \operatorname{arsinh}(\sqrt{c}\,\|y_{1:}\|) / \sqrt{c}` (from :math:`\sqrt{c}\, y_0 = \cosh
    (\sqrt{c} d)`, :math:`\sqrt{c}\,\|y_{1:}\| = \sinh(\sqrt{c} d)`), float64, of the space part only.

    Args:
        y: ``(..., D + 1)`` point, time coordinate first along ``dim`` (not read).
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.
        keepdim: keep ``dim`` (with size 1) in the result.

    Returns:
        ``(...)`` distances (``(..., 1)`` with ``keepdim``) in ``y``'s dtype; gradient 0 at the origin.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    d = torch.asinh(cv.sqrt_c * _norm64(_space(y, dim), dim)) / cv.sqrt_c
    d = d.to(y.dtype)
    return d if keepdim else d.squeeze(dim)


def dist(
    x: torch.Tensor, y: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1, keepdim: bool = False
) -> torch.Tensor:
    r"""Geodesic distance on the hyperboloid, by the polar form of the module docstring:

    .. math::
        d(x, y) = \frac{2}{\sqrt{c}} \operatorname{arsinh}\sqrt{\frac{S^2}{2\,(1 + \sqrt{1 + S^2})}
        + \frac{c\, \|\Delta \|y_{1:}\| - y_{1:} \delta\|^2}{4 \|x_{1:}\| \|y_{1:}\|}},
        \qquad S = \sinh(r_x - r_y) = \frac{\sqrt{c}\, \langle \Delta, \Sigma\rangle}
        {\|x_{1:}\| \sqrt{c} y_0 + \|y_{1:}\| \sqrt{c} x_0},

    (:math:`\Delta = x_{1:} - y_{1:}`, :math:`\Sigma = x_{1:} + y_{1:}`, :math:`\delta = \langle \Delta,
    \Sigma\rangle / (\|x_{1:}\| + \|y_{1:}\|)`, time coordinates recomputed from the space parts), in float64. The
    first term is :math:`\sinh^2((r_x - r_y)/2)` and the second :math:`\sinh r_x \sinh r_y \sin^2(\theta/2)` (0
    when either point is the origin); neither cancels, so nearby points far from the origin keep their digits
    (measured accuracy: tests/hypgeo/test_lorentz_ops.py). Derivation: the hyperbolic law of cosines in the
    triangle :math:`(o, x, y)` with :math:`\cosh r_x \cosh r_y - \sinh r_x \sinh r_y = \cosh(r_x - r_y)` and
    :math:`\cosh a - 1 = 2 \sinh^2(a/2)`; :math:`S = \sinh r_x \cosh r_y - \cosh r_x \sinh r_y` is written
    over its conjugate, so the radii are never subtracted.

    Args:
        x: ``(..., D + 1)`` point, time coordinate first along ``dim`` (not read).
        y: ``(..., D + 1)`` point broadcastable with ``x``, same layout.
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.
        keepdim: keep ``dim`` (with size 1) in the result.

    Returns:
        ``(...)`` distances (``(..., 1)`` with ``keepdim``) in the promoted dtype of ``x`` and ``y``; exactly 0 with
        gradient 0 at ``x = y``.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    xs, ys = _space(x, dim).double(), _space(y, dim).double()
    nx, ny = _norm64(xs, dim, x.dtype), _norm64(ys, dim, y.dtype)
    one = torch.ones((), dtype=torch.float64, device=xs.device)
    sx0, sy0 = torch.hypot(one, cv.sqrt_c * nx), torch.hypot(one, cv.sqrt_c * ny)  # sqrt(c) x_0, sqrt(c) y_0
    delta_s = xs - ys
    dot = torch.sum(delta_s * (xs + ys), dim=dim, keepdim=True)  # |x_s|^2 - |y_s|^2 without the subtraction
    den = nx * sy0 + ny * sx0
    s = cv.sqrt_c * dot / torch.where(den > 0, den, one)
    radial = s * s / (2.0 * (1.0 + torch.sqrt(1.0 + s * s)))
    both = nx * ny > 0
    norm_sum = nx + ny
    delta_norm = dot / torch.where(norm_sum > 0, norm_sum, one)
    # sinh r_x sinh r_y sin^2(theta / 2) = c |x_s| |y_s| |u_x - u_y|^2 / 4, with u_x - u_y in one of two forms:
    # from the difference (its rounding, ~ eps |delta| / |x_s| along y_s, is squared away: the form for nearby
    # points), or from the unit vectors (rounding ~ eps: the form when a point is much nearer the origin than the
    # two are to each other). Each form sees only its own rows, so the other's overflow cannot reach a gradient.
    near = both & (_norm64(delta_s, dim, torch.promote_types(x.dtype, y.dtype)) <= torch.minimum(nx, ny))
    far = both & ~near
    w = torch.where(near, delta_s - ys * (delta_norm / torch.where(near, ny, one)), 0.0)  # (u_x - u_y) |x_s|
    ratio = torch.where(near, ny / torch.where(near, nx, one), 0.0)
    du = torch.where(far, xs / torch.where(far, nx, one) - ys / torch.where(far, ny, one), 0.0)
    prod = torch.where(far, nx * ny, 0.0)
    angular = (cv.c / 4.0) * (torch.sum(w * w, dim=dim, keepdim=True) * ratio
                              + prod * torch.sum(du * du, dim=dim, keepdim=True))
    half = radial + angular  # sinh^2(sqrt(c) d / 2)
    pos = half > 0
    d = torch.where(pos, (2.0 / cv.sqrt_c) * torch.asinh(torch.sqrt(torch.where(pos, half, one))), 0.0)
    d = d.to(torch.promote_types(x.dtype, y.dtype))
    return d if keepdim else d.squeeze(dim)


def expmap0(v: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Exponential map at the origin :math:`o = (1/\sqrt{c}, 0, \dots, 0)` of a tangent vector
    :math:`v = (0, v_{1:})`:

    .. math::
        \exp_o(v) = \Big(\frac{\cosh(\sqrt{c}\,\|v_{1:}\|)}{\sqrt{c}}, \quad
        \frac{\sinh(\sqrt{c}\,\|v_{1:}\|)}{\sqrt{c}\,\|v_{1:}\|}\, v_{1:}\Big)

    (e.g. Nickel & Kiela, ICML 2018, eq. 9 at the origin), the space part in float64 (``sinh(z)/z`` by its series
    near 0), the time coordinate from the rounded space part. Steps are capped at the radius
    :math:`\operatorname{arcosh}(\sqrt{c}\, M / 2) / \sqrt{c}` (``M`` the dtype's largest float), beyond which the
    time coordinate would overflow (for float64, at the radius where the space part's norm reaches
    :data:`hypgeo._limits.LORENTZ_SPACE_MAX64`, 1e150, so that :func:`dist` of the results stays finite): a longer
    step returns the point at that radius in its direction (gradient 0 along the step beyond it).

    Args:
        v: ``(..., D + 1)`` tangent vector at the origin, time coordinate first along ``dim`` (not read: it is 0).
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D + 1)`` point in ``v``'s dtype, finite for every finite ``v``.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    vs = _space(v, dim).double()
    m = vs.detach().abs().amax(dim=dim, keepdim=True)
    m = torch.where(m > 0, m, torch.ones_like(m))
    scaled_norm = plain_norm64(vs / m, dim)  # |v_s| / m, finite even where |v_s| overflows
    z = cv.sqrt_c * m * scaled_norm
    # the time coordinate finite in the dtype; float64 space parts at most LORENTZ_SPACE_MAX64 (dist stays finite)
    z_max = torch.acosh(torch.clamp(torch.as_tensor(cv.sqrt_c * (largest(v.dtype) / 2.0), dtype=torch.float64),
                                    min=1.0))
    if v.dtype == torch.float64:
        z_max = torch.minimum(z_max, torch.asinh(torch.as_tensor(cv.sqrt_c * LORENTZ_SPACE_MAX64,
                                                                  dtype=torch.float64)))
    capped = z > z_max
    unit = vs / m / torch.where(capped, scaled_norm, torch.ones_like(scaled_norm))
    space = torch.where(capped, unit * (torch.sinh(z_max) / cv.sqrt_c),
                        vs * _ratio_near_zero(torch.minimum(z, z_max), torch.sinh, 1.0 / 6.0))
    return _with_time(space, cv, v.dtype, dim)


def logmap0(y: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Logarithmic map at the origin, the inverse of :func:`expmap0`:

    .. math::
        \log_o(y) = \Big(0, \quad \frac{\operatorname{arsinh}(\sqrt{c}\,\|y_{1:}\|)}{\sqrt{c}\,\|y_{1:}\|}\, y_{1:}\Big)

    from the space part alone (no :math:`\operatorname{arcosh}(\sqrt{c}\, y_0)`, which is ill-conditioned near the
    origin), float64, ``arsinh(z)/z`` by its series near 0.

    Args:
        y: ``(..., D + 1)`` point, time coordinate first along ``dim`` (not read).
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D + 1)`` tangent vector at the origin (time coordinate 0) in ``y``'s dtype; its space part's norm
        is :func:`dist0`.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    ys = _space(y, dim).double()
    vs = ys * _ratio_near_zero(cv.sqrt_c * _norm64(ys, dim, y.dtype), torch.asinh, -1.0 / 6.0)
    vs = vs.to(y.dtype)
    return torch.cat([torch.zeros_like(vs.narrow(dim, 0, 1)), vs], dim=dim)



def cdist(x: torch.Tensor, y: torch.Tensor, *, c: float | torch.Tensor = 1.0) -> torch.Tensor:
    r"""All pairwise distances between the rows of ``x: (..., N, D + 1)`` and ``y: (..., M, D + 1)``:
    ``(..., N, M)``, each by :func:`dist` (time coordinates not read; float64 temporaries of ``(..., N, M, D)``).

    Raises:
        ValueError: ``c`` not finite or <= 0, fewer than 2 coordinates, or ``x`` or ``y`` with fewer than 2 dims.
    """
    if x.dim() < 2 or y.dim() < 2:
        raise ValueError(f"cdist takes (..., N, D + 1) and (..., M, D + 1); got shapes {tuple(x.shape)} and "
                         f"{tuple(y.shape)}")
    return dist(x.unsqueeze(-2), y.unsqueeze(-3), c=c)


def _transport_parts(x: torch.Tensor, w: torch.Tensor, cv: Float64Curvature, dim: int) -> tuple:
    r"""The float64 pieces of :func:`transp0` and :func:`transp0back`: the space parts of ``x`` and ``w``,
    :math:`\sqrt{c}\, x_0` recomputed from ``x``'s space part, and :math:`\langle x_{1:}, w_{1:}\rangle`
    (``(..., 1)``)."""
    xs, ws = _space(x, dim).double(), _space(w, dim).double()
    one = torch.ones((), dtype=torch.float64, device=xs.device)
    sx0 = torch.hypot(one, cv.sqrt_c * _norm64(xs, dim, x.dtype))
    return xs, ws, sx0, torch.sum(xs * ws, dim=dim, keepdim=True)


def transp0(x: torch.Tensor, v: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Parallel transport of a tangent vector :math:`v = (0, v_{1:})` at the origin to the point ``x``, along the
    geodesic between them. The transport from :math:`a` to :math:`b` is :math:`v + \frac{c\langle b, v\rangle_L}
    {1 - c\langle a, b\rangle_L} (a + b)` (e.g. Chami et al., NeurIPS 2019, Appendix); from the origin
    :math:`o` it is

    .. math::
        P_{o \to x}(v) = \Big(\sqrt{c}\, \langle x_{1:}, v_{1:}\rangle, \quad
        v_{1:} + \frac{c\, \langle x_{1:}, v_{1:}\rangle}{1 + \sqrt{c}\, x_0}\, x_{1:}\Big),

    sums of products only (nothing cancels), in float64, :math:`x_0` recomputed from the space part.

    Args:
        x: ``(..., D + 1)`` point, time coordinate first along ``dim`` (not read).
        v: ``(..., D + 1)`` tangent vector at the origin, broadcastable with ``x`` (its time coordinate not read: 0).
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D + 1)`` tangent vector at ``x`` in the promoted dtype of ``x`` and ``v``: Minkowski-orthogonal to
        ``x``, of Minkowski norm :math:`\|v_{1:}\|`.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    xs, vs, sx0, xv = _transport_parts(x, v, cv, dim)
    space = vs + (cv.c * xv / (1.0 + sx0)) * xs
    out = torch.cat([(cv.sqrt_c * xv).expand_as(space.narrow(dim, 0, 1)), space], dim=dim)
    return out.to(torch.promote_types(x.dtype, v.dtype))


def transp0back(x: torch.Tensor, u: torch.Tensor, *, c: float | torch.Tensor = 1.0, dim: int = -1) -> torch.Tensor:
    r"""Parallel transport of a tangent vector ``u`` at ``x`` back to the origin, the inverse of :func:`transp0`.
    A tangent vector at ``x`` stands for its space part, with :math:`u_0 = \langle x_{1:}, u_{1:}\rangle / x_0`
    (the tangency :math:`\langle x, u\rangle_L = 0`) recomputed, as a point stands for its space part:

    .. math::
        P_{x \to o}(u) = \Big(0, \quad u_{1:} - \frac{c\, \langle x_{1:}, u_{1:}\rangle}
        {\sqrt{c}\, x_0\, (1 + \sqrt{c}\, x_0)}\, x_{1:}\Big)

    (the transport formula of :func:`transp0` from ``x`` to :math:`o`), in float64.

    Args:
        x: ``(..., D + 1)`` point, time coordinate first along ``dim`` (not read).
        u: ``(..., D + 1)`` tangent vector at ``x``, broadcastable with ``x`` (its time coordinate not read).
        c: curvature magnitude (float or broadcastable tensor, > 0).
        dim: the coordinate dimension.

    Returns:
        ``(..., D + 1)`` tangent vector at the origin (time coordinate 0) in the promoted dtype of ``x`` and ``u``.

    Raises:
        ValueError: ``c`` not finite or <= 0, or fewer than 2 coordinates along ``dim``.
    """
    cv = as_curvature(c)
    xs, us, sx0, xu = _transport_parts(x, u, cv, dim)
    space = us - (cv.c * xu / (sx0 * (1.0 + sx0))) * xs
    out = torch.cat([torch.zeros_like(space.narrow(dim, 0, 1)), space], dim=dim)
    return out.to(torch.promote_types(x.dtype, u.dtype))

r"""Functional gyrovector operations on the Poincare ball of curvature ``-c`` (``c > 0``).

The ball is :math:`\mathbb{D}^n_c = \{x \in \mathbb{R}^n : c\|x\|^2 < 1\}` with metric
:math:`g_x = \lambda_x^2 g^E`, :math:`\lambda_x = 2/(1 - c\|x\|^2)` (Ungar, "A gyrovector space approach to
hyperbolic geometry", 2009; Ganea et al., "Hyperbolic neural networks", NeurIPS 2018, whose equation numbers the
docstrings cite as [HNN eq. n]).

Conventions of every op ``op(x, ..., *, c=1.0, dim=-1)``:

* ``x: (..., D)`` with the vector dimension at ``dim``; inputs broadcast like ordinary torch arithmetic.
* ``c``: a positive number (Python or numpy), or a floating tensor broadcasting against ``(..., 1)``, one
  curvature per row (differentiable). A number that is <= 0 or not finite raises ValueError, and so does a tensor
  of another shape; a tensor's values are checked as :func:`hypgeo._numerics.as_curvature` says (on CPU at once,
  elsewhere without a device synchronisation, not at all in traced or transformed programs).
* Inputs: floating-point tensors with an axis ``dim`` (ValueError naming the input otherwise).
* Composition: plain eager calls run the fast autograd Functions of :mod:`hypgeo._rowwise`; ``torch.compile``,
  ``torch.export``, ``torch.jit.trace``, ``torch.func`` transforms and forward-mode AD run the same formulas as
  plain differentiable ops; second derivatives work everywhere.
* Precision: squared norms and inner products are accumulated in float64 and every per-row scalar (shape
  ``(..., 1)``) is computed in float64, then cast back; ``(..., D)`` tensors stay in the input dtype. See
  :mod:`hypgeo._norms` and :mod:`hypgeo._limits`.
* Boundary policy: every op that returns a point returns it inside the default boundary
  ``sqrt(c)|x| <= 1 - eps(dtype)`` (:func:`hypgeo._limits.max_norm`). Inputs are expected inside the closed
  ball; finite points on or outside the sphere give finite (not NaN/Inf) but meaningless results, as if they sat
  just beyond the last float below the sphere. :func:`project` maps any point into the ball, and can also enforce a
  smaller maximum hyperbolic radius. A row with a NaN or infinite coordinate gives a result row that is not all
  finite, and leaves the other rows as they are.
* Gradients: rows of subnormal coordinates get the gradient of the formula (:func:`hypgeo._norms.norm_grad`).

Not an op, and so not in ``__all__``: ``row_block_size(rows)``, a context manager setting the row blocks in which
the ops evaluate their per-row float64 sections (``benchmarks/row_blocks.py`` measures the blocks against one
piece with it; values and input gradients do not depend on it).
"""

from __future__ import annotations

import contextlib
import functools
import math
from typing import Callable

import torch
from torch import Tensor

from hypgeo._boundary import boundary_scale, clamp_inside_, gap, input_gap
from hypgeo._limits import TINY, boundary_margin, gap_floor, largest, max_radius, min_gap, smallest_normal
from hypgeo._norms import dot64, eager_norm64, norm64, plain_norm64, sq_norm64
from hypgeo._numerics import Float64Curvature, as_curvature, check_vectors, result_dtype, same_size
from hypgeo._ratios import asinh_ratio, capped_ratio, tanh_ratio
from hypgeo._tracing import plain_autograd
from hypgeo._rowwise import (
    RowOp,
    ShiftedRowOp,
    reference_vjp,
    row_block_size,
    rowwise,
    shifted_rowwise,
    shifted_rowwise_reference,
)

__all__ = [
    "mobius_add",
    "mobius_sub",
    "mobius_coadd",
    "mobius_cosub",
    "mobius_pointwise_mul",
    "mobius_scalar_mul",
    "mobius_matvec",
    "gyration",
    "conformal_factor",
    "expmap",
    "logmap",
    "expmap0",
    "logmap0",
    "mobius_fn_apply",
    "mobiusify",
    "dist",
    "dist0",
    "cdist",
    "parallel_transport",
    "transp0",
    "inner",
    "norm",
    "project",
    "geodesic",
    "weighted_midpoint",
    "attention_midpoint",
    "dist2plane",
]

_F64 = torch.float64


def _scalar64(r: float | Tensor) -> float | Tensor:
    """A per-row multiplier (float or tensor broadcasting against ``(..., 1)``) in float64 form."""
    return r.to(_F64) if isinstance(r, Tensor) else float(r)


def _with_scalar(dtype: torch.dtype, r: float | Tensor) -> torch.dtype:
    """torch's promotion of a result of ``dtype`` with the multiplier ``r``: a 0-dim tensor (like a number) never
    raises the precision of a floating result, a tensor with dimensions does (``torch.result_type``'s rule)."""
    if not isinstance(r, Tensor) or r.dim() == 0:
        return dtype
    return torch.promote_types(dtype, r.dtype)


def _bound(cv: Float64Curvature, dtype: torch.dtype) -> tuple:
    """``(sqrt_c, m)`` of the default boundary ``sqrt(c)|x| <= m = 1 - eps(dtype)``, for
    :func:`hypgeo._boundary.clamp_inside_` (detached: the final correction is a constant for the backward)."""
    sc = cv.sqrt_c.detach() if isinstance(cv.sqrt_c, Tensor) else cv.sqrt_c
    return sc, 1.0 - boundary_margin(dtype)


def _inside(y: Tensor, cv: Float64Curvature, dim: int) -> Tensor:
    """``y`` (a fresh tensor) with every row inside the default boundary of its dtype after rounding
    (:func:`hypgeo._boundary.clamp_inside_`); out of place when ``y`` takes part in autograd."""
    if y.requires_grad and not plain_autograd(y, cv.c) and not y.is_meta:
        return clamp_inside_(y.clone(), *_bound(cv, y.dtype), dim) if _any_outside(y, cv, dim) else y
    return clamp_inside_(y, *_bound(cv, y.dtype), dim)


def _any_outside(y: Tensor, cv: Float64Curvature, dim: int) -> bool:
    """Whether some row of ``y`` has ``sqrt(c)|y| > 1 - eps(dtype)`` (float64 norm of the rounded values)."""
    sc, m = _bound(cv, y.dtype)
    with torch.no_grad():
        return bool((sc * norm64(y.detach(), dim) > m).any())


def _bound_of(c: float | Tensor, dtype: torch.dtype) -> tuple:
    """:func:`_bound` from an op's float64 curvature param ``c`` (a float or a float64 tensor)."""
    return _bound(Float64Curvature.of(c.detach() if isinstance(c, Tensor) else c), dtype)


def _finish_inside(out: Tensor, xs: dict, n: dict | None, dim: int, *, c, dtype) -> Tensor:
    """Finishing rule of an op returning points: :func:`hypgeo._boundary.clamp_inside_`."""
    return clamp_inside_(out, *_bound_of(c, dtype), dim)


def _copy_rows_(out: Tensor, src: Tensor, rows: Tensor, dim: int, negate: bool = False) -> None:
    """``out[rows] = src[rows]`` (``-src`` with ``negate``) along the vector axis ``dim``, in place; ``rows`` is a
    per-row boolean ``(..., 1)`` mask broadcasting against ``out``."""
    if not bool(rows.any()):
        return
    row_shape = out.shape[: dim % out.dim()] + (1,) + out.shape[dim % out.dim() + 1 :]
    r = torch.broadcast_to(rows, row_shape).movedim(dim, -1)[..., 0]
    picked = torch.broadcast_to(src, out.shape).movedim(dim, -1)[r].to(out.dtype)
    out.movedim(dim, -1)[r] = -picked if negate else picked


def _gyro_identities(out: Tensor, xs: dict, n: dict | None, dim: int, c, dtype, negate_y: bool) -> Tensor:
    r"""Finishing rule of :func:`mobius_add` (:func:`mobius_sub` with ``negate_y``): the identities
    :math:`x \oplus 0 = x` and :math:`0 \oplus y = y` hold bit for bit (the general factors round them by an
    ulp), then :func:`hypgeo._boundary.clamp_inside_`."""
    if n is not None and not out.is_meta:
        _copy_rows_(out, xs["x"], n["y"] == 0, dim)
        _copy_rows_(out, xs["y"], (n["x"] == 0) & (n["y"] != 0), dim, negate=negate_y)
    return clamp_inside_(out, *_bound_of(c, dtype), dim)


def _finish_mobius_add(out: Tensor, xs: dict, n: dict | None, dim: int, *, c, dtype) -> Tensor:
    """Finishing rule of :func:`mobius_add`: :func:`_gyro_identities`."""
    return _gyro_identities(out, xs, n, dim, c, dtype, negate_y=False)


def _finish_mobius_sub(out: Tensor, xs: dict, n: dict | None, dim: int, *, c, dtype) -> Tensor:
    """Finishing rule of :func:`mobius_sub`: :func:`_gyro_identities` with ``0 (-) y = -y``."""
    return _gyro_identities(out, xs, n, dim, c, dtype, negate_y=True)


def _saturation_clip(th: Tensor, dtype: torch.dtype) -> Tensor:
    """Factor <= 1 that caps ``|th|`` (a float64 ``tanh`` value, the rescaled norm of a result) at
    ``1 - eps(dtype)``: the default boundary. Exactly 1 below it; NaN-free gradient at ``th = 0``."""
    m = 1.0 - boundary_margin(dtype)
    return capped_ratio(m, th.abs(), power=1.0)


def _sech2(t: Tensor) -> Tensor:
    """``1 - tanh(t)^2 = 4 e^{-2|t|} / (1 + e^{-2|t|})^2`` (float64), without overflow at large ``|t|``."""
    e = torch.exp(-2.0 * t.abs())
    return 4.0 * e / (1.0 + e).square()


def _gyro_factors(gx: Tensor, gy: Tensor, cs2: Tensor, dtype: torch.dtype) -> list[Tensor]:
    r"""Per-row factors ``(f_s, f_x)`` of Mobius addition ``x (+) y = f_s s + f_x x`` with ``s = x + y``, from the
    gaps ``gx = 1 - c|x|^2``, ``gy = 1 - c|y|^2`` and ``cs2 = c|s|^2`` (float64, ``(..., 1)``).

    Written without cancellation: :math:`1 + 2c\langle x,y\rangle + c\|y\|^2 = g_x + c\|s\|^2` and
    :math:`1 + 2c\langle x,y\rangle + c^2\|x\|^2\|y\|^2 = g_x g_y + c\|s\|^2`, so

    .. math:: x \oplus_c y = \frac{g_x s + c\|s\|^2 x}{g_x g_y + c\|s\|^2},\qquad
              1 - c\|x \oplus_c y\|^2 = \frac{g_x g_y}{g_x g_y + c\|s\|^2},

    and a result beyond the default boundary is scaled back onto it (:func:`hypgeo._boundary.boundary_scale`).
    """
    den = gx * gy + cs2
    scale = boundary_scale(gx * gy / den, dtype) / den
    return [gx * scale, cs2 * scale]


def _rf_mobius_add(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> dict:
    """Per-row factors of Mobius addition from ``|x|, |y|, |s|`` (``s = x + y``; ``x - y`` for subtraction)."""
    cv = Float64Curvature.of(c)
    fs, fx = _gyro_factors(gap(n["x"].square(), cv, dtype), gap(n["y"].square(), cv, dtype), c * n["s"].square(), dtype)
    return {"s": fs, "x": fx}


#: ``x (+) y = f_s s + f_x x`` with ``s = x + y`` (:func:`_gyro_factors`), from ``|x|, |y|, |s|``.
_MOBIUS_ADD = RowOp(
    name="mobius_add",
    formula=_rf_mobius_add,
    inputs=("x", "y"),
    params=("c", "dtype"),
    vectors={"x": {"x": 1}, "y": {"y": 1}, "s": {"x": 1, "y": 1}},
    result=("s", "x"),
    finish=_finish_mobius_add,
)


def mobius_add(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius addition [HNN eq. 2]:

    .. math:: x \oplus_c y = \frac{(1 + 2c\langle x,y\rangle + c\|y\|^2)\,x + (1 - c\|x\|^2)\,y}
                                  {1 + 2c\langle x,y\rangle + c^2\|x\|^2\|y\|^2}

    evaluated in the cancellation-free form of :func:`_gyro_factors` (exact at ``y = -x``). A sum beyond the
    default boundary is scaled radially onto it (:func:`hypgeo._boundary.boundary_scale`); its gradient is that
    of the capped formula, which is the radial projection's (:func:`expmap`) in exact arithmetic and, these rows
    being well conditioned, the same to rounding in eager, traced and transformed programs.
    ``x, y: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x, y=y)
    cv = as_curvature(c, x, y, dim=dim)
    return rowwise(_MOBIUS_ADD, dim, x=x, y=y, c=cv.c, dtype=result_dtype(x, y))


#: ``x (-) y = x (+) (-y)``: the factors of :data:`_MOBIUS_ADD` with ``s = x - y``.
_MOBIUS_SUB = RowOp(
    name="mobius_sub",
    formula=_rf_mobius_add,
    inputs=("x", "y"),
    params=("c", "dtype"),
    vectors={"x": {"x": 1}, "y": {"y": 1}, "s": {"x": 1, "y": -1}},
    result=("s", "x"),
    finish=_finish_mobius_sub,
)


def mobius_sub(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius subtraction :math:`x \ominus_c y = x \oplus_c (-y)`. ``x, y: (..., D)`` -> ``(..., D)``."""
    check_vectors(dim, x=x, y=y)
    cv = as_curvature(c, x, y, dim=dim)
    return rowwise(_MOBIUS_SUB, dim, x=x, y=y, c=cv.c, dtype=result_dtype(x, y))


def _rf_mobius_coadd(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> dict:
    """Per-row factors ``(g_y / D, g_x / D)`` of the coaddition, ``D = g_x + g_y - g_x g_y``."""
    cv = Float64Curvature.of(c)
    gx, gy = gap(n["x"].square(), cv, dtype), gap(n["y"].square(), cv, dtype)
    den = gx + gy - gx * gy
    return {"x": gy / den, "y": gx / den}


#: ``x [+] y = (g_y / D) x + (g_x / D) y``, from ``|x|, |y|``.
_MOBIUS_COADD = RowOp(
    name="mobius_coadd",
    formula=_rf_mobius_coadd,
    inputs=("x", "y"),
    params=("c", "dtype"),
    vectors={"x": {"x": 1}, "y": {"y": 1}},
    result=("x", "y"),
    finish=_finish_inside,
)


def mobius_coadd(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius coaddition (Ungar 2009, Def. 2.5; geoopt's ``mobius_coadd``):

    .. math:: x \boxplus_c y = x \oplus_c \operatorname{gyr}[x, \ominus_c y]\,y
              = \frac{(1 - c\|y\|^2)\,x + (1 - c\|x\|^2)\,y}{1 - c^2\|x\|^2\|y\|^2},

    the denominator evaluated as :math:`g_x + g_y - g_x g_y` (positive terms, no cancellation), with the exact
    gaps :math:`g = 1 - c\|\cdot\|^2`. Commutative; :math:`(x \boxplus_c y) \ominus_c y = x`.
    ``x, y: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x, y=y)
    cv = as_curvature(c, x, y, dim=dim)
    return rowwise(_MOBIUS_COADD, dim, x=x, y=y, c=cv.c, dtype=result_dtype(x, y))


def mobius_cosub(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius cosubtraction :math:`x \boxminus_c y = x \boxplus_c (-y)`; :math:`(x \oplus_c y) \boxminus_c y = x`.
    ``x, y: (..., D)`` -> ``(..., D)``."""
    check_vectors(dim, x=x, y=y)
    return mobius_coadd(x, -y, c=c, dim=dim)


def _artanh_ratio(n: Tensor, cv: Float64Curvature, dtype: torch.dtype) -> Tensor:
    r"""Per-row float64 :math:`q = \operatorname{artanh}(\sqrt c\,n)/(\sqrt c\,n)` for ``n = |x|``, using
    :math:`\operatorname{artanh}(z) = \operatorname{asinh}(z/\sqrt{1 - z^2})`, well conditioned up to the
    boundary because the gap ``1 - c n^2`` is exact."""
    rg = torch.rsqrt(gap(n.square(), cv, dtype))
    return asinh_ratio(cv.sqrt_c * n * rg) * rg


def _rf_scalar_mul(n: dict, *, c: float | Tensor, dtype: torch.dtype, r: float | Tensor) -> dict:
    """Per-row factor of ``r (x) x`` from ``|x|``."""
    cv = Float64Curvature.of(c)
    q = _artanh_ratio(n["x"], cv, dtype)
    t = r * q * (cv.sqrt_c * n["x"])  # r artanh(sqrt(c)|x|)
    return {"x": r * tanh_ratio(t) * q * _saturation_clip(torch.tanh(t), dtype)}


#: ``r (x) x = f x``, from ``|x|``.
_SCALAR_MUL = RowOp(
    name="mobius_scalar_mul",
    formula=_rf_scalar_mul,
    inputs=("x",),
    params=("c", "dtype", "r"),
    vectors={"x": {"x": 1}},
    result=("x",),
    finish=_finish_inside,
)


def mobius_scalar_mul(r: float | Tensor, x: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius scalar multiplication [HNN eq. 3]:

    .. math:: r \otimes_c x = \frac{1}{\sqrt c}\tanh\!\big(r\,\operatorname{artanh}(\sqrt c\|x\|)\big)
                             \frac{x}{\|x\|}

    ``r``: a float or a tensor broadcasting against ``(..., 1)``; ``x: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x)
    cv = as_curvature(c, x, dim=dim)
    x = x.to(_with_scalar(x.dtype, r))
    return rowwise(_SCALAR_MUL, dim, x=x, c=cv.c, dtype=x.dtype, r=_scalar64(r))


def mobius_matvec(m: Tensor, x: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius matrix-vector multiplication [HNN eq. 27]:

    .. math:: M \otimes_c x = \frac{1}{\sqrt c}\tanh\!\Big(\frac{\|Mx\|}{\|x\|}
              \operatorname{artanh}(\sqrt c\|x\|)\Big)\frac{Mx}{\|Mx\|}, \qquad M \otimes_c x = 0 \text{ if } Mx = 0.

    ``m: (E, D)`` or batched ``(..., E, D)``; ``x: (..., D)`` -> ``(..., E)``.
    """
    check_vectors(dim, x=x)
    cv = as_curvature(c, x, dim=dim)
    if not isinstance(m, Tensor) or m.dim() < 2:
        shape = tuple(m.shape) if isinstance(m, Tensor) else type(m).__name__
        raise ValueError(f"mobius_matvec needs a matrix m of shape (..., E, D), got {shape}")
    if not m.is_floating_point():
        raise ValueError(f"m must be a floating-point tensor, got dtype {m.dtype}")
    dtype = result_dtype(m, x)
    m, x = m.to(dtype), x.to(dtype)
    xl = x.movedim(dim, -1)
    if not same_size(xl.shape[-1], m.shape[-1]):
        raise ValueError(
            f"mobius_matvec: m of shape {tuple(m.shape)} takes vectors of size {m.shape[-1]}, "
            f"but x of shape {tuple(x.shape)} has size {xl.shape[-1]} along dim={dim}"
        )
    acc = _sum_dtype(dtype)  # a float16 Mx overflows long before the result saturates
    # under autocast the product runs in the autocast dtype; its result is cast back at once, so that only the
    # factors are rounded to 16 bits, never the point
    mx = (xl.to(acc) @ m.to(acc).transpose(-1, -2)).to(acc)
    return _mobius_linear_tail(mx, xl, cv).movedim(-1, dim)


def _mobius_linear_tail(mx: Tensor, xl: Tensor, cv: Float64Curvature) -> Tensor:
    r""":math:`\frac{1}{\sqrt c}\tanh\big(\frac{\|Mx\|}{\|x\|}\operatorname{artanh}(\sqrt c\|x\|)\big)
    \frac{Mx}{\|Mx\|}` from ``mx = Mx`` (float32 for 16-bit ``x``) and ``xl = x``
    (vectors last), in the dtype of ``x``, capped at the default boundary."""
    n = norm64(xl, -1)
    q = _artanh_ratio(n, cv, xl.dtype)
    nmx = norm64(mx, -1)
    t = nmx * q * cv.sqrt_c  # |Mx|/|x| artanh(sqrt(c)|x|)
    f = tanh_ratio(t) * q * _saturation_clip(torch.tanh(t), xl.dtype)
    return _inside((mx * f.to(mx.dtype)).to(xl.dtype), cv, -1)


def mobius_pointwise_mul(w: Tensor, x: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Mobius pointwise multiplication (geoopt's ``mobius_pointwise_mul``): :func:`mobius_matvec` with the
    diagonal matrix ``diag(w)``,

    .. math:: w \otimes_c x = \frac{1}{\sqrt c}\tanh\!\Big(\frac{\|w \odot x\|}{\|x\|}
              \operatorname{artanh}(\sqrt c\|x\|)\Big)\frac{w \odot x}{\|w \odot x\|}, \qquad 0 \text{ if } w \odot x = 0.

    ``w``: broadcasting against ``x: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, w=w, x=x)
    cv = as_curvature(c, x, dim=dim)
    dtype = result_dtype(w, x)
    xl = x.to(dtype).movedim(dim, -1)
    wl = w.to(dtype).movedim(dim, -1) if w.dim() == x.dim() else w.to(dtype)
    acc = _sum_dtype(dtype)
    return _mobius_linear_tail(wl.to(acc) * xl.to(acc), xl, cv).movedim(-1, dim)


def gyration(u: Tensor, v: Tensor, w: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Gyration :math:`\operatorname{gyr}[u,v]w = \ominus(u \oplus v) \oplus (u \oplus (v \oplus w))`, in closed
    form (Ungar 2009, eq. 3.8 with curvature):

    .. math:: \operatorname{gyr}[u,v]w = w + 2\frac{A u + B v}{D},\quad
        A = -c^2\langle u,w\rangle\|v\|^2 + c\langle v,w\rangle + 2c^2\langle u,v\rangle\langle v,w\rangle,\quad
        B = -c^2\langle v,w\rangle\|u\|^2 - c\langle u,w\rangle,

    :math:`D = 1 + 2c\langle u,v\rangle + c^2\|u\|^2\|v\|^2 = g_u g_v + c\|t\|^2` with ``t = u + v``.
    Evaluated as :math:`A u + B v = B t + (A - B) u` with :math:`B = -c(g_u\langle u,w\rangle +
    c\|u\|^2\langle t,w\rangle)` and :math:`A - B = c(g_v\langle t,w\rangle + c\|t\|^2\langle v,w\rangle)`:
    near ``v = -u`` (where ``D`` is tiny) no two large terms cancel. Inputs below float64 are evaluated in
    float64 (exact products: with ``u, v`` near the boundary, float32 inner products of a large ``w`` lost
    everything, and a transported vector turned by 30 degrees). ``u, v, w: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, u=u, v=v, w=w)
    cv = as_curvature(c, u, v, w, dim=dim)
    cc = cv.c
    dtype = result_dtype(u, v, w)
    u, v, w = u.to(_F64), v.to(_F64), w.to(_F64)
    t = u + v
    u2, v2, t2 = sq_norm64(u, dim), sq_norm64(v, dim), sq_norm64(t, dim)
    uw, vw, tw = dot64(u, w, dim), dot64(v, w, dim), dot64(t, w, dim)
    gu, gv = gap(u2, cv, dtype), gap(v2, cv, dtype)
    den = gu * gv + cc * t2
    b = -cc * (gu * uw + cc * u2 * tw)
    amb = cc * (gv * tw + cc * t2 * vw)
    out = w + t * (2.0 * b / den) + u * (2.0 * amb / den)
    return out.to(dtype)


def conformal_factor(x: Tensor, *, c: float | Tensor = 1.0, dim: int = -1, keepdim: bool = False) -> Tensor:
    r"""Conformal factor :math:`\lambda^c_x = 2/(1 - c\|x\|^2)` [HNN eq. 1]. ``x: (..., D)`` -> ``(...)``
    (``(..., 1)`` with ``keepdim``)."""
    check_vectors(dim, x=x)
    cv = as_curvature(c, x, dim=dim)
    lam = 2.0 / input_gap(x, sq_norm64(x, dim), cv, x.dtype, dim)
    return _finish(lam, x.dtype, dim, keepdim)


def _finish(v: Tensor, dtype: torch.dtype, dim: int, keepdim: bool) -> Tensor:
    """Cast a float64 per-row result back to ``dtype``, dropping the reduced ``dim`` unless ``keepdim``."""
    v = v.to(dtype)
    return v if keepdim else v.squeeze(dim)


def _rf_expmap0(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> dict:
    """Per-row factor ``tanh(t)/t``, ``t = sqrt(c)|v|``, of :func:`expmap0`, capped at the default boundary."""
    t = Float64Curvature.of(c).sqrt_c * n["v"]
    return {"v": tanh_ratio(t) * _saturation_clip(torch.tanh(t), dtype)}


def _finish_expmap0(out: Tensor, xs: dict, n: dict | None, dim: int, *, c, dtype) -> Tensor:
    """Finishing rule of :func:`expmap0`: :func:`_radial_finish` at the default boundary."""
    return _radial_finish(out, xs["v"], None if n is None else n["v"], c, 1.0 - boundary_margin(dtype), dim)


#: ``exp_0(v) = f v``, from ``|v|``.
_EXPMAP0 = RowOp(
    name="expmap0",
    formula=_rf_expmap0,
    inputs=("v",),
    params=("c", "dtype"),
    vectors={"v": {"v": 1}},
    result=("v",),
    finish=_finish_expmap0,
)


def expmap0(v: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Exponential map at the origin [HNN eq. 13 at x = 0]:
    :math:`\exp^c_0(v) = \tanh(\sqrt c\|v\|)\,v/(\sqrt c\|v\|)`, capped at the default boundary (a huge ``v``
    lands on it). A capped row has the gradient of the capped factor, :math:`(1 - \epsilon) v/(\sqrt c\|v\|)`
    there: the radial projection's (:func:`expmap`), the same to rounding in every form.
    ``v: (..., D)`` -> ``(..., D)``."""
    check_vectors(dim, v=v)
    cv = as_curvature(c, v, dim=dim)
    return rowwise(_EXPMAP0, dim, v=v, c=cv.c, dtype=v.dtype)


def _rf_logmap0(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> dict:
    """Per-row factor ``artanh(sqrt(c)|y|)/(sqrt(c)|y|)`` of :func:`logmap0` (:func:`_artanh_ratio`)."""
    return {"y": _artanh_ratio(n["y"], Float64Curvature.of(c), dtype)}


#: ``log_0(y) = f y``, from ``|y|``.
_LOGMAP0 = RowOp(
    name="logmap0",
    formula=_rf_logmap0,
    inputs=("y",),
    params=("c", "dtype"),
    vectors={"y": {"y": 1}},
    result=("y",),
)


def logmap0(y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Logarithmic map at the origin [HNN eq. 14 at x = 0]:
    :math:`\log^c_0(y) = \operatorname{artanh}(\sqrt c\|y\|)\,y/(\sqrt c\|y\|)`, with
    :math:`\operatorname{artanh}(z) = \operatorname{asinh}(z/\sqrt{1-z^2})` and the exact float64 gap.
    ``y: (..., D)`` -> ``(..., D)``."""
    check_vectors(dim, y=y)
    cv = as_curvature(c, y, dim=dim)
    return rowwise(_LOGMAP0, dim, y=y, c=cv.c, dtype=y.dtype)


def mobius_fn_apply(fn: Callable, x: Tensor, *args, c: float | Tensor = 1.0, dim: int = -1, **kwargs) -> Tensor:
    r"""Mobius version of a function [HNN eq. 26] (geoopt's ``mobius_fn_apply``): ``fn`` applied in the
    tangent space at the origin,

    .. math:: f^{\otimes_c}(x) = \exp^c_0\big(f(\log^c_0(x))\big),

    with ``args`` and ``kwargs`` passed on to ``fn``. Mobius versions compose,
    :math:`(f \circ g)^{\otimes_c} = f^{\otimes_c} \circ g^{\otimes_c}`, and a linear ``fn`` gives
    :func:`mobius_matvec`. The two maps carry the ball's numerics: :func:`logmap0` from the exact float64 gap,
    :func:`expmap0` capped at the default boundary of the dtype of ``fn``'s result.

    ``fn`` maps tangent vectors ``(..., D)`` to ``(..., E)`` along ``dim`` (a tensor ``c`` broadcasts against the
    rows of its result too); ``x: (..., D)`` -> ``(..., E)`` in the dtype of ``fn``'s result. A ``fn`` that is
    not callable raises TypeError, and so does a result that is not a tensor (named ``fn_result``).
    """
    if not callable(fn):
        raise TypeError(f"mobius_fn_apply: fn must be callable, got {type(fn).__name__}")
    check_vectors(dim, x=x)
    v = fn(logmap0(x, c=c, dim=dim), *args, **kwargs)
    check_vectors(dim, fn_result=v)
    return expmap0(v, c=c, dim=dim)


def mobiusify(fn: Callable) -> Callable:
    r"""The Mobius version of ``fn`` as a function (geoopt's ``mobiusify``): ``mobiusify(fn)(x, *args, c=c,
    dim=dim, **kwargs)`` is :func:`mobius_fn_apply` ``(fn, x, *args, c=c, dim=dim, **kwargs)``, so ``c`` and
    ``dim`` are the wrapper's keywords, not ``fn``'s. Usable as a decorator."""

    @functools.wraps(fn)
    def mobius_fn(x: Tensor, *args, c: float | Tensor = 1.0, dim: int = -1, **kwargs) -> Tensor:
        return mobius_fn_apply(fn, x, *args, c=c, dim=dim, **kwargs)

    return mobius_fn


def _rf_expmap_shift(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> Tensor:
    """``phi`` with ``w = phi v`` the second summand of :func:`expmap`: ``tanh(t)/(sqrt(c)|v|)``,
    ``t = sqrt(c)|v| / g_x`` (``lambda_x / 2 = 1 / g_x``)."""
    cv = Float64Curvature.of(c)
    gx = gap(n["x"].square(), cv, dtype)
    return tanh_ratio(cv.sqrt_c * n["v"] / gx) / gx


def _rf_expmap(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> dict:
    """Factors of ``x (+) w`` from ``|x|, |v|, |x + w|``, with the exact gap ``sech^2(t)`` of ``w``."""
    cv = Float64Curvature.of(c)
    gx = gap(n["x"].square(), cv, dtype)
    gw = torch.clamp_min(_sech2(cv.sqrt_c * n["v"] / gx), gap_floor(dtype))
    fs, fx = _gyro_factors(gx, gw, c * n["s"].square(), dtype)
    return {"s": fs, "x": fx}


def _finish_expmap(out: Tensor, xs: dict, n: dict | None, dim: int, *, c, dtype) -> Tensor:
    r"""Finishing rule of :func:`expmap`: ill-conditioned rows recomputed (:func:`_expmap_fixup`),
    :math:`\exp_x(0) = x` bit for bit, then :func:`hypgeo._boundary.clamp_inside_`."""
    if n is not None and not out.is_meta:
        _expmap_fixup(out, xs["x"], xs["v"], n["x"], n["v"], n["s"], c, dtype, dim)
        _copy_rows_(out, xs["x"], n["v"] == 0, dim)
    return clamp_inside_(out, *_bound_of(c, dtype), dim)


#: ``exp_x(v) = a_0 s + a_1 x`` with ``s = x + phi v``: the Mobius sum ``x (+) w`` with ``w = phi v``.
_EXPMAP = ShiftedRowOp(
    name="expmap", shift=_rf_expmap_shift, factors=_rf_expmap, params=("c", "dtype"), finish=_finish_expmap
)


def expmap(x: Tensor, v: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Exponential map at ``x`` [HNN eq. 13]:

    .. math:: \exp^c_x(v) = x \oplus_c \Big(\tanh\big(\tfrac{\sqrt c\,\lambda^c_x\|v\|}{2}\big)
              \frac{v}{\sqrt c\|v\|}\Big)

    The second summand ``w`` is never rounded to the input dtype on its own: its gap
    :math:`1 - \tanh^2 = \operatorname{sech}^2` is exact and only ``x + w`` is formed. Rows where rounding ``x + w``
    would be amplified (long steps from near the boundary back through the origin) are recomputed in float64
    (:func:`_expmap_fixup`); in traced or transformed programs, where that data-dependent step is not available,
    inputs below float64 are evaluated in float64 throughout and rounded once (:func:`_expmap_traced`).

    The gradient of a saturated result, one in every form. A row whose result lies on the boundary of the dtype
    (``sqrt(c)|y| >= 1 - 3 eps(dtype)``, at most ``2 eps`` inside the default boundary ``1 - eps``) has the
    gradient of :func:`_expmap_traced`, the form traced and transformed programs evaluate: the formula in float64,
    and where its float64 endpoint :math:`z` (a row, ``(D,)``) reaches the boundary, the radial projection onto it,

    .. math:: P(z) = \frac{(1 - \epsilon)\,z}{\sqrt c\,\|z\|},\qquad
              \frac{\partial P}{\partial z} = \frac{1 - \epsilon}{\sqrt c\,\|z\|}
              \Big(I - \frac{z z^T}{\|z\|^2}\Big)

    (the Jacobian of the normalisation :math:`z/\|z\|` by the quotient rule; for a learnable ``c`` also
    :math:`\partial P/\partial c = -P/(2c)`): the component of the upstream gradient along the result contributes
    nothing, the tangential rest passes through the derivative of the float64 formula. In exact arithmetic the
    derivative of the capped formula is that projection already; evaluated, its radial part is a difference of
    terms of size :math:`\lambda_x^2`: for ``expmap([[0.9999999]], [[-0.01]])`` in float32 (upstream gradient 1)
    the one-shot backward is 2.4e6 and the unprojected float64 formula's -0.0156, where the result is a constant
    and the rule gives 0. In eager code the rows on the boundary are gathered and evaluated by that form with
    autograd (:func:`_saturated_rows`), so the first-order and the ``create_graph=True`` gradients are both its
    derivatives and second derivatives differentiate the same gradient; their values stay the eager ones, and
    every other row keeps its value and gradient bit for bit. Limits: a row the eager evaluation puts on the
    boundary while the float64 one-shot endpoint falls short of it (a float64 step beyond float64's own range
    through the origin: ``expmap([[0.9999999]], [[-0.01]])`` in float64, endpoint at ``1 - 2.1e-9``) takes the
    unprojected float64 formula's gradient (0.0527 there), in every form alike; a row whose float64 endpoint
    reaches the boundary while the eager result does not keeps the eager gradient (the values differ too).
    ``x, v: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x, v=v)
    cv = as_curvature(c, x, v, dim=dim)
    dtype = result_dtype(x, v)
    if plain_autograd(x, v, cv.c):
        # traced / transformed programs skip the eager recomputation of ill-conditioned rows (_expmap_fixup, which
        # reads values); evaluating the whole step in float64 and rounding once keeps the full travel instead
        return _expmap_traced(x, v, cv, dtype, dim)
    out = shifted_rowwise(_EXPMAP, dim, x=x, v=v, c=cv.c, dtype=dtype)
    return _saturated_rows(out, x, v, cv, dtype, dim)


def _expmap_traced(x: Tensor, v: Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> Tensor:
    r""":func:`expmap` in plain differentiable ops, as traced and transformed programs evaluate it, and the form
    whose gradient eager rows on the boundary take (:func:`_saturated_rows`): the reference form of the formula in
    float64 (inputs below float64 upcast), the rows whose float64 endpoint reaches the boundary of ``dtype`` moved
    radially onto it (:func:`_radial_where_saturated`), rounded once to ``dtype`` and moved inside (a constant
    factor for autograd, :func:`_inside`). ``x, v: (..., D)`` broadcasting, ``cv.c`` against ``(..., 1)``."""
    z = shifted_rowwise_reference(_EXPMAP, dim, x=x.to(_F64), v=v.to(_F64), c=cv.c, dtype=_F64)
    return _inside(_radial_where_saturated(z, cv, dtype, dim).to(dtype), cv, dim)


def _radial_where_saturated(z: Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> Tensor:
    r"""``z`` (float64 points) with the rows that reach the boundary of ``dtype``
    (``sqrt(c)|z| >= 1 - eps(dtype) - 4 eps_64``, decided on the values: a constant mask for autograd) replaced by
    their radial projection onto it, :math:`P(z) = (1 - \epsilon) z / (\sqrt c \|z\|)` in differentiable ops
    (norm, division, ``sqrt c``): the gradient of a saturated row is that projection's, to every order. Other rows
    are ``z`` itself (values and gradients: ``torch.where`` passes them through)."""
    sc, m = _bound(cv, dtype)
    sat = sc * plain_norm64(z.detach(), dim) >= m - 4.0 * boundary_margin(_F64)
    n = cv.sqrt_c * torch.where(sat, plain_norm64(z, dim), 1.0)
    return torch.where(sat, z * (m / n), z)


def _saturated_rows(out: Tensor, x: Tensor, v: Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> Tensor:
    r"""The eager result ``out`` of :func:`expmap` with its rows on the boundary of ``dtype``
    (``sqrt(c)|out| >= 1 - 3 eps``) given the gradient of :func:`_expmap_traced` on those rows: they are gathered
    from ``x``, ``v`` and ``c`` (broadcast to the result's rows, differentiably), evaluated by that form, and
    written into a copy of ``out`` as ``vals + (t - t.detach())`` (the eager values ``vals``, the graph of ``t``)
    with ``index_put``, whose backward gives these rows' upstream gradient to ``t`` only: the fast backward sees
    zeros there, and every other row's gradient is unchanged bit for bit. Both autograd paths (first order and
    ``create_graph=True``) then differentiate the same function. ``out`` unchanged where no gradient is recorded,
    on the meta device, or where no row is on the boundary (one float64 norm pass and one host read)."""
    if not (out.requires_grad and torch.is_grad_enabled()) or out.is_meta or out.numel() == 0:
        return out
    sc, m = _bound(cv, dtype)
    with torch.no_grad():
        on = sc * eager_norm64(out.detach(), dim) >= m - 2.0 * boundary_margin(dtype)
        row_shape = out.shape[: dim % out.dim()] + (1,) + out.shape[dim % out.dim() + 1 :]
        rows = torch.broadcast_to(on, row_shape).movedim(dim, -1).reshape(-1)
        if not bool(rows.any()):
            return out
        idx = rows.nonzero().squeeze(-1)
    d = out.shape[dim]

    def flat(t: Tensor) -> Tensor:  # (rows, D) along the vector axis, broadcast to the result's shape
        return torch.broadcast_to(t, out.shape).movedim(dim, -1).reshape(-1, d)

    c = cv.c
    if isinstance(c, Tensor):
        c = torch.broadcast_to(c, row_shape).movedim(dim, -1).reshape(-1, 1)[idx]
    t = _expmap_traced(flat(x)[idx], flat(v)[idx], Float64Curvature.of(c), dtype, -1).to(out.dtype)
    of = flat(out)
    piece = of.detach()[idx] + (t - t.detach())  # t - t.detach() is exactly 0: the eager values stay
    moved = of.index_put((idx,), piece).reshape(out.movedim(dim, -1).shape)
    return moved.movedim(-1, dim)


#: :func:`_expmap_fixup` recomputes a row in float64 when rounding its ``s = x + w`` in the input dtype would be
#: amplified by more than this factor in the result.
_EXPMAP_AMPLIFICATION = 2.0


def _expmap_fixup(
    out: Tensor, x: Tensor, v: Tensor, nx: Tensor, nv: Tensor, ns: Tensor, c: float | Tensor, dtype, dim: int
) -> None:
    r"""Recompute in place, in float64 and by halving the step where needed (:func:`_expmap_split`), the rows of
    ``out = exp_x(v)`` that the one-shot formula in the input dtype cannot resolve.

    :func:`expmap` forms ``s = x + w`` in the input dtype, where ``w`` (the point at distance ``|v|_x`` from the
    origin) is rounded on its own: an absolute error of ``eps (|x| + |w|)`` in ``s``. The result
    :math:`(g_x s + c|s|^2 x)/(g_x g_w + c|s|^2)` amplifies it by
    :math:`A = g_x \sqrt c(|x| + |w|)/(g_x g_w + c|s|^2)`, which is large exactly for long steps from near the
    boundary that pass close to ``-x`` (``w ~ -x``): there the float32 result drifted up to 10 units short or
    outside the ball. Rows with ``A > 2`` are recomputed by :func:`_expmap_split` (float64, whose rounding is
    2^29 times finer than float32's; for float64 inputs the splitting does the work). The backward stays that of
    the fast formula for these rows (their gradients are as ill-conditioned as the fast path's values were).
    """
    cv = Float64Curvature.of(c.detach() if isinstance(c, Tensor) else c)
    gx = gap(nx.square(), cv, dtype)
    t = cv.sqrt_c * nv / gx
    gw = torch.clamp_min(_sech2(t), gap_floor(dtype))
    amp = gx * (cv.sqrt_c * nx + torch.tanh(t)) / (gx * gw + cv.c * ns.square())
    hard = amp > _EXPMAP_AMPLIFICATION  # (..., 1), broadcast like the rows of out
    if not bool(hard.any()):
        return
    out_l, x_l, v_l = (torch.broadcast_to(t_, out.shape).movedim(dim, -1) for t_ in (out, x, v))
    row_shape = out.shape[: dim % out.dim()] + (1,) + out.shape[dim % out.dim() + 1 :]
    rows = torch.broadcast_to(hard, row_shape).movedim(dim, -1)[..., 0]
    x64, v64 = x_l[rows].to(_F64), v_l[rows].to(_F64)
    c_all = torch.as_tensor(cv.c, dtype=_F64, device=out.device)
    c_rows = torch.broadcast_to(c_all, row_shape).movedim(dim, -1)[..., 0][rows].unsqueeze(-1)
    out_l[rows] = _expmap_precise(x64, v64, Float64Curvature.of(c_rows), dtype).to(out.dtype)


def _expmap_precise(x: Tensor, v: Tensor, cv: Float64Curvature, dtype: torch.dtype) -> Tensor:
    r""":func:`_expmap_split`, after shortening the steps that certainly end beyond the boundary of ``dtype``.

    A step of length ``L`` from a point at radius ``r_0`` ends at radius at least ``L - r_0`` (triangle
    inequality), so where ``L - r_0 > R + 1`` (``R``: the dtype's boundary radius, all lengths times
    ``sqrt c``) the result saturates. Such a step, if it passes near the origin, cannot be evaluated in one
    piece (the far endpoint is not representable) nor split (a capped midpoint leaves the geodesic). It is
    shortened to ``r_0 + R - 2``, whose endpoint lies on the same geodesic within the representable range and in
    the direction of the saturated answer to within ``e^{-R}``, and that endpoint is then moved radially onto the
    boundary. Rows: ``x, v: (n, D)`` float64.
    """
    nx, nv = norm64(x, -1), norm64(v, -1)
    gx = gap(nx.square(), cv, _F64)
    r0 = 2.0 * torch.asinh(cv.sqrt_c * nx * torch.rsqrt(gx))
    length = 2.0 * cv.sqrt_c * nv / gx
    rmax = max_radius(1.0, dtype)
    far = length - r0 > rmax + 1.0
    if not bool(far.any()):
        return _expmap_split(x, v, cv, dtype)
    v = torch.where(far, v * ((r0 + rmax - 2.0) / length.clamp_min(TINY)), v)
    out = _expmap_split(x, v, cv, dtype)
    on_boundary = (1.0 - boundary_margin(dtype)) / torch.clamp_min(cv.sqrt_c * norm64(out, -1), TINY)
    return torch.where(far, out * on_boundary, out)


#: Halvings of one step before :func:`_expmap_split` stops splitting (each halves the length).
_MAX_SPLITS = 16


def _expmap_split(x: Tensor, v: Tensor, cv: Float64Curvature, dtype: torch.dtype, depth: int = 0) -> Tensor:
    r"""``exp_x(v)`` for float64 rows ``x, v: (n, D)`` (no autograd), accurate to a few ulps of ``dtype``.

    The one-shot formula (:func:`_rf_expmap`) evaluated in float64 amplifies the rounding of ``s = x + w`` by
    ``A`` (:func:`_expmap_fixup`); and where ``|v|_x`` exceeds float64's own range (36.7), ``w`` itself is
    rounded onto the sphere. A row with ``A eps_64 > 2 eps(dtype)`` is split at the midpoint of its geodesic:
    :math:`\exp_x(v) = \exp_m(P_{x \to m}(v/2))` with :math:`m = \exp_x(v/2)` (the geodesic's velocity is
    parallel along it), both halves recursively. Each half is shorter and ends nearer its start's side, so the
    amplification falls quickly (a few splits for the steps of the tests). The velocity at ``m`` is transported
    from ``x`` rather than recovered as ``-log_m x``: near the boundary that logarithm's direction carries the
    rounding of ``m`` relative to a tiny ``x - m``, and the tilt grows like ``sinh`` of the remaining length.
    """
    nx, nv = norm64(x, -1), norm64(v, -1)
    gx = gap(nx.square(), cv, _F64)
    t = cv.sqrt_c * nv / gx
    s = x + v * (tanh_ratio(t) / gx)
    gw = torch.clamp_min(_sech2(t), TINY)
    cs2 = cv.c * sq_norm64(s, -1)
    fs, fx = _gyro_factors(gx, gw, cs2, _F64)
    out = s * fs + x * fx
    amp = gx * (cv.sqrt_c * nx + torch.tanh(t)) / (gx * gw + cs2)
    hard = amp > _EXPMAP_AMPLIFICATION * boundary_margin(dtype) / boundary_margin(_F64)
    # A step whose exact endpoint lies beyond the target dtype's boundary saturates: its (radially capped) value
    # is the one-shot formula's, and splitting would continue from a capped midpoint, off the geodesic.
    hard = (hard & (gx * gw / (gx * gw + cs2) > min_gap(dtype))).squeeze(-1)
    if depth < _MAX_SPLITS and bool(hard.any()):
        idx = hard.nonzero().squeeze(-1)
        c_rows = cv.c[idx] if isinstance(cv.c, Tensor) and cv.c.dim() else cv.c
        ch = Float64Curvature.of(c_rows)
        mid = _expmap_split(x[idx], v[idx] / 2, ch, dtype, depth + 1)
        half = v[idx] / 2
        out[idx] = _expmap_split(mid, parallel_transport(x[idx], mid, half, c=c_rows), ch, dtype, depth + 1)
    return out


def _rf_logmap(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> dict:
    """Per-row factors ``(f g_x, -f c|s|^2)`` of :func:`logmap` from ``|x|, |y|, |s|``, ``s = y - x``."""
    cv = Float64Curvature.of(c)
    gx, gy = gap(n["x"].square(), cv, dtype), gap(n["y"].square(), cv, dtype)
    cs2 = c * n["s"].square()
    rg = torch.rsqrt(gx * gy)
    f = gx * asinh_ratio(cv.sqrt_c * n["s"] * rg) * rg * torch.rsqrt(gx * gy + cs2)
    return {"s": f * gx, "x": -f * cs2}


#: ``log_x(y) = f_s s + f_x x`` with ``s = y - x``, from ``|x|, |y|, |s|``.
_LOGMAP = RowOp(
    name="logmap",
    formula=_rf_logmap,
    inputs=("x", "y"),
    params=("c", "dtype"),
    vectors={"x": {"x": 1}, "y": {"y": 1}, "s": {"x": -1, "y": 1}},
    result=("s", "x"),
)


def logmap(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Logarithmic map at ``x`` [HNN eq. 14]:

    .. math:: \log^c_x(y) = \frac{2}{\sqrt c\,\lambda^c_x}\operatorname{artanh}(\sqrt c\|u\|)\frac{u}{\|u\|},
              \qquad u = (-x) \oplus_c y.

    With ``s = y - x``: :math:`u = (g_x s - c\|s\|^2 x)/D`, :math:`\|u\| = \|s\|/\sqrt D`,
    :math:`D = g_x g_y + c\|s\|^2`, and :math:`\operatorname{artanh}(\sqrt c\|u\|) =
    \operatorname{asinh}(\sqrt c\|s\|/\sqrt{g_x g_y})`, so no point near the boundary is ever rounded.
    ``x, y: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x, y=y)
    cv = as_curvature(c, x, y, dim=dim)
    return rowwise(_LOGMAP, dim, x=x, y=y, c=cv.c, dtype=result_dtype(x, y))


def _dist_from_parts(sqrt_c: float | Tensor, n_diff: Tensor, g_prod: Tensor) -> Tensor:
    r""":math:`\frac{2}{\sqrt c}\operatorname{asinh}\big(\sqrt c\,\|x - y\| / \sqrt{g_x g_y}\big)` in float64."""
    return 2.0 * torch.asinh(sqrt_c * n_diff * torch.rsqrt(g_prod)) / sqrt_c


def _rf_dist(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> Tensor:
    """The per-row distance :func:`_dist_from_parts` from ``|x|, |y|, |x - y|``."""
    cv = Float64Curvature.of(c)
    return _dist_from_parts(cv.sqrt_c, n["d"], gap(n["x"].square(), cv, dtype) * gap(n["y"].square(), cv, dtype))


#: ``d(x, y)`` per row, from ``|x|, |y|, |x - y|``.
_DIST = RowOp(
    name="dist",
    formula=_rf_dist,
    inputs=("x", "y"),
    params=("c", "dtype"),
    vectors={"x": {"x": 1}, "y": {"y": 1}, "d": {"x": 1, "y": -1}},
    result=None,
)


def dist(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1, keepdim: bool = False) -> Tensor:
    r"""Geodesic distance [HNN eq. 9]:

    .. math:: d_c(x, y) = \frac{2}{\sqrt c}\operatorname{artanh}(\sqrt c\|(-x)\oplus_c y\|)
              = \frac{2}{\sqrt c}\operatorname{asinh}\Big(\frac{\sqrt c\,\|x - y\|}
              {\sqrt{(1 - c\|x\|^2)(1 - c\|y\|^2)}}\Big),

    the second form being well conditioned both at ``x = y`` and far from it.
    ``x, y: (..., D)`` -> ``(...)`` (``(..., 1)`` with ``keepdim``).
    """
    check_vectors(dim, x=x, y=y)
    cv = as_curvature(c, x, y, dim=dim)
    dtype = result_dtype(x, y)
    d = rowwise(_DIST, dim, x=x, y=y, c=cv.c, dtype=dtype)
    return _finish(d, dtype, dim, keepdim)


def _rf_dist0(n: dict, *, c: float | Tensor, dtype: torch.dtype) -> Tensor:
    """The per-row distance from the origin, :func:`_dist_from_parts` with ``y = 0``."""
    cv = Float64Curvature.of(c)
    return _dist_from_parts(cv.sqrt_c, n["x"], gap(n["x"].square(), cv, dtype))


#: ``d(0, x)`` per row, from ``|x|``.
_DIST0 = RowOp(name="dist0", formula=_rf_dist0, inputs=("x",), params=("c", "dtype"), vectors={"x": {"x": 1}}, result=None)


def dist0(x: Tensor, *, c: float | Tensor = 1.0, dim: int = -1, keepdim: bool = False) -> Tensor:
    r"""Distance from the origin:
    :math:`d_c(0, x) = \frac{2}{\sqrt c}\operatorname{asinh}\big(\sqrt c\|x\|/\sqrt{1 - c\|x\|^2}\big)`.
    ``x: (..., D)`` -> ``(...)`` (``(..., 1)`` with ``keepdim``)."""
    check_vectors(dim, x=x)
    cv = as_curvature(c, x, dim=dim)
    d = rowwise(_DIST0, dim, x=x, c=cv.c, dtype=x.dtype)
    return _finish(d, x.dtype, dim, keepdim)


def cdist(x: Tensor, y: Tensor, *, c: float | Tensor = 1.0) -> Tensor:
    r"""Pairwise geodesic distances :math:`D_{ij} = d_c(x_i, y_j)` (formula of :func:`dist`).

    ``x: (..., N, D)``, ``y: (..., M, D)`` -> ``(..., N, M)``. A tensor ``c`` broadcasts against
    ``(..., 1, 1)``. Euclidean differences are taken exactly (no ``|x|^2 + |y|^2 - 2<x,y>`` expansion), in
    float32 for 16-bit inputs (:func:`_pairwise_euclidean`).
    """
    check_vectors(-1, x=x, y=y)
    if x.dim() < 2 or y.dim() < 2:
        raise ValueError(
            f"cdist needs x: (..., N, D) and y: (..., M, D), got shapes {tuple(x.shape)} and {tuple(y.shape)}"
        )
    cv = as_curvature(c, x, y, unit_axes=(-2, -1))
    dtype = result_dtype(x, y)
    x, y = x.to(dtype), y.to(dtype)
    gx = gap(sq_norm64(x, -1), cv, dtype)
    gy = gap(sq_norm64(y, -1), cv, dtype).transpose(-1, -2)
    return _dist_from_parts(cv.sqrt_c, _pairwise_euclidean(x, y), gx * gy).to(dtype)


def _pairwise_euclidean(x: Tensor, y: Tensor) -> Tensor:
    """Euclidean distances ``|x_i - y_j|`` of ``x: (..., N, D)``, ``y: (..., M, D)`` as float64 ``(..., N, M)``,
    from exact differences (16-bit inputs in float32: CPU ``torch.cdist`` has no 16-bit kernel).

    Eager: ``torch.cdist`` with torch's own first-order backward, and a differentiable one for higher derivatives
    (:class:`_PairwiseEuclidean`). Traced or transformed (:func:`hypgeo._tracing.plain_autograd`): the
    reference form :func:`_pairwise_euclidean_reference`."""
    acc = _sum_dtype(x.dtype)
    x, y = x.to(acc), y.to(acc)
    if plain_autograd(x, y):
        return _pairwise_euclidean_reference(x, y)
    batch = torch.broadcast_shapes(x.shape[:-2], y.shape[:-2])
    x = x.expand(*batch, *x.shape[-2:])
    y = y.expand(*batch, *y.shape[-2:])
    return _PairwiseEuclidean.apply(x, y).to(_F64)


def _pairwise_euclidean_reference(x: Tensor, y: Tensor) -> Tensor:
    """``|x_i - y_j|`` in plain differentiable ops (float64, ``(..., N, M)``): forms the ``(..., N, M, D)``
    differences, which a compiler fuses into the reduction."""
    return plain_norm64(x.unsqueeze(-2) - y.unsqueeze(-3), -1).squeeze(-1)


class _PairwiseEuclidean(torch.autograd.Function):
    """``torch.cdist(x, y)`` with exact differences, for ``x: (..., N, D)``, ``y: (..., M, D)`` of one batch
    shape. First-order backward: torch's ``_cdist_backward`` (no ``(N, M, D)`` buffer). Under
    ``create_graph=True`` (torch's own cdist has no double backward): the vector-Jacobian product of
    :func:`_pairwise_euclidean_reference`, differentiable again."""

    @staticmethod
    def forward(ctx, x: Tensor, y: Tensor) -> Tensor:
        d = torch.cdist(x, y, compute_mode="donot_use_mm_for_euclid_dist")
        ctx.save_for_backward(x, y, d)
        return d

    @staticmethod
    def backward(ctx, g: Tensor):
        x, y, d = ctx.saved_tensors
        if torch.is_grad_enabled():
            gx, gy = reference_vjp(
                lambda a, b: _pairwise_euclidean_reference(a, b).to(x.dtype), (x, y), ctx.needs_input_grad, g
            )
            return gx, gy
        gx = gy = None
        if ctx.needs_input_grad[0]:
            gx = torch.ops.aten._cdist_backward(g.contiguous(), x.contiguous(), y.contiguous(), 2.0, d)
        if ctx.needs_input_grad[1]:
            gy = torch.ops.aten._cdist_backward(
                g.mT.contiguous(), y.contiguous(), x.contiguous(), 2.0, d.mT.contiguous()
            )
        return gx, gy


def parallel_transport(x: Tensor, y: Tensor, v: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Parallel transport of a tangent vector ``v`` from ``x`` to ``y`` along the geodesic
    (Ungar 2009; Shimizu et al., "Hyperbolic neural networks++", eq. 11):

    .. math:: P^c_{x \to y}(v) = \frac{\lambda^c_x}{\lambda^c_y}\operatorname{gyr}[y, -x]\,v.

    ``x, y, v: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x, y=y, v=v)
    cv = as_curvature(c, x, y, v, dim=dim)
    dtype = result_dtype(x, y, v)
    gx = gap(sq_norm64(x, dim), cv, dtype)
    gy = gap(sq_norm64(y, dim), cv, dtype)
    return gyration(y, -x, v, c=c, dim=dim).to(dtype) * (gy / gx).to(dtype)


def transp0(y: Tensor, v: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Parallel transport from the origin to ``y``: :math:`P^c_{0 \to y}(v) = (1 - c\|y\|^2)\,v`
    (``gyr[y, 0]`` is the identity). ``y, v: (..., D)`` -> ``(..., D)``."""
    check_vectors(dim, y=y, v=v)
    cv = as_curvature(c, y, v, dim=dim)
    dtype = result_dtype(y, v)
    return v.to(dtype) * input_gap(y, sq_norm64(y, dim), cv, dtype, dim).to(dtype)


def inner(
    x: Tensor, u: Tensor, v: Tensor | None = None, *, c: float | Tensor = 1.0, dim: int = -1, keepdim: bool = False
) -> Tensor:
    r"""Riemannian inner product of tangent vectors at ``x``: :math:`\langle u, v\rangle_x =
    (\lambda^c_x)^2\langle u, v\rangle` (``v = u`` when omitted). ``x, u, v: (..., D)`` -> ``(...)``.
    A result beyond the dtype's range (e.g. float32 vectors of norm 1e30) is honestly ``inf``."""
    v = u if v is None else v
    check_vectors(dim, x=x, u=u, v=v)
    cv = as_curvature(c, x, u, v, dim=dim)
    dtype = result_dtype(x, u, v)
    lam = 2.0 / input_gap(x, sq_norm64(x, dim), cv, dtype, dim)
    uv = sq_norm64(u, dim) if v is u else dot64(u.to(dtype), v.to(dtype), dim)
    return _finish(lam.square() * uv, dtype, dim, keepdim)


def norm(x: Tensor, u: Tensor, *, c: float | Tensor = 1.0, dim: int = -1, keepdim: bool = False) -> Tensor:
    r"""Riemannian norm of a tangent vector ``u`` at ``x``: :math:`\|u\|_x = \lambda^c_x\|u\|`.
    ``x, u: (..., D)`` -> ``(...)``."""
    check_vectors(dim, x=x, u=u)
    cv = as_curvature(c, x, u, dim=dim)
    dtype = result_dtype(x, u)
    lam = 2.0 / input_gap(x, sq_norm64(x, dim), cv, dtype, dim)
    return _finish(lam * norm64(u, dim), dtype, dim, keepdim)


def _rf_project(n: dict, *, c: float | Tensor, m: float | Tensor) -> dict:
    """Factor ``min(1, m / (sqrt(c)|x|))`` of :func:`project`."""
    return {"x": capped_ratio(m, Float64Curvature.of(c).sqrt_c * n["x"], power=1.0)}


def _radial_finish(out: Tensor, x: Tensor, n: Tensor | None, c: float | Tensor, m: float | Tensor, dim: int) -> Tensor:
    """Last step of :func:`project` and :func:`expmap0` (``out = f(|x|) x``, capped at ``sqrt(c)|out| <= m``; ``n``:
    the float64 norm of ``x``, None in the reference form): rows so far out that their factor would be subnormal in
    the dtype, or whose float64 norm overflows, are put on the boundary from a power-of-two rescaled copy
    (:func:`_far_rows_onto_boundary`); then rows whose rounded result is still beyond ``m`` are moved inside
    (:func:`hypgeo._boundary.clamp_inside_`), which makes ``project`` idempotent bit for bit."""
    sc = _bound_of(c, torch.float64)[0]
    out = _far_rows_onto_boundary(out, x, n, sc, m, dim)
    return clamp_inside_(out, sc, m, dim)


def _finish_project(out: Tensor, xs: dict, n: dict | None, dim: int, *, c, m) -> Tensor:
    """Finishing rule of :func:`project`: :func:`_radial_finish` at the cap ``m``."""
    return _radial_finish(out, xs["x"], None if n is None else n["x"], c, m, dim)


#: ``project(x) = f x``, from ``|x|``; ``m``: the cap on ``sqrt(c)|x|``.
_PROJECT = RowOp(
    name="project",
    formula=_rf_project,
    inputs=("x",),
    params=("c", "m"),
    vectors={"x": {"x": 1}},
    result=("x",),
    finish=_finish_project,
)


def project(
    x: Tensor, *, c: float | Tensor = 1.0, max_radius: float | None = None, dim: int = -1
) -> Tensor:
    r"""Map points into the ball: rows with :math:`\|x\| > \rho` are rescaled to norm :math:`\rho`, others kept.

    :math:`\rho` is the default boundary :math:`(1 - \epsilon_{dtype})/\sqrt c`
    (:func:`hypgeo._limits.max_norm`), or, with ``max_radius`` (a positive hyperbolic distance from the
    origin), :math:`\min(\tanh(\sqrt c\,r/2)/\sqrt c, \text{default})`. A rescaled row has the gradient of
    the rescaling :math:`\rho\, x/\|x\|` (the radial projection's, :func:`expmap`), the same to rounding in
    every form. ``x: (..., D)`` -> ``(..., D)``.
    """
    check_vectors(dim, x=x)
    cv = as_curvature(c, x, dim=dim)
    m = 1.0 - boundary_margin(x.dtype)
    if max_radius is not None:
        if isinstance(max_radius, bool) or not isinstance(max_radius, (int, float)):
            raise ValueError(f"max_radius must be a positive float, got {max_radius!r}")
        if not (float(max_radius) > 0.0 and float(max_radius) < float("inf")):
            raise ValueError(f"max_radius must be finite and > 0, got max_radius={max_radius!r}")
        # the cap on sqrt(c)|x|: sqrt(c) * radius_to_norm(r, c) = tanh(sqrt(c) r / 2); with tensor ops under
        # torch.compile, where a float c is symbolic (math.tanh and min would specialise it to its value)
        t = cv.sqrt_c * (float(max_radius) / 2.0)
        if isinstance(t, Tensor) or torch.compiler.is_compiling():
            m = torch.clamp_max(torch.tanh(torch.ones((), dtype=_F64, device=x.device) * t), m)
        else:
            m = min(m, math.tanh(t))
    return rowwise(_PROJECT, dim, x=x, c=cv.c, m=m)


def _far_rows_onto_boundary(
    out: Tensor, x: Tensor, n: Tensor | None, sc: float | Tensor, m: float | Tensor, dim: int
) -> Tensor:
    """Rows of ``out = f x`` (a radial op saturated at ``sqrt(c)|out| = m``) whose factor ``f = m / (sqrt(c)|x|)``
    is below the smallest normal number of the dtype (or whose float64 norm ``n`` overflows), recomputed as
    ``(m / sqrt(c)) x / |x|`` from a copy of ``x`` scaled by an exact power of two (:func:`_onto_boundary64`).

    A subnormal factor keeps only a few bits: float16 ``project([[60000.]])`` stopped at 0.99756 (radius 6.7,
    not 7.6), 4096 such coordinates at 0.9155, bfloat16 4096 x ``finfo.max`` at 0, float64 4096 x ``finfo.max``
    (norm inf) at 0. Eager (``n`` given): only when such rows exist, in place (``out`` is the op's fresh buffer).
    Reference form (``n`` None): out of place for every row, without a data-dependent test; the values of the
    recomputed rows with the formula's gradient."""
    with torch.no_grad():
        rn = sc * (plain_norm64(x.detach(), dim) if n is None else n)
        far = (rn * smallest_normal(out.dtype) > m) | torch.isinf(rn)
        if n is not None and (out.is_meta or not bool(far.any())):
            return out
        fixed = _onto_boundary64(x.detach().to(_F64), sc, m, dim).to(out.dtype)
    if n is not None:
        _copy_rows_(out, fixed, far, dim)
        return out
    return torch.where(far, fixed + (out - out.detach()), out)


def _onto_boundary64(x64: Tensor, sc: float | Tensor, m: float | Tensor, dim: int) -> Tensor:
    """``(m / sqrt(c)) x / |x|`` for float64 rows ``x`` of any finite size: each row is first scaled by the exact
    power of two ``2^-e`` that brings its largest coordinate below 1 (``e >= 0``), so its norm never overflows and
    the factor stays normal; a zero row stays 0."""
    amax = torch.amax(x64.abs(), dim=dim, keepdim=True)
    e = torch.frexp(amax).exponent.clamp_min(0).to(_F64)
    xs = x64 * torch.exp2(-e)
    ns = torch.linalg.vector_norm(xs, dim=dim, keepdim=True)
    return xs * torch.where(ns > 0, m / (sc * torch.where(ns > 0, ns, 1.0)), 0.0)


def geodesic(t: float | Tensor, x: Tensor, y: Tensor, *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""Point at parameter ``t`` on the geodesic from ``x`` (t = 0) to ``y`` (t = 1):
    :math:`\gamma_{x\to y}(t) = x \oplus_c (t \otimes_c ((-x) \oplus_c y)) = \exp^c_x(t\log^c_x y)`
    (the two forms agree). ``t``: float or tensor broadcasting against ``(..., 1)`` (any real, so the geodesic
    is extrapolated beyond ``x`` and ``y``); ``x, y: (..., D)`` -> ``(..., D)``.

    Inputs below float64 are evaluated in float64 and rounded once at the end: the tangent vector ``log_x y``
    rounded to float32 would tilt the geodesic by 1e-7 rad, which moves a point reached from radius 16 through
    the origin by up to a unit. Inputs on or outside the sphere are first moved to the gap floor of the
    promoted dtype (:func:`_onto_gap_floor`), and the result is inside its default boundary.
    """
    check_vectors(dim, x=x, y=y)
    cv = as_curvature(c, x, y, dim=dim)
    dtype = _with_scalar(result_dtype(x, y), t)
    x64, y64 = x.to(_F64), y.to(_F64)
    if dtype != _F64:
        x64, y64 = _onto_gap_floor(x64, cv, dtype, dim), _onto_gap_floor(y64, cv, dtype, dim)
    u = logmap(x64, y64, c=c, dim=dim)
    tt = t.to(_F64) if isinstance(t, Tensor) else float(t)
    out = expmap(x64, tt * u, c=c, dim=dim)
    return out if dtype == _F64 else _inside(out.to(dtype), cv, dim)


def _onto_gap_floor(x64: Tensor, cv: Float64Curvature, dtype: torch.dtype, dim: int) -> Tensor:
    """Float64 copies of ``dtype`` points whose gap ``1 - c|x|^2`` is below ``dtype``'s floor (on or outside the
    sphere) moved radially to the gap :func:`hypgeo._limits.gap_floor` of ``dtype``: where every op of that dtype
    puts them (the policy for points outside), now with coordinates that agree with the gap. Rows inside are left
    bit for bit. Without it :func:`geodesic` floored such a point's float64 gap at float64's 1e-16, and a float16
    point on the sphere got the gradient 1e16 (inf in float16)."""
    m = math.sqrt(1.0 - gap_floor(dtype))
    return rowwise(_ONTO_GAP_FLOOR, dim, x=x64, c=cv.c, m=m)


#: The formula of :data:`_PROJECT` without its finishing rule, for :func:`_onto_gap_floor` (float64 copies
#: whose cap is a gap, not a boundary of their dtype).
_ONTO_GAP_FLOOR = RowOp(
    name="onto_gap_floor",
    formula=_rf_project,
    inputs=("x",),
    params=("c", "m"),
    vectors={"x": {"x": 1}},
    result=("x",),
)


def weighted_midpoint(
    x: Tensor,
    weights: Tensor | None = None,
    *,
    c: float | Tensor = 1.0,
    dim: int = -1,
    reducedim: int = -2,
    keepdim: bool = False,
) -> Tensor:
    r"""Weighted gyromidpoint (Ungar, "Barycentric calculus in Euclidean and hyperbolic geometry", 2010):

    .. math:: m = \tfrac12 \otimes_c \frac{\sum_i w_i \lambda^c_{x_i} x_i}{\sum_i w_i (\lambda^c_{x_i} - 1)},

    the Einstein midpoint of the points in Klein coordinates mapped back to the ball by :math:`\frac12\otimes_c`,
    :math:`\tfrac12 \otimes_c z = z / (1 + \sqrt{1 - c\|z\|^2})`.

    ``x: (..., N, D)`` (points along ``reducedim``, vectors along ``dim``); ``weights``: non-negative, shaped like
    ``x`` without ``dim`` (e.g. ``(..., N)``) or broadcasting to it, ``None`` for equal weights.
    Returns ``(..., D)`` (``reducedim`` kept with size 1 if ``keepdim``). For many weight rows over the same
    points (attention), :func:`attention_midpoint` computes the same midpoints with matrix products.
    """
    check_vectors(dim, x=x)
    cv = as_curvature(c, x, dim=dim)
    nd = x.dim()
    if isinstance(reducedim, bool) or not isinstance(reducedim, int) or not -nd <= reducedim < nd:
        raise ValueError(f"weighted_midpoint: reducedim={reducedim!r} is out of range for x of shape {tuple(x.shape)}")
    dim_p, red_p = dim % nd, reducedim % nd
    if dim_p == red_p:
        raise ValueError(f"weighted_midpoint: dim={dim} and reducedim={reducedim} name the same axis of {tuple(x.shape)}")
    dtype = x.dtype if weights is None else result_dtype(x, weights)
    x = x.to(dtype)
    lam = 2.0 / gap(sq_norm64(x, dim), cv, dtype)
    if weights is None:
        w = torch.ones((), dtype=_F64, device=x.device)
    else:
        w = weights.to(_F64).unsqueeze(dim)
    acc = _sum_dtype(dtype)
    num = torch.sum(x.to(acc) * (w * lam).to(acc), dim=red_p, keepdim=True)
    den = torch.sum(w * (lam - 1.0), dim=red_p, keepdim=True)
    out = _midpoint_from_sums(num, den, cv, dim, dtype)
    return out if keepdim else out.squeeze(red_p)


def _sum_dtype(dtype: torch.dtype) -> torch.dtype:
    """Dtype of the midpoints' weighted sums: float32 for the 16-bit dtypes (``lambda x`` reaches ``2/eps``, and a
    float16 sum of a few such terms overflows 65504), the input dtype otherwise."""
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def _no_autocast(device_type: str):
    """A context in which products on ``device_type`` are not autocast: ``torch.autocast(enabled=False)`` where
    autocast is on there, nothing otherwise (devices without autocast, e.g. ``meta``, refuse the context)."""
    if device_type in ("cpu", "cuda", "xpu") and torch.is_autocast_enabled(device_type):
        return torch.autocast(device_type, enabled=False)
    return contextlib.nullcontext()


def _midpoint_from_sums(num: Tensor, den: Tensor, cv: Float64Curvature, dim: int, out_dtype: torch.dtype) -> Tensor:
    r"""The shared last step of the gyromidpoints: :math:`\tfrac12 \otimes_c z`, :math:`z = \text{num}/\text{den}`.

    ``num: (..., D)`` (input dtype, float32 for 16-bit inputs: :func:`_sum_dtype`) is :math:`\sum_i w_i \lambda_i x_i`, ``den: (..., 1)`` (float64)
    :math:`\sum_i w_i (\lambda_i - 1)`. Weights that are all zero (``den = 0``) give the origin, with a zero
    gradient (the midpoint's direction has no limit there); otherwise ``den`` is floored at ``TINY`` and ``1/den``
    capped at the dtype's largest float.
    :math:`\tfrac12 \otimes_c z = z / (1 + \sqrt{1 - c\|z\|^2})`, with :math:`\sqrt c\|z\| \le 1` enforced and
    the result capped at the default boundary.
    """
    dtype = num.dtype
    inv = (1.0 / torch.clamp_min(den, TINY)).clamp_max(largest(dtype))
    z = num * torch.where(den > 0, inv, 0.0).to(dtype)  # all weights zero: the origin, with zero gradient
    rz = torch.clamp(cv.sqrt_c * norm64(z, dim), max=1.0)
    half = 1.0 / (1.0 + torch.sqrt(torch.clamp_min(1.0 - rz.square(), gap_floor(out_dtype))))
    f = half * _saturation_clip(rz * half, out_dtype)
    return _inside((z * f.to(dtype)).to(out_dtype), cv, dim)


def attention_midpoint(x: Tensor, weights: Tensor, *, c: float | Tensor = 1.0) -> Tensor:
    r"""``M`` weighted gyromidpoints of the same ``N`` points, one per row of ``weights``, by matrix products:

    .. math:: m_j = \tfrac12 \otimes_c \frac{\sum_i w_{ji} \lambda^c_{x_i} x_i}{\sum_i w_{ji} (\lambda^c_{x_i} - 1)}
              = \tfrac12 \otimes_c \frac{\big(W (\lambda \circ X)\big)_j}{\big(W (\lambda - \mathbf 1)\big)_j},

    the formula of :func:`weighted_midpoint`: equal to ``weighted_midpoint(x.unsqueeze(-3), weights)`` to
    rounding, without its ``(..., M, N, D)`` intermediate. The conformal factors :math:`\lambda` are float64
    per-row scalars, cast to the input dtype to scale the points; the numerator is one ``(M, N) @ (N, D)`` product
    in the input dtype (float32 for 16-bit inputs, and never autocast to 16 bits), the denominator a float64 ``(M, N) @ (N, 1)`` product; the result is capped at the
    default boundary. This is the aggregation step of :class:`hypgeo.nn.HyperbolicAttention` and
    :class:`hypgeo.nn.PoincareMultiheadAttention`. Shimizu et al. ("Hyperbolic Neural Networks++", ICLR 2021,
    multi-head attention) compute their Poincare weighted midpoint with the same two matrix products.

    ``x: (..., N, D)`` points; ``weights: (..., M, N)`` non-negative, batch dims broadcasting against those of
    ``x``; a tensor ``c`` broadcasts against ``(..., 1, 1)``. Returns ``(..., M, D)``. A row of zero weights
    gives the origin with a zero gradient (the midpoint has no limit as the weights go to zero); rows of tiny
    positive weights have unbounded gradients: mask such rows out or give them weights.
    """
    check_vectors(-1, x=x)
    check_vectors(-1, weights=weights)
    if x.dim() < 2 or weights.dim() < 2 or not same_size(weights.shape[-1], x.shape[-2]):
        raise ValueError(
            f"attention_midpoint needs x: (..., N, D) and weights: (..., M, N) with the same N, got shapes "
            f"{tuple(x.shape)} and {tuple(weights.shape)}"
        )
    cv = as_curvature(c, x, unit_axes=(-2, -1))
    dtype = result_dtype(x, weights)
    x = x.to(dtype)
    lam = 2.0 / gap(sq_norm64(x, -1), cv, dtype)  # (..., N, 1)
    acc = _sum_dtype(dtype)
    # Never under autocast: the Klein-coordinate sum of far points has norm within 1e-6 of 1 at radius 15, and a
    # 16-bit product's rounding (2^-9) of it would move the midpoint to the boundary (benchmarks/mixed_precision.py)
    with _no_autocast(x.device.type):
        num = weights.to(acc) @ (x.to(acc) * lam.to(acc))
    den = weights.to(_F64) @ (lam - 1.0)  # (..., M, 1); float64 products are never autocast
    return _midpoint_from_sums(num, den, cv, -1, dtype)


def dist2plane(
    x: Tensor,
    p: Tensor,
    a: Tensor,
    *,
    c: float | Tensor = 1.0,
    dim: int = -1,
    keepdim: bool = False,
    signed: bool = False,
) -> Tensor:
    r"""Distance from ``x`` to the gyroplane through ``p`` with normal ``a`` (a tangent vector at ``p``)
    [HNN eq. 25 / Theorem 5]:

    .. math:: d_c(x, \tilde H_{a,p}) = \frac{1}{\sqrt c}\operatorname{asinh}\Big(
              \frac{2\sqrt c\,|\langle z, a\rangle|}{(1 - c\|z\|^2)\,\|a\|}\Big),\qquad z = (-p) \oplus_c x.

    ``z`` is never formed (it may lie beyond the representable boundary while the distance is still moderate):
    with ``s = x - p``, :math:`z = (g_p s - c\|s\|^2 p)/D` and :math:`1 - c\|z\|^2 = g_p g_x / D`
    (:func:`_gyro_factors`, ``D = g_p g_x + c|s|^2``), so ``D`` cancels and

    .. math:: \frac{2\sqrt c\,\langle z, a\rangle}{(1 - c\|z\|^2)\|a\|}
              = \frac{2\sqrt c\,(g_p\langle s, a\rangle - c\|s\|^2\langle p, a\rangle)}{g_p\, g_x\, \|a\|}.

    Every term is evaluated in float64 (inputs below float64 are upcast first, so the products are exact).
    ``signed`` keeps the sign of :math:`\langle z, a\rangle`. ``x, p, a: (..., D)`` -> ``(...)`` in the
    promoted dtype of the three.
    """
    check_vectors(dim, x=x, p=p, a=a)
    cv = as_curvature(c, x, p, a, dim=dim)
    dtype = result_dtype(x, p, a)
    x64, p64, a64 = x.to(_F64), p.to(_F64), a.to(_F64)
    gp = gap(sq_norm64(p64, dim), cv, dtype)
    gx = gap(sq_norm64(x64, dim), cv, dtype)
    s = x64 - p64
    num = gp * dot64(s, a64, dim) - cv.c * sq_norm64(s, dim) * dot64(p64, a64, dim)
    na = torch.clamp_min(norm64(a64, dim), TINY)
    arg = 2.0 * cv.sqrt_c * num / (gp * gx * na)
    if not signed:
        arg = arg.abs()
    return _finish(torch.asinh(arg) / cv.sqrt_c, dtype, dim, keepdim)

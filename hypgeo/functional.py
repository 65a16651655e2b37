r"""Functional forms of the layers of :mod:`hypgeo.nn` that are compositions rather than ball primitives.

Like ``torch.nn.functional`` beside ``torch.nn``: the layers own the parameters and call these functions; the
ball primitives they are made of (Mobius addition, exp/log maps, distances, gyromidpoints) live in
:mod:`hypgeo.poincare`. Most follow Shimizu, Mukuta and Harada, "Hyperbolic Neural Networks++", ICLR 2021
(cited as [HNN++, "section title"]: the section titles, not numbers).

Conventions as in :mod:`hypgeo.poincare`: ``c`` a positive number or a float64-castable tensor broadcasting
against ``(..., 1)``; every function returning points returns them inside the default boundary of their dtype;
per-output scalars (the signed hyperplane distances, their ``asinh``/``sinh``) are computed in float64.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from torch import Tensor

from hypgeo import poincare
from hypgeo._boundary import gap
from hypgeo._limits import TINY
from hypgeo._norms import sq_norm64
from hypgeo._numerics import as_curvature, check_vectors, result_dtype, same_size

__all__ = ["unidirectional_mlr", "poincare_fc", "beta_split", "beta_concat"]

_F64 = torch.float64


def _check_planes(x: Tensor, z: Tensor, r: Tensor | None) -> None:
    check_vectors(-1, x=x)
    if not isinstance(z, Tensor) or z.dim() != 2 or not z.is_floating_point():
        raise ValueError(f"z must be a floating (K, D) tensor of hyperplane directions, got {_describe(z)}")
    if not same_size(z.shape[-1], x.shape[-1]):
        raise ValueError(f"z of shape {tuple(z.shape)} takes points of size {z.shape[-1]}, x has shape {tuple(x.shape)}")
    if r is not None and (not isinstance(r, Tensor) or r.dim() != 1 or not same_size(r.shape[0], z.shape[0])):
        raise ValueError(f"r must be a (K,) tensor of hyperplane offsets with K = {z.shape[0]}, got {_describe(r)}")


def _describe(t) -> str:
    return f"shape {tuple(t.shape)}, dtype {t.dtype}" if isinstance(t, Tensor) else type(t).__name__


def unidirectional_mlr(x: Tensor, z: Tensor, r: Tensor | None = None, *, c: float | Tensor = 1.0) -> Tensor:
    r"""HNN++'s Poincare multinomial logistic regression in its unidirectional reparametrisation [HNN++, "Poincare multinomial logistic regression"]:

    .. math:: v_k(x) = \frac{2\|z_k\|}{\sqrt c}\operatorname{asinh}\Big(\lambda^c_x\sqrt c\,\langle x, [z_k]\rangle
              \cosh(2\sqrt c\,r_k) - (\lambda^c_x - 1)\sinh(2\sqrt c\,r_k)\Big),
              \qquad [z_k] = z_k/\|z_k\|,

    the signed distance from ``x`` to the gyroplane :math:`H_k` through :math:`q_k = \exp^c_0(r_k [z_k])` with
    normal :math:`z_k` (transported from the origin), times :math:`\lambda^c_{q_k}\|a_k\| = 2\|z_k\|`: the logit
    of :class:`hypgeo.nn.HypMLR` with ``offset = r_k [z_k]`` and ``normal = z_k`` (K(D + 1) numbers instead of 2KD
    for the same set of logit functions). Evaluated in float64 (the two terms cancel for points near the plane,
    each of size :math:`\lambda_x`, up to 1e6 at radius 15); a zero ``z_k`` gives ``v_k = 0``.

    ``x: (..., D)`` ball points, ``z: (K, D)``, ``r: (K,)`` or None (planes through the origin) -> ``(..., K)``
    in the promoted dtype of ``x`` and ``z``.
    """
    _check_planes(x, z, r)
    cv = as_curvature(c, x)
    dtype = result_dtype(x, z)
    return _mlr64(x, z, r, cv, dtype).to(dtype)


def _mlr64(x: Tensor, z: Tensor, r: Tensor | None, cv, dtype: torch.dtype) -> Tensor:
    """:func:`unidirectional_mlr` in float64, ``(..., K)``."""
    lam = 2.0 / gap(sq_norm64(x, -1), cv, dtype)  # (..., 1)
    z64 = z.to(_F64)
    zn = torch.clamp_min(torch.linalg.vector_norm(z64, dim=-1), TINY)  # (K,)
    xz = x.to(_F64) @ (z64 / zn.unsqueeze(-1)).transpose(0, 1)  # (..., K): <x, [z_k]>
    arg = lam * cv.sqrt_c * xz
    if r is not None:
        rho = 2.0 * cv.sqrt_c * r.to(_F64)
        arg = arg * torch.cosh(rho) - (lam - 1.0) * torch.sinh(rho)
    return 2.0 * zn / cv.sqrt_c * torch.asinh(arg)


def poincare_fc(x: Tensor, z: Tensor, r: Tensor | None = None, *, c: float | Tensor = 1.0) -> Tensor:
    r"""HNN++'s Poincare fully-connected layer [HNN++, "Poincare fully-connected layer"]:

    .. math:: y = \frac{w}{1 + \sqrt{1 + c\|w\|^2}}, \qquad w_k = \frac{1}{\sqrt c}\sinh\big(\sqrt c\, v_k(x)\big),

    with :math:`v_k` the signed distances of :func:`unidirectional_mlr`: the output's k-th coordinate hyperplane
    (through the origin, normal :math:`e_k`) is at signed distance :math:`v_k(x)` from ``y``. (``w`` is the
    spatial part of a hyperboloid point and ``y`` its Poincare image.) Evaluated without overflow: with
    :math:`u = \sqrt c\,v` and :math:`m = \max_k |u_k|`,
    :math:`\sqrt c\,y = \tilde w / (e^{-m} + \sqrt{e^{-2m} + \|\tilde w\|^2})`, :math:`\tilde w_k = e^{-m}\sinh u_k`,
    all in float64; the result is capped at the default boundary of its dtype.

    ``x: (..., D)`` ball points, ``z: (K, D)``, ``r: (K,)`` or None -> ``(..., K)`` ball points.
    """
    _check_planes(x, z, r)
    cv = as_curvature(c, x)
    dtype = result_dtype(x, z)
    u = cv.sqrt_c * _mlr64(x, z, r, cv, dtype)
    m = u.detach().abs().amax(dim=-1, keepdim=True)  # the scale cancels exactly: no gradient is lost
    w = 0.5 * (torch.exp(u - m) - torch.exp(-u - m))
    em = torch.exp(-m)
    y = w / (cv.sqrt_c * (em + torch.sqrt(em.square() + w.square().sum(dim=-1, keepdim=True))))
    return poincare.project(y.to(dtype), c=c)


def _width(t: Tensor, dim: int) -> int:
    """``t.shape[dim]`` as a Python int. Under ``torch.jit.trace`` sizes are tensors, and the Beta constants are
    computed from this width on the host: a vector width is fixed by the model's weights, so baking it into the
    trace is correct, and the tracer's warning about it is silenced."""
    if torch.jit.is_tracing():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            return int(t.shape[dim])
    return t.shape[dim]


def _log_beta(n: int) -> float:
    """``log B(n/2, 1/2)`` (Euler's Beta function)."""
    return math.lgamma(n / 2) + math.lgamma(0.5) - math.lgamma((n + 1) / 2)


def _check_sizes(sizes: Sequence[int]) -> list[int]:
    if isinstance(sizes, (int, Tensor)) or not isinstance(sizes, Sequence) or len(sizes) == 0:
        raise ValueError(f"sizes must be a non-empty sequence of positive ints, got {sizes!r}")
    for s in sizes:
        if isinstance(s, bool) or not isinstance(s, int) or s <= 0:
            raise ValueError(f"sizes must be positive ints, got {list(sizes)!r}")
    return list(sizes)


def beta_split(x: Tensor, sizes: Sequence[int], *, c: float | Tensor = 1.0, dim: int = -1) -> tuple[Tensor, ...]:
    r"""HNN++'s Poincare beta-split [HNN++, "beta-splitting and beta-concatenation"]: split ``x`` of width ``n`` into points of widths
    :math:`n_1 + \dots + n_N = n`,

    .. math:: y_i = \exp^c_0\Big(\frac{B(n_i/2, 1/2)}{B(n/2, 1/2)}\, v_i\Big),
              \qquad (v_1, \dots, v_N) = \log^c_0(x),

    with Euler's Beta function :math:`B`. For tangent vectors of i.i.d. standard normal coordinates
    :math:`E\|v\| = \sqrt{2\pi}/B(n/2, 1/2)` exactly, so the ratio gives each part the expected norm of the whole
    (splitting does not pull the parts towards the origin). The inverse of :func:`beta_concat`.

    ``x: (..., n, ...)`` with the vector axis ``dim``; ``sizes``: positive ints summing to ``n``. Returns one
    tensor per size, the vector axis of size ``n_i``, each inside the ball.
    """
    check_vectors(dim, x=x)
    sizes = _check_sizes(sizes)
    if not same_size(sum(sizes), x.shape[dim]):
        raise ValueError(f"sizes {sizes} sum to {sum(sizes)}, but x of shape {tuple(x.shape)} has {x.shape[dim]} along dim={dim}")
    n = sum(sizes)
    parts = poincare.logmap0(x, c=c, dim=dim).split(sizes, dim=dim)
    return tuple(
        poincare.expmap0(v * math.exp(_log_beta(ni) - _log_beta(n)), c=c, dim=dim) for v, ni in zip(parts, sizes)
    )


def beta_concat(xs: Sequence[Tensor], *, c: float | Tensor = 1.0, dim: int = -1) -> Tensor:
    r"""HNN++'s Poincare beta-concatenation [HNN++, "beta-splitting and beta-concatenation"] of points :math:`x_i` of widths :math:`n_i`,
    :math:`n = \sum_i n_i`:

    .. math:: y = \exp^c_0\Big(\Big(\frac{B(n/2, 1/2)}{B(n_1/2, 1/2)} \log^c_0 x_1, \dots,
              \frac{B(n/2, 1/2)}{B(n_N/2, 1/2)} \log^c_0 x_N\Big)\Big),

    the inverse of :func:`beta_split` (``beta_concat(beta_split(x, sizes)) == x`` to rounding).

    ``xs``: a non-empty sequence of tensors ``(..., n_i, ...)`` (vector axis ``dim``) with equal other axes.
    Returns ``(..., n, ...)`` inside the ball.
    """
    if isinstance(xs, Tensor) or not isinstance(xs, Sequence) or len(xs) == 0:
        raise ValueError(f"xs must be a non-empty sequence of point tensors, got {type(xs).__name__}")
    for i, t in enumerate(xs):
        check_vectors(dim, **{f"xs[{i}]": t})
    sizes = [_width(t, dim) for t in xs]
    n = sum(sizes)
    tangents = [
        poincare.logmap0(t, c=c, dim=dim) * math.exp(_log_beta(n) - _log_beta(ni)) for t, ni in zip(xs, sizes)
    ]
    return poincare.expmap0(torch.cat(tangents, dim=dim), c=c, dim=dim)

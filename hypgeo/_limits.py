"""Constants and dtype limits of hypgeo: the only home of its eps constants.

* The default boundary of the ball of curvature ``-c`` is ``sqrt(c)|x| <= 1 - eps(dtype)``: two float steps
  below the sphere, the largest radius a point can keep after componentwise rounding. It allows a hyperbolic
  distance from the origin of ``ln(2/eps - 1)/sqrt(c)``: 16.6 in float32, 36.7 in float64.
  In float64 the stored point's own rounding moves its gap by a few ulps, so a point put on the boundary
  measures 35.8-37 from the origin (36.3 at c = 1); float32 points are resolved exactly.
* Inputs on or outside the sphere never produce NaN or Inf: the gap ``1 - c|x|^2`` is floored at ``eps(dtype)/2``
  (a point just beyond the last float below the sphere), so such points behave like points at distance
  ``ln(8/eps)/sqrt(c)``.
* Ratios such as ``tanh(t)/t`` and ``asinh(t)/t`` are evaluated with ``|t|`` floored at :data:`TINY`
  (:mod:`hypgeo._ratios`).

See ``docs/numerics.md``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["TINY", "boundary_margin", "min_gap", "gap_floor", "max_norm", "max_radius", "radius_to_norm"]

#: Floor for the absolute argument of the float64 ratios ``asinh(t)/t`` and ``tanh(t)/t``. Both equal 1 to
#: float64 precision for ``|t| < 1e-8``, so any floor far below that is exact; 1e-150 keeps its square normal.
TINY = 1e-150


def boundary_margin(dtype: torch.dtype) -> float:
    """Default distance of the boundary from the unit sphere, in the rescaled norm ``sqrt(c)|x|``.

    ``eps(dtype)`` (the float spacing above 1) is two float steps below 1: 2**-23 in float32, 2**-52 in float64.
    """
    return float(torch.finfo(dtype).eps)


def min_gap(dtype: torch.dtype) -> float:
    """The gap ``1 - c|x|^2`` of a point on the default boundary: ``1 - (1 - eps)^2``."""
    eps = boundary_margin(dtype)
    return eps * (2.0 - eps)


def gap_floor(dtype: torch.dtype) -> float:
    """Floor applied to the gap ``1 - c|x|^2`` of inputs, so points on or outside the sphere stay finite:
    ``eps(dtype) / 2`` (see the module docstring)."""
    return 0.5 * boundary_margin(dtype)


def max_norm(c: float | Tensor, dtype: torch.dtype) -> float | Tensor:
    """Default maximum Euclidean norm of a point of the ball of curvature ``-c`` in ``dtype``:
    ``(1 - eps(dtype)) / sqrt(c)``. ``c``: a positive float or a tensor (returned as a tensor)."""
    m = 1.0 - boundary_margin(dtype)
    if isinstance(c, Tensor):
        return m / torch.sqrt(c)
    return m / math.sqrt(c)


def max_radius(c: float | Tensor, dtype: torch.dtype) -> float | Tensor:
    """Hyperbolic distance from the origin of a point on the default boundary:
    ``(2/sqrt c) artanh(1 - eps) = ln((2 - eps)/eps) / sqrt(c)``; 16.64 (float32), 36.74 (float64) at c = 1."""
    eps = boundary_margin(dtype)
    r = math.log((2.0 - eps) / eps)
    if isinstance(c, Tensor):
        return r / torch.sqrt(c)
    return r / math.sqrt(c)


def radius_to_norm(radius: float | Tensor, c: float | Tensor) -> float | Tensor:
    """Euclidean norm of a point at hyperbolic distance ``radius`` from the origin: ``tanh(sqrt(c) r / 2)/sqrt(c)``."""
    if isinstance(radius, Tensor) or isinstance(c, Tensor):
        c_t = torch.as_tensor(c, dtype=torch.float64)
        sc = torch.sqrt(c_t)
        return torch.tanh(sc * torch.as_tensor(radius, dtype=torch.float64) / 2) / sc
    sc = math.sqrt(c)
    return math.tanh(sc * radius / 2) / sc

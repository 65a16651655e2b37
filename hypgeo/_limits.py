"""Constants and dtype limits of hypgeo: the only home of its eps constants.

* The default boundary of the ball of curvature ``-c`` is ``sqrt(c)|x| <= 1 - eps(dtype)``: two float steps
  below the sphere, the largest radius a point can keep after componentwise rounding. It allows a hyperbolic
  distance from the origin of ``ln(2/eps - 1)/sqrt(c)``: 16.6 in float32, 36.7 in float64.
  In float64 the stored point's own rounding moves its gap by a few ulps, so a point put on the boundary
  measures 35.8-37 from the origin (36.3 at c = 1); float32 points are resolved exactly.
* Finite inputs on or outside the sphere never produce NaN or Inf: the gap ``1 - c|x|^2`` is floored at ``eps(dtype)/2``
  (a point just beyond the last float below the sphere), so such points behave like points at distance
  ``ln(8/eps)/sqrt(c)``.
* Ratios such as ``tanh(t)/t`` and ``asinh(t)/t`` are evaluated with ``|t|`` floored at :data:`TINY`
  (:mod:`hypgeo._ratios`).
* "Inside the ball" has one definition, :func:`inside_ball`: a finite float64 rescaled norm ``sqrt(c)|x|`` below
  ``1 + slack``, with ``slack = 0`` (the open ball) for the checks before a division by the gap and
  :data:`NORM64_ROUNDING` for points a distribution is handed.
* Positive float64 quantities that may underflow to 0 before a division or a logarithm are floored at
  :data:`POSITIVE_FLOOR64`.
* The float64 norms of :mod:`hypgeo._norms` recompute the rows below :data:`SMALL_NORM64` from a rescaled copy, and
  the norm's gradient rewrites the float64 rows below :data:`TINY64` (a subnormal norm).
* A dtype's own limits are read through :func:`machine_eps`, :func:`largest` and :func:`smallest_normal`, and the
  single pass of the boundary clamp shrinks by :data:`ONE_PASS_SHRINK`.

A private module: it exports nothing (``__all__ = []``), and the modules of hypgeo import its names by name.
See ``docs/numerics.md``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__: list[str] = []


def machine_eps(dtype: torch.dtype) -> float:
    """``eps(dtype)``: the spacing of the floats of ``dtype`` above 1 (2**-10 float16, 2**-7 bfloat16, 2**-23
    float32, 2**-52 float64)."""
    return float(torch.finfo(dtype).eps)


def largest(dtype: torch.dtype) -> float:
    """The largest finite float of ``dtype`` (65504 float16, 3.4e38 float32 and bfloat16, 1.8e308 float64): the cap of a
    per-row factor cast to ``dtype``, so that the cast never makes an infinity; ``-largest(dtype)`` is the most
    negative finite float (a masked score)."""
    return float(torch.finfo(dtype).max)


def smallest_normal(dtype: torch.dtype) -> float:
    """The smallest positive normal float of ``dtype`` (6.1e-5 float16, 1.2e-38 float32 and bfloat16, 2.2e-308
    float64): a floor for a norm that divides, and the test of a factor that would keep only the few bits of a
    subnormal number."""
    return float(torch.finfo(dtype).tiny)


#: Floor for the absolute argument of the float64 ratios ``asinh(t)/t`` and ``tanh(t)/t``. Both equal 1 to
#: float64 precision for ``|t| < 1e-8``, so any floor far below that is exact; 1e-150 keeps its square normal.
TINY = 1e-150

#: Floor of a float64 quantity that is positive in exact arithmetic but may underflow to 0 (or round to 0) before
#: it divides or its logarithm is taken (the Riemannian normal's sampler: masses, integrals, slopes, densities and
#: its uniform draws). 1e-300 is below every value that carries information there and above float64's smallest
#: normal number (2.2e-308), so its reciprocal (1e300) and its logarithm (-690.8) are finite.
POSITIVE_FLOOR64 = 1e-300

#: The largest norm of a hyperboloid point's space part that :mod:`hypgeo.lorentz` returns from float64 inputs
#: (radius about 345 at c = 1): its distances multiply two such norms and sum D products of coordinate
#: differences and sums, which stay below float64's largest (1.8e308) for D up to about 1e7.
LORENTZ_SPACE_MAX64 = 1e150

#: The largest float64 below 1, ``1 - 2**-53``: the upper clamp of a uniform draw fed to an inverse CDF that is
#: infinite at 1.
BELOW_ONE64 = 1.0 - 2.0**-53

#: Slack of :func:`inside_ball` for points handed to a distribution of :mod:`hypgeo.distributions` (its ``loc``,
#: and a ``log_prob`` value checked against the support): the rounding of a float64 rescaled norm ``sqrt(c)|x|``
#: measured again from a point's coordinates. Measured that way on CPU, the float64 outputs of the ops of
#: :mod:`hypgeo.poincare` lie on or inside the default boundary ``1 - eps`` (``expmap0``, ``project``,
#: ``mobius_add``, ``expmap`` of far points, D from 2 to 100, c from 0.1 to 9); a point bounded under another
#: rounding (another reduction order or device, a curvature rounded otherwise) is accepted up to 4 eps(float64)
#: = 8.9e-16 above the sphere, and a point measuring ``1 + 8.9e-16`` or more is refused.
NORM64_ROUNDING = 4 * machine_eps(torch.float64)

#: float64's smallest normal number (2.2e-308): a float64 norm below it is a subnormal of fewer than 52 bits, so
#: the factor ``g / |x|`` of its gradient is not a faithful float64 number; :func:`hypgeo._norms.norm_grad`
#: rewrites such rows from their direction.
TINY64 = smallest_normal(torch.float64)

#: Below this float64 norm the float64 squares of a float64 row are subnormal (or 0), so ``vector_norm`` loses
#: bits; :func:`hypgeo._norms.eager_norm64` recomputes such rows from a rescaled copy. 2**-510, whose square
#: 2**-1020 is still normal (float64's smallest normal number is 2**-1022).
SMALL_NORM64 = 2.0**-510

#: Extra factor of the single pass of :func:`hypgeo._boundary.clamp_inside_` (traced and transformed programs),
#: by dtype, so that one pass suffices: rounding the factor and then each coordinate of ``y f`` to the dtype can
#: lengthen a row by at most ``(1 + eps/2)^2 < 1/(1 - 1.5 eps)``, and the float64 norm that found the row beyond
#: ``m`` is itself off by a few float64 ulps; ``1 - 2 eps - 16 eps_64`` covers both. (``m / n`` alone rounds to 1
#: for a row a fraction of an ulp beyond ``m`` and leaves it there.)
ONE_PASS_SHRINK = {
    dt: 1.0 - 2.0 * machine_eps(dt) - 16.0 * machine_eps(torch.float64)
    for dt in (torch.float16, torch.bfloat16, torch.float32, torch.float64)
}


def inside_ball(rescaled_norm: Tensor, *, slack: float = 0.0) -> Tensor:
    r"""Which points are inside the ball: the one definition of hypgeo's checks.

    A point ``x`` of the ball :math:`\{x : c\|x\|^2 < 1\}` is inside when its rescaled norm
    :math:`r = \sqrt c\,\|x\|`, measured in float64, is finite and below ``1 + slack``:

    .. math:: \operatorname{inside}(r) = [\,r \text{ finite}\,] \wedge [\,r < 1 + \text{slack}\,]

    (elementwise; NaN and Inf are outside). The tolerance, by caller:

    * ``slack = 0`` (the open ball): :meth:`hypgeo.PoincareBall.check_point` and the input checks of
      :mod:`hypgeo.lorentz`, whose maps divide by the gap :math:`1 - c\|x\|^2` and need it positive. With
      ``slack = 0`` the test on the square :math:`r^2 = c\|x\|^2` is the same test (:math:`r < 1 \iff r^2 < 1`
      for :math:`r \ge 0`), which is what :mod:`hypgeo.lorentz` passes: the float64 gap it divides by.
    * ``slack =`` :data:`NORM64_ROUNDING`: the parameter and support checks of :mod:`hypgeo.distributions`, which
      accept a point an op put on the default boundary once its norm is measured again.

    Args:
        rescaled_norm: float64 rescaled norms :math:`\sqrt c\,\|x\|`, any shape ``(...)``.
        slack: a finite float ``>= 0``.

    Returns:
        a bool tensor of the shape of ``rescaled_norm``.

    Raises:
        ValueError: ``slack`` negative, not finite or not a number, naming it.
    """
    if isinstance(slack, bool) or not isinstance(slack, (int, float)) or not (0.0 <= slack < math.inf):
        raise ValueError(f"inside_ball: slack must be a finite float >= 0, got {slack!r}")
    return torch.isfinite(rescaled_norm) & (rescaled_norm < 1.0 + slack)


def boundary_margin(dtype: torch.dtype) -> float:
    """Default distance of the boundary from the unit sphere, in the rescaled norm ``sqrt(c)|x|``.

    ``eps(dtype)`` (the float spacing above 1) is two float steps below 1: 2**-23 in float32, 2**-52 in float64.
    """
    return machine_eps(dtype)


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

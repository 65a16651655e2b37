r"""Normal distributions on the Poincare ball of curvature ``-c``, as ``torch.distributions.Distribution``\ s.

Both distributions have an event ``(D,)`` (a point of the ball) and a batch shape broadcast from their parameters.
``log_prob`` is a density with respect to the **Riemannian volume** of the ball,
:math:`d\mathrm{vol}(z) = (\lambda^c_z)^D\,dz` with :math:`\lambda^c_z = 2/(1 - c\|z\|^2)` (so
:math:`\int p(z)\,(\lambda^c_z)^D\,dz = 1` over the ball, in Euclidean coordinates ``dz``).

* :class:`WrappedNormal` (Nagano et al., "A wrapped normal distribution on hyperbolic space for gradient-based
  learning", ICML 2019; Mathieu et al., "Continuous hierarchical representations with Poincare variational
  auto-encoders", NeurIPS 2019): a Gaussian in the tangent space at ``loc`` pushed onto the ball by
  the exponential map.
* :class:`RiemannianNormal` (Said et al., "Riemannian Gaussian distributions on the space of symmetric positive
  definite matrices", 2017; Mathieu et al. 2019, with the normaliser in their appendix): the maximum-entropy density
  :math:`\propto \exp(-d_c(\mu, z)^2 / 2\sigma^2)`.

Numerics follow :mod:`hypgeo._norms`: distances and tangent vectors come from :mod:`hypgeo.poincare` in the
input dtype, and every per-distribution or per-sample scalar (radii, log-Jacobians, normalisers) is computed in
float64, then cast back. See ``docs/distributions.md`` for the measured accuracy and the sampler's cost.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from hypgeo import poincare as P
from hypgeo._limits import BELOW_ONE64, NORM64_ROUNDING, POSITIVE_FLOOR64, inside_ball, smallest_normal
from hypgeo._numerics import as_curvature

__all__ = ["WrappedNormal", "RiemannianNormal"]

_F64 = torch.float64
_LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------------------------------------------
# float64 scalar helpers (private: they are only needed here)
# ---------------------------------------------------------------------------------------------------------------

#: Taylor coefficients of :math:`\log(\sinh y / y) = \sum_k 2^{2k} B_{2k} y^{2k} / (2k\,(2k)!)` (Bernoulli numbers
#: ``B_{2k}``), k = 1..10; used for ``|y| < 0.5`` (truncation below 1e-17 of the sum there; above 0.5 the direct form
#: loses at most a factor 13 to cancellation).
_LOG_SINHC_SERIES = (
    1 / 6, -1 / 180, 1 / 2835, -1 / 37800, 1 / 467775, -691 / 3831077250, 2 / 127702575, -3617 / 2605132530000,
    43867 / 350813659321125, -174611 / 15313294652906250,
)

#: Taylor coefficients of :math:`y\coth y - 1 = \sum_k 2^{2k} B_{2k} y^{2k} / (2k)!`, k = 1..10 (``|y| < 0.5``).
_YCOTH_SERIES = (
    1 / 3, -1 / 45, 2 / 945, -1 / 4725, 2 / 93555, -1382 / 638512875, 4 / 18243225, -3617 / 162820783125,
    87734 / 38979295480125, -349222 / 1531329465290625,
)

_SERIES_CUT = 0.5


def _even_series(y2: Tensor, coefs: tuple[float, ...]) -> Tensor:
    """``sum_k coefs[k-1] y^{2k}`` by Horner's rule in ``y2 = y^2``."""
    acc = torch.zeros_like(y2)
    for a in reversed(coefs):
        acc = (acc + a) * y2
    return acc


def _log_sinhc(y: Tensor) -> Tensor:
    r""":math:`\log(\sinh y / y)` for ``y >= 0`` (float64): the series below 0.5, else
    :math:`y + \log(1 - e^{-2y}) - \log(2y)`; no overflow at any ``y``, relative error ~1e-15."""
    small = y < _SERIES_CUT
    ys = torch.where(small, y, 0.0)
    yb = torch.where(small, 1.0, y)
    big = yb + torch.log(-torch.expm1(-2.0 * yb)) - torch.log(2.0 * yb)
    return torch.where(small, _even_series(ys.square(), _LOG_SINHC_SERIES), big)


def _ycoth_m1(y: Tensor) -> Tensor:
    r""":math:`y\coth y - 1` for ``y >= 0`` (float64), without the cancellation of the direct form near 0."""
    small = y < _SERIES_CUT
    ys = torch.where(small, y, 0.0)
    yb = torch.where(small, 1.0, y)
    return torch.where(small, _even_series(ys.square(), _YCOTH_SERIES), yb / torch.tanh(yb) - 1.0)


def _batch_scalar(v: float | Tensor) -> float | Tensor:
    """A curvature-like value broadcasting against ``(..., 1)`` as one broadcasting against the batch ``(...)``."""
    return v.squeeze(-1) if isinstance(v, Tensor) and v.dim() > 0 else v


def _broadcast_points(loc: Tensor, value: Tensor) -> tuple[Tensor, Tensor]:
    """``loc`` and ``value`` expanded to one shape before a two-point op of :mod:`hypgeo.poincare`: the row-wise
    backward of those ops returns a wrong gradient for an input that is broadcast inside the op (measured on
    main at 6a33110: ``gradcheck(dist, (x: (2, 3), y: (4, 2, 3)))`` fails for ``x``); ``expand``'s own backward
    sums correctly."""
    if value.shape[-1:] != loc.shape[-1:]:
        raise ValueError(f"value of shape {tuple(value.shape)} is not a point of the {loc.shape[-1]}-dim ball")
    shape = torch.broadcast_shapes(loc.shape, value.shape)
    return loc.expand(shape), value.expand(shape)


def _in_support(rn: Tensor) -> Tensor:
    """Which rescaled float64 norms ``sqrt(c)|x|`` belong to points of the distributions' support: hypgeo's one
    test (:func:`hypgeo._limits.inside_ball`) with the slack :data:`hypgeo._limits.NORM64_ROUNDING`."""
    return inside_ball(rn, slack=NORM64_ROUNDING)


def _check_loc(loc: Tensor, c: float | Tensor) -> None:
    if not isinstance(loc, Tensor) or not loc.is_floating_point() or loc.dim() < 1:
        raise ValueError(f"loc must be a floating tensor of shape (..., D), got {loc!r}")
    if torch.compiler.is_compiling():
        return
    cv = as_curvature(c)
    rn = cv.sqrt_c * torch.linalg.vector_norm(loc.detach(), dim=-1, keepdim=True, dtype=_F64)
    ok = _in_support(rn)
    if not bool(ok.all()):
        worst = float(rn.detach().nan_to_num(float("inf")).max())
        raise ValueError(
            f"loc must lie inside the ball sqrt(c)|loc| < 1; got sqrt(c)|loc| up to {worst:.17g} "
            f"({int((~ok).sum())} of {ok.numel()} points)"
        )


def _check_scale(scale: Tensor) -> None:
    if torch.compiler.is_compiling():
        return
    ok = torch.isfinite(scale.detach()) & (scale.detach() > 0)
    if not bool(ok.all()):
        bad = scale.detach()[~ok].flatten()[:4].tolist()
        raise ValueError(f"scale must be finite and > 0, got values {bad}")


def _as_tensor(v: float | Tensor, like: Tensor, name: str) -> Tensor:
    if isinstance(v, Tensor):
        if not v.is_floating_point():
            raise ValueError(f"{name} must be a floating tensor or a float, got dtype {v.dtype}")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{name} must be a positive float or a tensor, got {v!r}")
    return torch.tensor(float(v), dtype=like.dtype, device=like.device)


class _Ball(constraints.Constraint):
    """Support of the distributions: points ``z: (..., D)`` with ``sqrt(c)|z| < 1`` (checked in float64, up to
    :data:`hypgeo._limits.NORM64_ROUNDING`: :func:`_in_support`)."""

    event_dim = 1

    def __init__(self, c: float | Tensor) -> None:
        self.c = c
        super().__init__()

    def check(self, value: Tensor) -> Tensor:
        rn = as_curvature(self.c).sqrt_c * torch.linalg.vector_norm(value, dim=-1, keepdim=True, dtype=_F64)
        return _in_support(rn).squeeze(-1)


class _BallNormal(Distribution):
    """What both normals share: ``loc`` on the ball, the curvature, the support, shapes and ``expand``."""

    has_rsample = True
    arg_constraints: dict = {}  # validated at construction (ValueError naming the parameter), see _check_*

    @staticmethod
    def _check_c(c: float | Tensor) -> None:
        as_curvature(c)
        if isinstance(c, Tensor) and c.dim() > 0 and c.shape[-1] != 1:
            raise ValueError(
                f"curvature c of shape {tuple(c.shape)} must broadcast against (..., 1) (one curvature per "
                "distribution, not per coordinate)"
            )

    def _init_common(self, loc: Tensor, c: float | Tensor, batch_shape: torch.Size, validate_args) -> None:
        self.loc = loc.expand(batch_shape + loc.shape[-1:])
        self.c = self._expand_c(c, batch_shape)
        super().__init__(batch_shape, loc.shape[-1:], validate_args=validate_args)

    @staticmethod
    def _c_batch_shape(c: float | Tensor) -> tuple[int, ...]:
        """The batch shape a curvature tensor (broadcasting against ``(..., 1)``) contributes."""
        return tuple(c.shape[:-1]) if isinstance(c, Tensor) and c.dim() > 0 else ()

    @staticmethod
    def _expand_c(c: float | Tensor, batch_shape: torch.Size) -> float | Tensor:
        return c.expand(batch_shape + (1,)) if isinstance(c, Tensor) and c.dim() > 0 else c

    @constraints.dependent_property(is_discrete=False, event_dim=1)
    def support(self) -> constraints.Constraint:
        return _Ball(self.c)

    @property
    def dim(self) -> int:
        """``D``, the dimension of the ball."""
        return self.event_shape[0]

    def _expand_into(self, new: "_BallNormal", batch_shape: torch.Size, scale: Tensor) -> "_BallNormal":
        new.loc = self.loc.expand(batch_shape + self.event_shape)
        new.scale = scale
        new.c = self._expand_c(self.c, batch_shape)
        Distribution.__init__(new, batch_shape, self.event_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    def _sqrt_c64(self) -> float | Tensor:
        """``sqrt(c)`` in float64 form, broadcasting against the batch shape."""
        return _batch_scalar(as_curvature(self.c).sqrt_c)


# ---------------------------------------------------------------------------------------------------------------
# Wrapped normal
# ---------------------------------------------------------------------------------------------------------------


class WrappedNormal(_BallNormal):
    r"""Wrapped normal :math:`\mathcal{WN}(\mu, \operatorname{diag}\sigma^2)` on the ball of curvature ``-c``.

    Sampling (Nagano et al. 2019; Mathieu et al. 2019): draw :math:`v \sim \mathcal N(0,
    \operatorname{diag}\sigma^2)` in the orthonormal frame :math:`e_i / \lambda^c_\mu` of the tangent space at
    :math:`\mu` (the parallel transport of the frame :math:`e_i / \lambda^c_0` at the origin) and map it to the ball:

    .. math:: z = \exp^c_\mu\big(v / \lambda^c_\mu\big).

    Density with respect to the Riemannian volume (change of variables through :math:`\exp^c_\mu`, whose Jacobian
    determinant in normal coordinates is :math:`(\sinh(\sqrt c\,r)/(\sqrt c\,r))^{D-1}`):

    .. math:: \log p(z) = \log\mathcal N\big(u; 0, \operatorname{diag}\sigma^2\big)
              - (D - 1)\log\frac{\sinh(\sqrt c\,r)}{\sqrt c\,r},\qquad
              u = \lambda^c_\mu \log^c_\mu(z),\quad r = \|u\| = d_c(\mu, z).

    ``loc: (..., D)`` inside the ball; ``scale``: positive, broadcasting against ``(..., D)`` (a diagonal
    ``(..., D)``, ``(..., 1)`` or a float for an isotropic one); ``c``: a positive float or a tensor (learnable)
    broadcasting against ``(..., 1)``. Batch shape: the broadcast of ``loc.shape[:-1]``, ``scale.shape[:-1]`` and
    ``c.shape[:-1]``; event shape ``(D,)``. A bad parameter raises ValueError naming it.

    With an isotropic ``scale`` this is the law of geoopt's ``PoincareBall.wrapped_normal`` (the same points for
    the same ``torch.randn`` draws).
    """

    def __init__(self, loc: Tensor, scale: float | Tensor, c: float | Tensor = 1.0, validate_args=None) -> None:
        self._check_c(c)
        _check_loc(loc, c)
        scale = _as_tensor(scale, loc, "scale")
        if scale.dim() > 0 and scale.shape[-1] not in (1, loc.shape[-1]):
            raise ValueError(
                f"scale of shape {tuple(scale.shape)} must broadcast against loc's (..., D) = {tuple(loc.shape)}: "
                f"its last size must be 1 or D = {loc.shape[-1]}"
            )
        _check_scale(scale)
        scale_batch = tuple(scale.shape[:-1]) if scale.dim() > 0 else ()
        batch_shape = torch.broadcast_shapes(loc.shape[:-1], scale_batch, self._c_batch_shape(c))
        self._init_common(loc, c, batch_shape, validate_args)
        self.scale = scale.expand(batch_shape + loc.shape[-1:])

    def expand(self, batch_shape, _instance=None) -> "WrappedNormal":
        new = self._get_checked_instance(WrappedNormal, _instance)
        batch_shape = torch.Size(batch_shape)
        return self._expand_into(new, batch_shape, self.scale.expand(batch_shape + self.event_shape))

    def rsample(self, sample_shape: torch.Size = torch.Size()) -> Tensor:
        """Reparameterised samples ``(*sample_shape, *batch_shape, D)``: differentiable in ``loc``, ``scale``
        and a tensor ``c``. Draws ``torch.randn`` of that shape in ``loc``'s dtype (the global generator)."""
        shape = self._extended_shape(sample_shape)
        eps = torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device)
        lam = P.conformal_factor(self.loc, c=self.c, keepdim=True)
        return P.expmap(self.loc.expand(shape), eps * self.scale / lam, c=self.c)

    def log_prob(self, value: Tensor) -> Tensor:
        """Log-density w.r.t. the Riemannian volume (formula in the class docstring), ``value: (..., D)`` ->
        ``(...)`` in ``value``'s dtype; the per-point scalars are summed in float64."""
        if self._validate_args:
            self._validate_sample(value)
        loc, value = _broadcast_points(self.loc, value)
        u = P.logmap(loc, value, c=self.c)  # (..., D), input dtype
        lam = P.conformal_factor(loc, c=self.c, keepdim=True).to(_F64)
        u64 = u.to(_F64) * lam
        scale64 = self.scale.to(_F64)
        r = torch.linalg.vector_norm(u64, dim=-1)
        gauss = -0.5 * (u64 / scale64).square().sum(-1) - torch.log(scale64).sum(-1) - 0.5 * self.dim * _LOG_2PI
        logdet = (self.dim - 1) * _log_sinhc(self._sqrt_c64() * r)
        return (gauss - logdet).to(value.dtype)

    def entropy(self, n_samples: int = 4096) -> Tensor:
        r"""Monte-Carlo estimate of the entropy, ``(...)``:

        .. math:: H = \sum_i \log\sigma_i + \tfrac D2(1 + \log 2\pi)
              + (D - 1)\,\mathbb E_{v \sim \mathcal N(0, \operatorname{diag}\sigma^2)}
                \log\frac{\sinh(\sqrt c\|v\|)}{\sqrt c\|v\|},

        the Gaussian part exact, the expectation (which does not depend on ``loc``) a mean over ``n_samples``
        fresh draws (float64; standard error about ``(D - 1) std / sqrt(n_samples)``). Differentiable in
        ``scale`` and a tensor ``c`` (reparameterised). Exact for ``D = 1``.
        """
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples must be a positive int, got {n_samples!r}")
        scale64 = self.scale.to(_F64)
        h = torch.log(scale64).sum(-1) + 0.5 * self.dim * (1.0 + _LOG_2PI)
        if self.dim > 1:
            eps = torch.randn((n_samples,) + self.scale.shape, dtype=_F64, device=self.scale.device)
            r = torch.linalg.vector_norm(eps * scale64, dim=-1)
            h = h + (self.dim - 1) * _log_sinhc(self._sqrt_c64() * r).mean(0)
        return h.to(self.loc.dtype)


# ---------------------------------------------------------------------------------------------------------------
# Riemannian normal: normaliser
# ---------------------------------------------------------------------------------------------------------------

#: The closed form of the radial integral is used where its condition number (sum of |terms| / sum) is below this;
#: it then loses at most ~4 of float64's 16 digits. Smaller ``sqrt(c) sigma`` uses the positive power series.
_MAX_CANCELLATION = 1e4
#: Series terms are kept until they fall below ``exp(-_SERIES_TAIL)`` of the largest (the remaining tail is a
#: geometric series of ratio <= 1/2 there, so the truncation error is below 2 exp(-40) ~ 1e-17 relative).
_SERIES_TAIL = 40.0


def _log_g_closed(a: np.ndarray, s: float) -> np.ndarray:
    """``log erfcx(-a s / sqrt 2)`` for Python floats (used once per dimension, to place the switch)."""
    out = []
    for ak in a:
        y = ak * s / math.sqrt(2.0)
        if y > 0:
            out.append(y * y + math.log1p(math.erf(y)))
        else:
            e = math.erfc(-y)  # erfcx(-y) = e^{y^2} erfc(-y) ~ 1 / (-y sqrt(pi)) once erfc underflows
            out.append(math.log(e) + y * y if e > POSITIVE_FLOOR64 else -math.log(-y * math.sqrt(math.pi)))
    return np.array(out)


def _log_sinh_power_coefs(n: int, count: int) -> np.ndarray:
    r"""Logs of the Taylor coefficients of :math:`\sinh^n t = \sum_m c_{n,m} t^m / m!` for
    ``m = n, n+2, ..., n+2(count-1)`` (the others vanish), by the positive recurrence that follows from
    :math:`(\sinh^n)'' = n^2\sinh^n + n(n-1)\sinh^{n-2}`:

    .. math:: c_{n,m+2} = n^2 c_{n,m} + n(n-1)\,c_{n-2,m},\qquad c_{0,m} = [m = 0],\quad c_{1,m} = [m \text{ odd}],

    run in log space over the levels ``n mod 2, ..., n`` at once (no cancellation: every term is positive, so the
    relative error grows only with the number of steps, ~1e-16 each). The binomial form
    :math:`2^n c_{n,m} = \sum_k (-1)^k \binom nk (n - 2k)^m` is the same number, computed without cancellation.
    """
    p = n % 2
    levels = np.arange(p, n + 1, 2, dtype=float)
    grow = 2.0 * np.log(np.maximum(levels, 1.0))
    feed = np.log(np.maximum(levels * (levels - 1.0), 1.0))
    cur = np.full(levels.shape, -np.inf)
    cur[0] = 0.0  # c_{p,p} = p! = 1
    first = (n - p) // 2  # the step at which m = n
    out = []
    for step in range(first + count):
        if step >= first:
            out.append(cur[-1])
        nxt = np.empty_like(cur)
        nxt[0] = cur[0] if p == 1 else -np.inf
        nxt[1:] = np.logaddexp(grow[1:] + cur[1:], feed[1:] + cur[:-1])
        cur = nxt
    return np.array(out)


@functools.lru_cache(maxsize=None)
def _radial_plan(n: int) -> tuple[float, tuple[float, ...]]:
    r"""For the radial integral of dimension ``D = n + 1``: the switch ``s*`` between the power series
    (``s < s*``) and the closed form (``s >= s*``), and the logs of the series coefficients
    :math:`A_{n,n+2j} = 2^n c_{n,n+2j} = \sum_k (-1)^k \binom nk (n-2k)^{n+2j}` (:func:`_log_sinh_power_coefs`),
    ``j = 0..J-1``.

    ``s*``: the first ``s`` on a 1.05-geometric grid from 1e-8 where the closed form's condition number
    :math:`\sum_k |t_k| / S` falls below :data:`_MAX_CANCELLATION`. ``J``: enough terms that, at ``s*``, the last
    is below ``exp(-_SERIES_TAIL)`` of the largest and the ratio of the last two below 1/2; the ratio
    :math:`T_{j+1}/T_j = (A_{m+2}/A_m)\,s^2/(m+2)` only falls with ``m`` (``A_{m+2}/A_m`` decreases to ``n^2``)
    and rises with ``s``, so the neglected tail is below 1e-17 of the sum for every ``s <= s*``.
    Cost: one-off per dimension, measured 0.08 s at D = 256 and 0.44 s at D = 1024 (2-core machine).
    """
    if n == 0:
        return 0.0, (0.0,)
    ks = np.arange(n + 1)
    a = (n - 2 * ks).astype(float)
    log_binom = np.array([math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1) for k in ks])
    count = 16
    log_a = n * math.log(2.0) + _log_sinh_power_coefs(n, count)

    def log_terms(s: float) -> np.ndarray:
        m = n + 2.0 * np.arange(len(log_a))
        return log_a + m * math.log(s / math.sqrt(2.0)) - np.array([math.lgamma(1 + v / 2) for v in m])

    def converged(t: np.ndarray) -> bool:
        return t[-1] < t.max() - _SERIES_TAIL and t[-1] - t[-2] < -math.log(2.0)

    def log_sum(v: np.ndarray) -> float:
        top = float(np.max(v))
        return top + math.log(float(np.sum(np.exp(v - top))))

    s_star = 1e-8
    while True:
        t = log_terms(s_star)
        if not converged(t):
            count *= 2
            log_a = n * math.log(2.0) + _log_sinh_power_coefs(n, count)
            continue
        if log_sum(log_binom + _log_g_closed(a, s_star)) - log_sum(t) <= math.log(_MAX_CANCELLATION):
            break
        s_star *= 1.05
    t = log_terms(s_star)
    keep = next(j for j in range(2, len(t) + 1) if converged(t[:j]))
    return s_star, tuple(float(v) for v in log_a[:keep])


def _log_radial(n: int, s: Tensor) -> tuple[Tensor, Tensor]:
    r"""``(log S(s), s S'(s) / S(s))`` (float64) for the radial integral of the Riemannian normal,

    .. math:: S(s) = \sum_{k=0}^{n} (-1)^k \binom nk\, e^{a_k^2 s^2/2}\big(1 + \operatorname{erf}(a_k s/\sqrt2)\big)
              = \sum_{j \ge 0} A_{n,n+2j}\, \frac{(s/\sqrt 2)^{n+2j}}{\Gamma(1 + (n+2j)/2)},\qquad a_k = n - 2k,

    so that :math:`\int_0^\infty e^{-r^2/2\sigma^2}\sinh^n(\sqrt c\,r)\,dr
    = 2^{-n}\sigma\sqrt{\pi/2}\,S(\sqrt c\sigma)`. The first (closed) form, from the appendix of Mathieu et al.
    2019, alternates in sign and cancels for small ``s``; the second follows from
    :math:`e^{y^2}(1 + \operatorname{erf} y) = \sum_m y^m/\Gamma(1 + m/2)` term by term, has
    positive terms only and converges fast for small ``s``. The switch ``s*`` comes from :func:`_radial_plan`.
    Terms are summed in log space (``erfcx`` for the negative ``a_k``), so nothing overflows for large ``s``.
    """
    if n == 0:
        return torch.zeros_like(s), torch.zeros_like(s)
    s_star, log_a = _radial_plan(n)
    small = s < s_star
    # power series, evaluated at min(s, s*) (the other branch's values never reach the gradient)
    ss = torch.where(small, s, s_star)
    m = torch.tensor([n + 2 * j for j in range(len(log_a))], dtype=_F64, device=s.device)
    la = torch.tensor(log_a, dtype=_F64, device=s.device)
    lt = la + m * torch.log(ss.unsqueeze(-1) / math.sqrt(2.0)) - torch.lgamma(1.0 + m / 2)
    ser_log = torch.logsumexp(lt, dim=-1)
    ser_mean = (torch.softmax(lt, dim=-1) * m).sum(-1)
    # closed form, evaluated at max(s, s*)
    sc = torch.where(small, s_star, s).unsqueeze(-1)
    k = torch.arange(n + 1, dtype=_F64, device=s.device)
    a = n - 2.0 * k
    y = a * sc / math.sqrt(2.0)
    yp, yn = torch.clamp_min(y, 0.0), torch.clamp_max(y, 0.0)
    log_g = torch.where(y > 0, yp.square() + torch.log1p(torch.erf(yp)), torch.log(torch.special.erfcx(-yn)))
    log_b = math.lgamma(n + 1.0) - torch.lgamma(k + 1) - torch.lgamma(n - k + 1)
    sign = 1.0 - 2.0 * (k % 2)
    lt_c = log_b + log_g
    top = lt_c.max(-1, keepdim=True).values
    w = sign * torch.exp(lt_c - top)
    total = w.sum(-1)
    cf_log = top.squeeze(-1) + torch.log(total)
    # s dS/ds = sum (-1)^k C(n,k) [a^2 s^2 g(a) + a s sqrt(2/pi)]
    lin = (sign * torch.exp(log_b - top) * a).sum(-1) * sc.squeeze(-1) * math.sqrt(2.0 / math.pi)
    cf_mean = ((w * a.square()).sum(-1) * sc.squeeze(-1).square() + lin) / total
    return torch.where(small, ser_log, cf_log), torch.where(small, ser_mean, cf_mean)


def _log_normalizer(d: int, sigma: Tensor, sqrt_c: float | Tensor) -> tuple[Tensor, Tensor]:
    r"""``(log Z, E[d(mu, z)^2] / sigma^2)`` (float64) of the Riemannian normal in dimension ``d``, with

    .. math:: Z(\sigma) = \frac{2\pi^{d/2}}{\Gamma(d/2)}\,\frac{\sigma}{(2\sqrt c)^{d-1}}\sqrt{\frac\pi2}\;
              S(\sqrt c\,\sigma)

    (the appendix of Mathieu et al. 2019; :func:`_log_radial` for ``S``), and
    :math:`\mathbb E[d^2] = \sigma^3\,\partial_\sigma \log Z = \sigma^2 (1 + s S'(s)/S(s))`.
    """
    n = d - 1
    s = sqrt_c * sigma
    log_s, mean_m = _log_radial(n, s)
    log_sphere = math.log(2.0) + 0.5 * d * math.log(math.pi) - math.lgamma(0.5 * d)
    log_2sc = torch.log(2.0 * sqrt_c) if isinstance(sqrt_c, Tensor) else math.log(2.0 * sqrt_c)
    log_z = log_sphere - n * log_2sc + torch.log(sigma)
    return log_z + 0.5 * math.log(math.pi / 2) + log_s, 1.0 + mean_m


# ---------------------------------------------------------------------------------------------------------------
# Riemannian normal: radial sampler (inverse CDF by Gauss-Legendre quadrature, implicit reparameterisation)
# ---------------------------------------------------------------------------------------------------------------

#: Half-width of the sampler's grid around the mode of the radial density, in units of sigma. The log-density is
#: concave with second derivative <= -1 (in these units), so the mass beyond is below exp(-L^2/2) ~ 1e-31.
_GRID_HALF_WIDTH = 12.0
#: Cells of the grid and Gauss-Legendre points per cell (and on the partial cell of each sample).
_GRID_CELLS = 48
_GL_POINTS = 8
_NEWTON_STEPS = 5


@functools.lru_cache(maxsize=None)
def _gauss_legendre(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the ``k``-point Gauss-Legendre rule on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(k)
    return (x + 1.0) / 2.0, w / 2.0


def _radial_mode(n: int, s: Tensor) -> Tensor:
    r"""Mode of :math:`q(x) = e^{-x^2/2}\sinh^n(sx)` (``x = r/\sigma``): the root of :math:`x = n s\coth(sx)`,
    which lies in :math:`[\max(\sqrt n, ns), \sqrt n + ns]`; 64 bisection steps (float64)."""
    lo = torch.maximum(torch.full_like(s, math.sqrt(n)), n * s)
    hi = math.sqrt(n) + n * s
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        f = mid - n * s / torch.tanh(s * mid)
        lo, hi = torch.where(f < 0, mid, lo), torch.where(f < 0, hi, mid)
    return 0.5 * (lo + hi)


def _log_q(n: int, s: Tensor, x: Tensor, x0: Tensor) -> Tensor:
    r""":math:`\log q(x) - \log q(x_0)`, :math:`q(x) = e^{-x^2/2}\sinh^n(sx)`, written with
    :math:`\log\sinh y = \log y + \log(\sinh y / y)` so that it is exact for small ``s`` and finite for large."""
    out = -0.5 * (x.square() - x0.square())
    if n > 0:
        out = out + n * (torch.log(x / x0) + _log_sinhc(s * x) - _log_sinhc(s * x0))
    return out


def _score(n: int, s: Tensor, x: Tensor) -> Tensor:
    r""":math:`\partial_s \log q(x) - n/s = (n/s)(sx\coth(sx) - 1)`: the score in ``s`` up to a constant (which
    cancels in the derivative of the normalised CDF), without cancellation for small ``s``."""
    return n / s * _ycoth_m1(s * x)


def _radial_sample(n: int, s: Tensor, u: Tensor) -> Tensor:
    r"""Radii ``x = r / sigma`` of the Riemannian normal with :math:`x = F_s^{-1}(u)`, ``F_s`` the CDF of the
    density :math:`\propto e^{-x^2/2}\sinh^n(sx)` on ``x > 0`` (``s = sqrt(c) sigma``).

    ``s: (B,)`` float64 (differentiable), ``u: (S, B)`` uniforms in (0, 1) -> ``(S, B)`` float64.

    Method: the CDF is tabulated on :data:`_GRID_CELLS` cells spanning the mode +- :data:`_GRID_HALF_WIDTH`
    (clipped at 0) with a :data:`_GL_POINTS`-point Gauss-Legendre rule per cell; each sample starts from linear
    interpolation in its cell and takes :data:`_NEWTON_STEPS` Newton steps on
    :math:`\log\int_{x_j}^x q = \log(u I - F(x_j))` in the variable :math:`\log(x - x_j)` (exact in one step
    where the partial integral is a power of :math:`x - x_j`, as near 0 where :math:`q \sim x^n`), the partial
    integral by the same rule. The gradient in ``s`` is the
    implicit one (Figurnov et al., "Implicit reparameterization gradients", NeurIPS 2018),
    :math:`dx/ds = -\partial_s F_s(x) / p_s(x)`, with
    :math:`\partial_s F_s(x) = \int_0^x p_s\,(h - \mathbb E_{p_s} h)`, ``h`` the score :func:`_score`, tabulated
    alongside ``F``.
    """
    sd = s.detach()
    x0 = _radial_mode(n, sd) if n > 0 else torch.zeros_like(sd)
    lo = torch.clamp_min(x0 - _GRID_HALF_WIDTH, 0.0)
    width = (x0 + _GRID_HALF_WIDTH - lo) / _GRID_CELLS  # (B,)
    ref = torch.where(x0 > 0, x0, torch.ones_like(x0))  # where log q is referenced (any point with q > 0)
    gx, gw = (torch.as_tensor(v, dtype=_F64, device=s.device) for v in _gauss_legendre(_GL_POINTS))
    cells = torch.arange(_GRID_CELLS, dtype=_F64, device=s.device)
    nodes = lo[:, None] + width[:, None] * cells  # (B, K) left ends
    pts = nodes[..., None] + width[:, None, None] * gx  # (B, K, G)
    sb, rb = sd[:, None, None], ref[:, None, None]
    q = torch.exp(_log_q(n, sb, pts, rb))
    qh = q * _score(n, sb, pts) if n > 0 else torch.zeros_like(q)
    cell_q = (q * gw).sum(-1) * width[:, None]
    cell_qh = (qh * gw).sum(-1) * width[:, None]
    zero = torch.zeros_like(sd)[:, None]
    cum_q = torch.cat([zero, torch.cumsum(cell_q, -1)], -1)  # (B, K+1)
    cum_qh = torch.cat([zero, torch.cumsum(cell_qh, -1)], -1)
    total_q, total_qh = cum_q[:, -1], cum_qh[:, -1]

    ut = u.detach().transpose(0, 1) * total_q[:, None]  # (B, S) targets in unnormalised CDF units
    j = (torch.searchsorted(cum_q.contiguous(), ut.contiguous()) - 1).clamp(0, _GRID_CELLS - 1)
    left = torch.gather(nodes, 1, j)
    f_left = torch.gather(cum_q, 1, j)
    fh_left = torch.gather(cum_qh, 1, j)
    cell_mass = torch.gather(cell_q, 1, j)
    w_b = width[:, None]
    target = torch.clamp_min(ut - f_left, POSITIVE_FLOOR64)  # mass to cover inside the cell
    # distance from the cell's left end: start from linear interpolation, then Newton steps on
    # log I(x) = log(target) in log(x - left), I(x) = int_left^x q: exact in one step for a power law
    # I ~ (x - left)^k, which is what q ~ x^n near 0 and a steep q inside a cell look like
    dx = w_b * (target / torch.clamp_min(cell_mass, POSITIVE_FLOOR64)).clamp(1e-6, 1.0)
    sbs, rbs = sd[:, None, None], ref[:, None, None]

    def partial(xv: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Integrals of q and q h from the cell's left end to ``xv``, and q(xv)."""
        tp = left[..., None] + (xv - left)[..., None] * gx
        qq = torch.exp(_log_q(n, sbs, tp, rbs))
        iq = (qq * gw).sum(-1) * (xv - left)
        iqh = ((qq * _score(n, sbs, tp)) * gw).sum(-1) * (xv - left) if n > 0 else torch.zeros_like(xv)
        return iq, iqh, torch.exp(_log_q(n, sd[:, None], xv, ref[:, None]))

    for _ in range(_NEWTON_STEPS):
        iq, _, qx = partial(left + dx)
        slope = dx * qx / torch.clamp_min(iq, POSITIVE_FLOOR64)  # d log I / d log(x - left)
        step = (torch.log(torch.clamp_min(iq, POSITIVE_FLOOR64)) - torch.log(target)) / torch.clamp_min(
            slope, POSITIVE_FLOOR64
        )
        dx = torch.minimum(dx * torch.exp(-step.clamp(-5.0, 5.0)), w_b)
    x = left + dx
    iq, iqh, qx = partial(x)
    cdf = (f_left + iq) / total_q[:, None]
    dcdf_ds = (fh_left + iqh - cdf * total_qh[:, None]) / total_q[:, None]
    dx_ds = -dcdf_ds / torch.clamp_min(qx / total_q[:, None], POSITIVE_FLOOR64)
    x, dx_ds = x.transpose(0, 1), dx_ds.transpose(0, 1)
    return x + dx_ds * (s - sd)  # value x; gradient dx/ds in s (implicit reparameterisation)


# ---------------------------------------------------------------------------------------------------------------
# Riemannian normal
# ---------------------------------------------------------------------------------------------------------------


class RiemannianNormal(_BallNormal):
    r"""Riemannian normal :math:`\mathcal{RN}(\mu, \sigma)` on the ball of curvature ``-c`` (Said et al. 2017;
    Mathieu et al. 2019):

    .. math:: p(z) = \frac{1}{Z(\sigma)}\exp\Big(-\frac{d_c(\mu, z)^2}{2\sigma^2}\Big),\qquad
              Z(\sigma) = \frac{2\pi^{D/2}}{\Gamma(D/2)}\int_0^\infty e^{-r^2/2\sigma^2}
              \Big(\frac{\sinh\sqrt c\,r}{\sqrt c}\Big)^{D-1} dr,

    a density with respect to the Riemannian volume. The normaliser in closed form for every ``D``
    (the appendix of Mathieu et al. 2019):

    .. math:: Z(\sigma) = \frac{2\pi^{D/2}}{\Gamma(D/2)}\,\sqrt{\frac\pi2}\,
              \frac{\sigma}{(2\sqrt c)^{D-1}}\sum_{k=0}^{D-1}(-1)^k\binom{D-1}{k}
              e^{a_k^2 c\sigma^2/2}\Big(1 + \operatorname{erf}\frac{a_k\sqrt c\,\sigma}{\sqrt 2}\Big),
              \qquad a_k = D - 1 - 2k,

    evaluated in float64 in log space, and, where this alternating sum would cancel (small
    :math:`\sqrt c\sigma`), by its positive power series (:func:`_log_radial`).

    Sampling: :math:`z = \exp^c_\mu(r\,\theta / \lambda^c_\mu)` with :math:`\theta` uniform on the unit sphere and
    the hyperbolic radius ``r`` drawn from its density :math:`\propto e^{-r^2/2\sigma^2}\sinh^{D-1}(\sqrt c\,r)` by
    an inverse CDF with implicit reparameterisation gradients (:func:`_radial_sample`).

    ``loc: (..., D)`` inside the ball; ``scale``: one positive dispersion per distribution, shaped ``(...)``
    (broadcasting against ``loc.shape[:-1]``) or ``(..., 1)`` (a tensor with as many dims as ``loc`` is read this
    way), or a float; ``c``: a positive float or a tensor (learnable) broadcasting against ``(..., 1)``.
    Batch shape: the broadcast of the three; event shape ``(D,)``. ``self.scale`` is stored as ``(...)``.
    """

    def __init__(self, loc: Tensor, scale: float | Tensor, c: float | Tensor = 1.0, validate_args=None) -> None:
        self._check_c(c)
        _check_loc(loc, c)
        scale = _as_tensor(scale, loc, "scale")
        if scale.dim() == loc.dim():
            if scale.shape[-1] != 1:
                raise ValueError(
                    f"scale of shape {tuple(scale.shape)} has as many dims as loc {tuple(loc.shape)}, so it is read "
                    f"as (..., 1): its last size must be 1 (one dispersion per distribution)"
                )
            scale = scale.squeeze(-1)
        _check_scale(scale)
        batch_shape = torch.broadcast_shapes(loc.shape[:-1], scale.shape, self._c_batch_shape(c))
        self._init_common(loc, c, batch_shape, validate_args)
        self.scale = scale.expand(batch_shape)

    def expand(self, batch_shape, _instance=None) -> "RiemannianNormal":
        new = self._get_checked_instance(RiemannianNormal, _instance)
        batch_shape = torch.Size(batch_shape)
        return self._expand_into(new, batch_shape, self.scale.expand(batch_shape))

    def log_normalizer(self) -> Tensor:
        """``log Z(sigma)``, ``(...)`` float64 (formula in the class docstring)."""
        return _log_normalizer(self.dim, self.scale.to(_F64), self._sqrt_c64())[0]

    @staticmethod
    def normalizer_plan(dim: int, *, cached: bool = True) -> tuple[float, int]:
        r"""How ``log Z`` is evaluated in dimension ``dim`` (``D``): ``(s*, J)``, the switch ``s*`` between the
        positive power series (for :math:`\sqrt c\,\sigma < s^*`) and the alternating closed form (for
        :math:`\sqrt c\,\sigma \ge s^*`), and the number ``J`` of series terms kept (:func:`_radial_plan`;
        ``D = 1`` has no series: ``(0.0, 1)``).

        The plan depends on ``D`` alone and is computed once per dimension, on first use, then cached;
        ``cached=False`` computes it afresh without reading or filling the cache (what that one-off set-up
        costs: ``benchmarks/distributions.py`` times it).

        Raises:
            ValueError: ``dim`` is not a positive int (naming it).
        """
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int (the event size D), got {dim!r}")
        s_star, log_a = (_radial_plan if cached else _radial_plan.__wrapped__)(dim - 1)
        return s_star, len(log_a)

    def radius_icdf(self, u: Tensor) -> Tensor:
        r"""Hyperbolic radii :math:`r = d_c(\mu, z)` of samples, from uniforms: :math:`r = \sigma F_s^{-1}(u)`,
        ``F_s`` the CDF of :math:`x = r/\sigma`, whose density is :math:`\propto e^{-x^2/2}\sinh^{D-1}(s x)`
        (``s = sqrt(c) sigma``), by the sampler :meth:`rsample` uses (:func:`_radial_sample`: inverse CDF by
        Gauss-Legendre quadrature, differentiable in ``scale`` and a tensor ``c`` by implicit
        reparameterisation).

        ``u: (S, *batch_shape)`` float64 in (0, 1) -> ``(S, *batch_shape)`` float64. :meth:`rsample` draws its
        ``u`` with ``torch.rand`` (clamped to ``[1e-300, 1 - 2**-53]``) and places each radius along a uniform
        direction; passing ``u`` here gives the radii for chosen quantiles (tails included).

        Raises:
            ValueError: ``u`` is not a float64 tensor of shape ``(S, *batch_shape)`` with values in (0, 1)
                (naming its dtype, shape or offending range).
        """
        if not isinstance(u, Tensor) or u.dtype != _F64:
            got = u.dtype if isinstance(u, Tensor) else type(u).__name__
            raise ValueError(f"u must be a float64 tensor, got {got}")
        if u.dim() != 1 + len(self.batch_shape) or tuple(u.shape[1:]) != tuple(self.batch_shape):
            raise ValueError(f"u must have shape (S, *batch_shape) = (S, {', '.join(map(str, self.batch_shape))}), "
                             f"got {tuple(u.shape)}")
        if u.numel() and not bool(((u > 0) & (u < 1)).all()):
            raise ValueError(f"u must lie in (0, 1), got values in [{float(u.min())}, {float(u.max())}]")
        scale64 = self.scale.to(_F64)
        s = (self._sqrt_c64() * scale64).expand(self.batch_shape).reshape(-1)
        x = _radial_sample(self.dim - 1, s, u.reshape(u.shape[0], -1)) if u.numel() > 0 else u.reshape(u.shape[0], -1)
        return (x * scale64.reshape(-1)).reshape(u.shape)

    def log_prob(self, value: Tensor) -> Tensor:
        """``-d_c(loc, value)^2 / (2 sigma^2) - log Z(sigma)``, ``value: (..., D)`` -> ``(...)`` in ``value``'s
        dtype; the distance from :func:`hypgeo.poincare.dist`, the rest in float64."""
        if self._validate_args:
            self._validate_sample(value)
        d = P.dist(*_broadcast_points(self.loc, value), c=self.c).to(_F64)
        sigma = self.scale.to(_F64)
        return (-0.5 * (d / sigma).square() - self.log_normalizer()).to(value.dtype)

    def entropy(self) -> Tensor:
        r"""Exact entropy :math:`H = \log Z + \mathbb E[d^2]/(2\sigma^2) = \log Z + \tfrac12(1 + sS'(s)/S(s))`,
        ``(...)`` in ``loc``'s dtype (:func:`_log_normalizer`)."""
        log_z, m2 = _log_normalizer(self.dim, self.scale.to(_F64), self._sqrt_c64())
        return (log_z + 0.5 * m2).to(self.loc.dtype)

    def rsample(self, sample_shape: torch.Size = torch.Size()) -> Tensor:
        """Reparameterised samples ``(*sample_shape, *batch_shape, D)``, differentiable in ``loc``, ``scale``
        and a tensor ``c``. Uses the global generator: ``torch.rand`` (float64) for the radii and
        ``torch.randn`` (``loc``'s dtype) for the directions."""
        shape = self._extended_shape(sample_shape)
        sample_shape = torch.Size(sample_shape)
        dev, dtype = self.loc.device, self.loc.dtype
        scale64 = self.scale.to(_F64)
        sigma = scale64.reshape(-1)
        s = (self._sqrt_c64() * scale64).expand(self.batch_shape).reshape(-1)
        u = torch.rand((sample_shape.numel(), s.shape[0]), dtype=_F64, device=dev).clamp(POSITIVE_FLOOR64, BELOW_ONE64)
        x = _radial_sample(self.dim - 1, s, u) if u.numel() > 0 else u
        r = (x * sigma).reshape(sample_shape + self.batch_shape)  # hyperbolic radii, float64
        g = torch.randn(shape, dtype=dtype, device=dev)
        theta = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp_min(smallest_normal(dtype))
        lam = P.conformal_factor(self.loc, c=self.c, keepdim=True).to(_F64)
        return P.expmap(self.loc.expand(shape), theta * (r.unsqueeze(-1) / lam).to(dtype), c=self.c)

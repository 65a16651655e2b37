r"""``PoincareBall``: the Poincare ball as a :class:`geoopt.PoincareBall`.

The object face of :mod:`hypgeo.poincare`: every method forwards to the functional op of the same meaning, with
this ball's curvature. The class *is* a ``geoopt.PoincareBall`` (a subclass that overrides every public method,
so none of geoopt's formulas runs), hence ``isinstance`` checks, :class:`geoopt.ManifoldParameter`,
:class:`geoopt.optim.RiemannianAdam` / ``RiemannianSGD``, ``geoopt.ProductManifold`` and
``geoopt.StereographicProductManifold`` accept it. Method names, signatures and keywords (``dim=-1``,
``keepdim=False``, ``project=True``) are geoopt 0.5's; ``tests/hypgeo/test_manifold_geoopt.py`` checks every one.

Curvature: the ball :math:`\{x : c\|x\|^2 < 1\}` has sectional curvature :math:`k = -c`, ``c > 0``; a scalar, or a
tensor of shape ``(B, 1)`` (one curvature per row of ``(B, D)`` points), as geoopt allows.

* The state is geoopt's: one tensor ``isp_c`` with ``c = softplus(isp_c)`` (``hypgeo._softplus_curvature``, the
  parametrisation the ``hypgeo.nn`` layers' learnable curvature shares), a ``Parameter`` that requires grad
  only when ``learnable=True``, in torch's default dtype, following ``.to()`` / ``.double()`` like any parameter
  (so :attr:`dtype` does, and a geoopt checkpoint loads into this ball and back).
* A fixed ``c`` is used by the ops in float64, exactly as given (a float32 ``isp_c`` would move ``c = 0.7`` by
  4e-8, beyond a float64 point's precision): the float64 value is kept beside ``isp_c`` (not saved).
* Loading a state (``load_state_dict``) follows the one rule of ``hypgeo._softplus_curvature``, the rule of the
  layers' ``hypgeo.nn.Curvature`` too: a learnable ``c`` loads the saved ``isp_c``; a fixed ``c`` loads a saved
  value that is its own (to float32's rounding, or the saved dtype's where coarser: a geoopt checkpoint of the
  same ``c >= 0.05`` loads) and refuses any other with a ``ValueError`` naming both values, where geoopt's ball
  would take it silently.

Points outside the ball (the policy, see ``docs/numerics.md``):

* :meth:`projx` maps every point into the ball: points beyond the dtype-aware boundary
  (``sqrt(c)|x| <= 1 - eps(dtype)``, hyperbolic radius 16.6 in float32, 36.7 in float64, see
  :mod:`hypgeo._limits`) are scaled radially inside it; points inside are returned unchanged.
* :meth:`check_point` raises ``ValueError`` naming the largest offending norm (and the bound ``1/sqrt(c)``) for a
  point that is not finite or not strictly inside the ball (:func:`hypgeo._limits.inside_ball` with no slack: the
  float64 ``sqrt(c)|x| < 1``); :meth:`check_point_on_manifold` returns
  ``False`` with the same message as the reason, and :meth:`assert_check_point_on_manifold` raises it.
* The other ops never return NaN/Inf for such points (the functional ops floor the gap ``1 - c|x|^2``), but
  their results describe a point at the boundary, not the input: project first.

``project=True`` (geoopt's keyword on every method returning a point) is honoured without extra work: the
functional ops already return every point inside the default boundary, which is what geoopt's projection
ensures. ``project=False`` returns the same, already bounded, result.

``assert_check_point`` (called by ``geoopt.ManifoldTensor`` at construction) keeps geoopt's meaning, a shape
check only, so a parameter may be created from raw data and projected afterwards as with geoopt.
"""

from __future__ import annotations

from typing import Callable, List, Optional, Tuple

import geoopt
import torch
from geoopt.manifolds.base import ScalingInfo
from geoopt.utils import broadcast_shapes, size2shape

from hypgeo import poincare
from hypgeo._limits import gap_floor, inside_ball, smallest_normal
from hypgeo._norms import norm64
from hypgeo._numerics import as_curvature
from hypgeo._softplus_curvature import curvature_of, isp_parameter, migrate_log_c, refuse_another_curvature

__all__ = ["PoincareBall"]


class PoincareBall(geoopt.PoincareBall):
    """The Poincare ball of curvature ``-c`` (``c > 0``), a ``geoopt.PoincareBall`` over ``hypgeo.poincare``.

    Args:
        c: curvature magnitude: a positive finite float, a one-element tensor, or a tensor of shape ``(B, 1)``
            (one curvature per row).
        learnable: make ``c`` a trainable parameter (``c = softplus(isp_c)``).

    Raises:
        ValueError: ``c`` not finite or ``<= 0``, or a tensor of another shape, naming the value.

    Attributes:
        c: the curvature magnitude, a tensor (0-dim, or ``(B, 1)``; differentiable when learnable).
        k: the sectional curvature ``-c``.
    """

    __scaling__ = geoopt.PoincareBall.__scaling__.copy()

    def __init__(self, c: float | torch.Tensor = 1.0, learnable: bool = False) -> None:
        # geoopt's own __init__ is skipped on purpose: it builds ``isp_c`` with exp(c) - 1, which overflows for
        # c > 88 in float32; the state it creates (``isp_c``) is built here the same way, without overflow.
        torch.nn.Module.__init__(self)
        if isinstance(c, torch.Tensor):
            if c.numel() != 1 and not (c.dim() == 2 and c.shape[-1] == 1):
                raise ValueError(
                    f"curvature c must be a scalar or a (B, 1) tensor (one per row), got shape {tuple(c.shape)}"
                )
            if c.numel() == 1 and c.dim() < 2:
                c64 = torch.tensor(as_curvature(c.item()).c, dtype=torch.float64)
            else:
                c64 = as_curvature(c.detach()).c.clone()
        else:
            c64 = torch.tensor(as_curvature(c).c, dtype=torch.float64)
        self.learnable = bool(learnable)
        self.isp_c = isp_parameter(c64, requires_grad=self.learnable)
        # The exact float64 c of a fixed ball (not saved: ``isp_c`` is the checkpointed state, as in geoopt).
        self.register_buffer("_c64", c64, persistent=False)

    def _apply(self, fn, recurse=True):
        # Module.to()/half()/double() would round the exact c to the new dtype (0.7 in float16 is 0.7002):
        # keep it float64 and follow only the device change; ``isp_c`` follows the dtype, as in geoopt.
        c64 = self._c64
        super()._apply(fn, recurse)
        self._c64 = c64.to(device=self.isp_c.device)
        return self

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The holders' one rule (hypgeo._softplus_curvature): a fixed c refuses another saved value, so its exact
        # float64 value stays the truth; a learnable one loads whatever isp_c holds.
        migrate_log_c(state_dict, prefix)
        if not self.learnable:
            refuse_another_curvature(state_dict, prefix, self._c64, holder="ball")
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def c(self) -> torch.Tensor:
        """Curvature magnitude ``c > 0``: ``softplus(isp_c)`` when learnable, the exact float64 value when fixed."""
        return curvature_of(self.isp_c) if self.learnable else self._c64

    @property
    def k(self) -> torch.Tensor:
        """Sectional curvature ``k = -c``."""
        return -self.c

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the state ``isp_c`` (follows ``.to()``, as geoopt's)."""
        return self.isp_c.dtype

    @property
    def device(self) -> torch.device:
        """The device of the curvature."""
        return self.isp_c.device

    @property
    def radius(self) -> torch.Tensor:
        """Euclidean radius ``1/sqrt(c)`` of the ball."""
        return self.c.rsqrt()

    def extra_repr(self) -> str:
        c = self.c.detach()
        shown = f"{c.item():.6g}" if c.numel() == 1 else f"tensor of shape {tuple(c.shape)}"
        return f"c={shown}, learnable={self.learnable}"

    def _c_text(self) -> str:
        c = self.c.detach()
        return f"{c.item():.6g}" if c.numel() == 1 else f"<{c.numel()} values>"

    # ----------------------------------------------------------------------------------------------- checks
    def _outside_reason(self, x: torch.Tensor, dim: int = -1) -> Optional[str]:
        """``None`` if every point is finite and strictly inside the ball, else a message with the worst norm."""
        with torch.no_grad():
            n = norm64(x, dim)
            scaled = n * self.c.detach().double().sqrt()
            bad = ~inside_ball(scaled)  # the open ball, no slack
            if not bool(bad.any()):
                return None
            bound = torch.broadcast_to(self.radius.detach().double(), scaled.shape)
            bad_norms, bad_bounds = n.expand_as(scaled)[bad], bound[bad]
            order = (~torch.isfinite(bad_norms)).double() * 1e300 + torch.nan_to_num(bad_norms / bad_bounds)
            i = int(order.argmax())
            return (
                f"point has norm {bad_norms[i].item()!r}, not inside the ball of radius 1/sqrt(c) = "
                f"{bad_bounds[i].item()!r} ({int(bad.sum())} of {bad.numel()} points); map it in with projx"
            )

    def check_point(self, x: torch.Tensor, *, explain: bool = False, dim: int = -1):
        """Check that ``x: (..., D)`` holds valid points of this ball: shape, finite, ``sqrt(c)|x| < 1``.

        Returns ``True`` (``(True, None)`` with ``explain``) for valid points.

        Raises:
            ValueError: the shape has no manifold dimension, or a point is not finite or not strictly inside the
                ball; the message names the largest offending norm and the bound ``1/sqrt(c)``.
        """
        self.assert_check_point(x)
        reason = self._outside_reason(x, dim)
        if reason is not None:
            raise ValueError(f"`x` is not a point of {self.name}(c={self._c_text()}): {reason}")
        return (True, None) if explain else True

    def _check_point_on_manifold(
        self, x: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5, dim: int = -1
    ) -> Tuple[bool, Optional[str]]:
        # atol/rtol: accepted for geoopt's signature; a point is in the open ball or not, with no tolerance.
        reason = self._outside_reason(x, dim)
        return reason is None, reason

    def _check_vector_on_tangent(
        self, x: torch.Tensor, u: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5, dim: int = -1
    ) -> Tuple[bool, Optional[str]]:
        # Every vector of R^D is a tangent vector of the ball; only finiteness can fail.
        if not bool(torch.isfinite(u).all()):
            return False, "tangent vector has non-finite entries"
        return True, None

    # ------------------------------------------------------------------------------ metric and projections
    def projx(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Map ``x: (..., D)`` into the ball (radially onto the dtype-aware boundary when beyond it)."""
        return poincare.project(x, c=self.c, dim=dim)

    def proju(self, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Tangent projection: the identity (every ``u`` is tangent), broadcast to the shape of ``x``."""
        return u.expand(broadcast_shapes(x.shape, u.shape))

    def egrad2rgrad(self, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        r"""Riemannian gradient from a Euclidean one: :math:`u / \lambda_x^2` (the metric is
        :math:`\lambda_x^2 I`)."""
        lam = poincare.conformal_factor(x, c=self.c, dim=dim, keepdim=True)
        return u / lam.square()

    def lambda_x(self, x: torch.Tensor, *, dim: int = -1, keepdim: bool = False) -> torch.Tensor:
        r"""Conformal factor :math:`\lambda_x = 2 / (1 - c\|x\|^2)`."""
        return poincare.conformal_factor(x, c=self.c, dim=dim, keepdim=keepdim)

    def inner(
        self,
        x: torch.Tensor,
        u: torch.Tensor,
        v: Optional[torch.Tensor] = None,
        *,
        keepdim: bool = False,
        dim: int = -1,
    ) -> torch.Tensor:
        r"""Riemannian inner product :math:`\lambda_x^2 \langle u, v\rangle` (``v`` defaults to ``u``)."""
        return poincare.inner(x, u, u if v is None else v, c=self.c, keepdim=keepdim, dim=dim)

    def norm(self, x: torch.Tensor, u: torch.Tensor, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        r"""Riemannian norm :math:`\lambda_x \|u\|`."""
        return poincare.norm(x, u, c=self.c, keepdim=keepdim, dim=dim)

    # --------------------------------------------------------------------------------------------- distances
    def dist(self, x: torch.Tensor, y: torch.Tensor, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        """Geodesic distance ``d_c(x, y)``."""
        return poincare.dist(x, y, c=self.c, keepdim=keepdim, dim=dim)

    def dist2(self, x: torch.Tensor, y: torch.Tensor, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        """Squared geodesic distance."""
        return self.dist(x, y, keepdim=keepdim, dim=dim).square()

    @__scaling__(ScalingInfo(1))
    def dist0(self, x: torch.Tensor, *, dim: int = -1, keepdim: bool = False) -> torch.Tensor:
        """Geodesic distance from the origin."""
        return poincare.dist0(x, c=self.c, keepdim=keepdim, dim=dim)

    @__scaling__(ScalingInfo(1))
    def dist2plane(
        self,
        x: torch.Tensor,
        p: torch.Tensor,
        a: torch.Tensor,
        *,
        dim: int = -1,
        keepdim: bool = False,
        signed: bool = False,
        scaled: bool = False,
    ) -> torch.Tensor:
        """Distance from ``x`` to the gyroplane through ``p`` with normal ``a`` (see ``poincare.dist2plane``);
        ``scaled`` multiplies it by ``|a|`` (geoopt's option, the form used by hyperbolic MLR)."""
        d = poincare.dist2plane(x, p, a, c=self.c, dim=dim, keepdim=keepdim, signed=signed)
        return d * torch.linalg.vector_norm(a, dim=dim, keepdim=keepdim).to(d.dtype) if scaled else d

    # ---------------------------------------------------------------------------- exponential and log maps
    def expmap(self, x: torch.Tensor, u: torch.Tensor, *, project: bool = True, dim: int = -1) -> torch.Tensor:
        """Exponential map at ``x`` of the tangent vector ``u``."""
        return poincare.expmap(x, u, c=self.c, dim=dim)

    def logmap(self, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Logarithmic map at ``x`` of the point ``y``."""
        return poincare.logmap(x, y, c=self.c, dim=dim)

    @__scaling__(ScalingInfo(u=-1))
    def expmap0(self, u: torch.Tensor, *, dim: int = -1, project: bool = True) -> torch.Tensor:
        """Exponential map at the origin."""
        return poincare.expmap0(u, c=self.c, dim=dim)

    @__scaling__(ScalingInfo(1))
    def logmap0(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Logarithmic map at the origin."""
        return poincare.logmap0(x, c=self.c, dim=dim)

    def retr(self, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """First-order retraction ``projx(x + u)`` (geoopt's choice; ``u`` is assumed already scaled)."""
        return self.projx(x + u, dim=dim)

    # ------------------------------------------------------------------------------------------- transport
    def transp(self, x: torch.Tensor, y: torch.Tensor, v: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Parallel transport of ``v`` from ``x`` to ``y``."""
        return poincare.parallel_transport(x, y, v, c=self.c, dim=dim)

    def transp0(self, y: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Parallel transport of ``u`` from the origin to ``y``."""
        return poincare.transp0(y, u, c=self.c, dim=dim)

    def transp0back(self, y: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Parallel transport of ``u`` from ``y`` back to the origin."""
        return self.transp(y, torch.zeros_like(y), u, dim=dim)

    def transp_follow_retr(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor, *, dim: int = -1):
        """Transport ``v`` from ``x`` to ``retr(x, u)``."""
        return self.transp(x, self.retr(x, u, dim=dim), v, dim=dim)

    def transp_follow_expmap(
        self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor, *, dim: int = -1, project: bool = True
    ) -> torch.Tensor:
        """Transport ``v`` from ``x`` to ``expmap(x, u)``."""
        return self.transp(x, self.expmap(x, u, dim=dim, project=project), v, dim=dim)

    def expmap_transp(
        self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor, *, dim: int = -1, project: bool = True
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(expmap(x, u), v transported there)``."""
        y = self.expmap(x, u, dim=dim, project=project)
        return y, self.transp(x, y, v, dim=dim)

    def retr_transp(
        self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor, *, dim: int = -1
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(retr(x, u), v transported there)``: the step RiemannianAdam/SGD take."""
        y = self.retr(x, u, dim=dim)
        return y, self.transp(x, y, v, dim=dim)

    # ------------------------------------------------------------------------------------- gyrovector ops
    def mobius_add(self, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1, project: bool = True) -> torch.Tensor:
        """Mobius addition ``x (+) y``."""
        return poincare.mobius_add(x, y, c=self.c, dim=dim)

    def mobius_sub(self, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1, project: bool = True) -> torch.Tensor:
        """Mobius subtraction ``x (+) (-y)``."""
        return poincare.mobius_sub(x, y, c=self.c, dim=dim)

    def mobius_scalar_mul(
        self, r: torch.Tensor, x: torch.Tensor, *, dim: int = -1, project: bool = True
    ) -> torch.Tensor:
        """Mobius scalar multiplication ``r (x) x``."""
        return poincare.mobius_scalar_mul(r, x, c=self.c, dim=dim)

    def mobius_matvec(
        self, m: torch.Tensor, x: torch.Tensor, *, dim: int = -1, project: bool = True
    ) -> torch.Tensor:
        """Mobius matrix-vector product ``M (x) x``, geoopt's shapes: ``m: (E, D)`` applies to every vector of
        ``x: (..., D)`` (vectors along ``dim``); a batched ``m: (..., E, D)`` holds one matrix per vector, its batch
        axes broadcasting against those of ``x`` (vectors last, ``dim=-1``), ``-> (..., E)``: what
        ``geoopt.StereographicProductManifold`` passes each factor (the diagonal blocks of its ``m``).

        ``poincare.mobius_matvec`` multiplies a batch of row matrices ``(..., N, D)`` by ``m: (..., E, D)``; a
        vector per matrix is a row matrix of one row, ``x`` with a unit axis before its last (and a ``(B, 1)``
        curvature with one too).

        Raises:
            ValueError: a batched ``m`` with the vectors on another axis than the last (geoopt refuses it too).
        """
        if not (isinstance(m, torch.Tensor) and m.dim() > 2):
            return poincare.mobius_matvec(m, x, c=self.c, dim=dim)
        if dim % max(x.dim(), 1) != x.dim() - 1:
            raise ValueError(
                f"mobius_matvec: a batched m of shape {tuple(m.shape)} needs the vectors of x on the last axis, "
                f"got dim={dim} for x of shape {tuple(x.shape)}"
            )
        c = self.c.unsqueeze(-2) if self.c.dim() == 2 else self.c
        return poincare.mobius_matvec(m, x.unsqueeze(-2), c=c).squeeze(-2)

    def gyration(self, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Gyration ``gyr[x, y] z``."""
        return poincare.gyration(x, y, z, c=self.c, dim=dim)

    def geodesic(self, t: torch.Tensor, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Point at fraction ``t`` of the geodesic from ``x`` (``t = 0``) to ``y`` (``t = 1``)."""
        return poincare.geodesic(t, x, y, c=self.c, dim=dim)

    def geodesic_unit(
        self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1, project: bool = True
    ) -> torch.Tensor:
        r"""Point at distance ``t`` from ``x`` along the unit-speed geodesic in the direction ``u``:
        :math:`\exp_x(t\,u/\|u\|_x)` (``x`` itself where ``u = 0``)."""
        n = poincare.norm(x, u, c=self.c, dim=dim, keepdim=True)
        return poincare.expmap(x, u * (t / n.clamp_min(smallest_normal(n.dtype))), c=self.c, dim=dim)

    def mobius_coadd(self, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1, project: bool = True) -> torch.Tensor:
        """Mobius coaddition ``x [+] y`` (see ``poincare.mobius_coadd``)."""
        return poincare.mobius_coadd(x, y, c=self.c, dim=dim)

    def mobius_cosub(self, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1, project: bool = True) -> torch.Tensor:
        """Mobius cosubtraction ``x [-] y = x [+] (-y)``."""
        return poincare.mobius_cosub(x, y, c=self.c, dim=dim)

    def mobius_pointwise_mul(
        self, w: torch.Tensor, x: torch.Tensor, *, dim: int = -1, project: bool = True
    ) -> torch.Tensor:
        """Mobius pointwise product ``diag(w) (x) x`` (see ``poincare.mobius_pointwise_mul``)."""
        return poincare.mobius_pointwise_mul(w, x, c=self.c, dim=dim)

    def sproj(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        r"""Stereographic projection from the hyperboloid :math:`\{y : \|y_{:D}\|^2 - y_D^2 = -1/c,\ y_D > 0\}`
        (geoopt's layout: time coordinate *last* along ``dim``) to the ball:
        :math:`x = y_{:D} / (1 + \sqrt c\, y_D)`, with :math:`\sqrt c\, y_D = \sqrt{1 + c\|y_{:D}\|^2}`
        recomputed from the space coordinates (a point a rounding error off the sheet still lands inside).
        ``x: (..., D + 1)`` -> ``(..., D)``."""
        space = x.narrow(dim, 0, x.size(dim) - 1)
        cs2 = self.c.to(torch.float64) * norm64(space, dim).square()
        out = space * (1.0 / (1.0 + torch.sqrt(1.0 + cs2))).to(space.dtype)
        return poincare.project(out, c=self.c, dim=dim)

    def inv_sproj(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        r"""Inverse stereographic projection, ball to hyperboloid (time coordinate last, geoopt's layout):
        :math:`(\lambda_x x,\ (\lambda_x - 1)/\sqrt c)` with :math:`\lambda_x - 1 = (1 + c\|x\|^2)/(1 - c\|x\|^2)`
        from the exact float64 gap, floored at :func:`hypgeo._limits.gap_floor` (a point on or outside the sphere
        stays finite). ``x: (..., D)`` -> ``(..., D + 1)``."""
        lam = poincare.conformal_factor(x, c=self.c, dim=dim, keepdim=True)
        c64 = self.c.to(torch.float64)
        cx2 = c64 * norm64(x, dim).square()
        time = ((1.0 + cx2) / (torch.clamp_min(1.0 - cx2, gap_floor(x.dtype)) * c64.sqrt())).to(x.dtype)
        space = x * lam
        return torch.cat([space, time.expand_as(space.narrow(dim, 0, 1))], dim=dim)

    def antipode(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """The antipode of ``x``: ``-x`` (geoopt's definition for negative curvature)."""
        return -x

    @__scaling__(ScalingInfo.NotCompatible)
    def mobius_fn_apply(
        self, fn: Callable, x: torch.Tensor, *args, dim: int = -1, project: bool = True, **kwargs
    ) -> torch.Tensor:
        """``expmap0(fn(logmap0(x), *args, **kwargs))``: a Euclidean function applied through the origin's chart."""
        return self.expmap0(fn(self.logmap0(x, dim=dim), *args, **kwargs), dim=dim)

    @__scaling__(ScalingInfo.NotCompatible)
    def mobius_fn_apply_chain(self, x: torch.Tensor, *fns: Callable, project: bool = True, dim: int = -1):
        """``expmap0(fn_n(...fn_1(logmap0(x))))``."""
        v = self.logmap0(x, dim=dim)
        for fn in fns:
            v = fn(v)
        return self.expmap0(v, dim=dim)

    def weighted_midpoint(
        self,
        xs: torch.Tensor,
        weights: Optional[torch.Tensor] = None,
        *,
        reducedim: Optional[int | List[int]] = None,
        dim: int = -1,
        keepdim: bool = False,
        lincomb: bool = False,
        posweight: bool = False,
        project: bool = True,
    ) -> torch.Tensor:
        """Weighted gyromidpoint of the points of ``xs`` (formula in ``poincare.weighted_midpoint``).

        Args (geoopt's):
            xs: points, vectors along ``dim``.
            weights: shaped like ``xs`` without ``dim`` (or broadcasting to it); ``None`` for equal weights.
            reducedim: the axis or axes holding the points; ``None``: every axis but ``dim``.
            keepdim: keep the reduced axes with size 1.
            lincomb: Mobius-scale the midpoint by the total weight (geoopt's gyro-linear combination).
            posweight: replace each point of negative weight by its antipode ``-x`` with weight ``|w|``.
            project: kept for geoopt's signature; the result is always inside the boundary.
        """
        nd = xs.dim()
        d = dim % nd
        if reducedim is None:
            red = [i for i in range(nd) if i != d]
        else:
            red = [r % nd for r in ([reducedim] if isinstance(reducedim, int) else reducedim)]
        if not red or d in red or len(set(red)) != len(red):
            raise ValueError(f"weighted_midpoint: bad reducedim={reducedim} for dim={dim} and shape {tuple(xs.shape)}")
        w_shape = xs.shape[:d] + (1,) + xs.shape[d + 1 :]
        if weights is None:
            w = torch.ones(w_shape, dtype=xs.dtype, device=xs.device)
        else:
            w = torch.broadcast_to(weights.unsqueeze(d - nd), w_shape)
        if posweight:
            xs = torch.where(w < 0, -xs, xs)
            w = w.abs()
        # Bring the layout to (kept axes..., points, D): the functional op reduces one axis.
        keep = [i for i in range(nd) if i != d and i not in red]
        perm = keep + red + [d]
        kept_shape = tuple(xs.shape[i] for i in keep)
        x_flat = xs.permute(perm).reshape(*kept_shape, -1, xs.shape[d])
        w_flat = w.permute(perm).reshape(*kept_shape, -1)
        mid = poincare.weighted_midpoint(x_flat, w_flat, c=self.c, dim=-1, reducedim=-2)
        if lincomb:
            mid = poincare.mobius_scalar_mul(w_flat.sum(-1, keepdim=True), mid, c=self.c)
        if keepdim:
            mid = mid.reshape(*kept_shape, *([1] * len(red)), xs.shape[d])
            return mid.permute([perm.index(i) for i in range(nd)])
        return mid.movedim(-1, sorted(keep + [d]).index(d))

    # ------------------------------------------------------------------------------------------- sampling
    @__scaling__(ScalingInfo(std=-1), "random")
    def random_normal(self, *size, mean=0, std=1, dtype=None, device=None) -> geoopt.ManifoldTensor:
        """Points ``expmap0(N(mean, std^2 / D))`` of shape ``size`` (geoopt's sampler). ``dtype`` defaults to
        torch's default dtype, ``device`` to that of ``c``."""
        size = size2shape(*size)
        self._assert_check_shape(size, "x")
        dtype = self.dtype if dtype is None else dtype
        device = self.device if device is None else device
        tangent = torch.randn(size, dtype=dtype, device=device) * std / size[-1] ** 0.5 + mean
        return geoopt.ManifoldTensor(self.expmap0(tangent), manifold=self)

    random = random_normal

    @__scaling__(ScalingInfo(std=-1))
    def wrapped_normal(self, *size, mean: torch.Tensor, std=1, dtype=None, device=None) -> geoopt.ManifoldTensor:
        """Wrapped normal around ``mean``: ``expmap(mean, v / lambda_mean)``, ``v ~ N(0, std^2)`` (Mathieu et al.,
        2019, "Continuous hierarchical representations with Poincare VAEs")."""
        size = size2shape(*size)
        self._assert_check_shape(size, "x")
        dtype = mean.dtype if dtype is None else dtype
        device = mean.device if device is None else device
        v = torch.randn(size, dtype=dtype, device=device) * std
        return geoopt.ManifoldTensor(self.expmap(mean, v / self.lambda_x(mean, keepdim=True)), manifold=self)

    def origin(self, *size, dtype=None, device=None, seed=42) -> geoopt.ManifoldTensor:
        """The origin, shape ``size`` (``seed`` is ignored, as in geoopt)."""
        return geoopt.ManifoldTensor(torch.zeros(*size, dtype=dtype, device=device), manifold=self)

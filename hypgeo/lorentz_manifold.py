r"""``Lorentz``: the hyperboloid as a :class:`geoopt.Lorentz`.

The object face of :mod:`hypgeo.lorentz`: every public method of geoopt 0.5's ``Lorentz`` forwards to the
functional op of the same meaning, with this manifold's curvature. The class *is* a ``geoopt.Lorentz`` (a subclass
that overrides every method with a formula, so none of geoopt's Lorentz formulas runs), hence ``isinstance``
checks, :class:`geoopt.ManifoldParameter`, :class:`geoopt.optim.RiemannianAdam` / ``RiemannianSGD`` and
``geoopt.ProductManifold`` accept it. Method names, signatures and keywords are geoopt's
(``tests/hypgeo/test_lorentz_manifold.py`` checks every one).

Curvature: the hyperboloid :math:`\{x : \langle x, x\rangle_L = -1/c,\ x_0 > 0\}` has sectional curvature
:math:`-c`, ``c > 0``, as the ball of :class:`hypgeo.PoincareBall` does. geoopt's ``Lorentz(k)`` is the
hyperboloid :math:`\langle x, x\rangle_L = -k`, so **k = 1/c** (geoopt calls ``k`` the "negative curvature"; its
sectional curvature is :math:`-1/k`).

* The state is geoopt's: one tensor ``k`` (a ``Parameter`` that requires grad only when ``learnable=True``, in
  torch's default dtype, following ``.to()``), so a geoopt checkpoint loads into this manifold and back.
* A fixed ``c`` is used by the ops in float64, exactly as given (``k = 1/0.7`` in float32 is 4e-8 off): the float64
  value is kept beside ``k`` (not saved). A learnable ``c`` is ``1/k``.
* Loading a state: a learnable manifold loads the saved ``k``; a fixed one loads a saved ``k`` that is its own
  (``1/c`` to the rounding of the saved dtype) and refuses any other with a ``ValueError`` naming both values,
  where geoopt would take it silently.

The rule of :mod:`hypgeo.lorentz` holds: a point stands for its space part and a tangent vector at ``x`` for its
space part (time coordinates recomputed), and every point and tangent vector returned has its time coordinate
computed from its rounded space part, so ``project=True`` (geoopt's keyword on methods returning points) needs no
extra work, and ``project=False`` returns the same. Three methods read every coordinate, as geoopt's do:
:meth:`proju` and :meth:`egrad2rgrad` (ambient vectors), and :meth:`norm` (no base point is given).
"""

from __future__ import annotations

from typing import Optional, Tuple

import geoopt
import torch
from geoopt.utils import size2shape

from hypgeo import lorentz
from hypgeo._limits import machine_eps
from hypgeo._numerics import as_curvature

__all__ = ["Lorentz"]


class Lorentz(geoopt.Lorentz):
    """The hyperboloid of curvature ``-c`` (``c > 0``), a ``geoopt.Lorentz`` (with ``k = 1/c``) over
    ``hypgeo.lorentz``.

    Args:
        c: curvature magnitude: a positive finite float or a one-element tensor.
        learnable: make the curvature trainable (the parameter is geoopt's ``k = 1/c``).

    Raises:
        ValueError: ``c`` not finite or ``<= 0``, or a tensor of more than one element, naming the value.

    Attributes:
        c: the curvature magnitude, a 0-dim tensor (float64 when fixed; ``1/k``, differentiable, when learnable).
        k: geoopt's parameter ``1/c``.
    """

    __scaling__ = geoopt.Lorentz.__scaling__.copy()

    def __init__(self, c: float | torch.Tensor = 1.0, learnable: bool = False) -> None:
        # geoopt's __init__ takes k; the same state (the parameter ``k``) is built here from c.
        torch.nn.Module.__init__(self)
        if isinstance(c, torch.Tensor):
            if c.numel() != 1:
                raise ValueError(f"curvature c must be a scalar, got a tensor of shape {tuple(c.shape)}")
            c = c.item()
        c64 = torch.tensor(as_curvature(c).c, dtype=torch.float64)
        self.learnable = bool(learnable)
        self.k = torch.nn.Parameter((1.0 / c64).to(torch.get_default_dtype()), requires_grad=self.learnable)
        self.register_buffer("_c64", c64, persistent=False)

    def _apply(self, fn, recurse=True):
        # .to()/half()/double() would round the exact c: keep it float64, follow only the device change.
        c64 = self._c64
        super()._apply(fn, recurse)
        self._c64 = c64.to(device=self.k.device)
        return self

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "k"
        if not self.learnable and key in state_dict:
            saved = state_dict[key].detach()
            mine = (1.0 / self._c64).to(device=saved.device)
            tol = 4 * machine_eps(saved.dtype) if saved.is_floating_point() else 0.0
            if saved.numel() != 1 or not bool((saved.double() - mine).abs() <= tol * mine):
                raise ValueError(
                    f"{key}: the checkpoint holds k = {saved.flatten()[0].item()!r} (c = 1/k), this fixed "
                    f"Lorentz manifold has c = {self._c64.item()!r} (k = {mine.item()!r}); build it with the "
                    "checkpoint's c or with learnable=True"
                )
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def c(self) -> torch.Tensor:
        """Curvature magnitude ``c > 0``: ``1/k`` when learnable, the exact float64 value when fixed."""
        return 1.0 / self.k if self.learnable else self._c64

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the state ``k`` (follows ``.to()``, as geoopt's)."""
        return self.k.dtype

    @property
    def device(self) -> torch.device:
        """The device of the curvature."""
        return self.k.device

    def extra_repr(self) -> str:
        return f"c={self.c.detach().item():.6g}, learnable={self.learnable}"

    # ----------------------------------------------------------------------------------------------- checks
    def _check_point_on_manifold(
        self, x: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5, dim: int = -1
    ) -> Tuple[bool, Optional[str]]:
        """``x_0`` is the time coordinate of its space part to ``atol + rtol x_0`` (float64), coordinates finite."""
        with torch.no_grad():
            if not bool(torch.isfinite(x).all()):
                return False, "'x' has non-finite coordinates"
            want = lorentz.project(x.double(), c=self.c.detach(), dim=dim).narrow(dim, 0, 1)
            got = x.double().narrow(dim, 0, 1)
            bad = (got - want).abs() > atol + rtol * want.abs()
            if bool(bad.any()):
                return False, (f"'x' has time coordinate {got[bad].flatten()[0].item()!r} where its space part "
                               f"gives {want[bad].flatten()[0].item()!r} (<x, x>_L = -1/c, c = "
                               f"{self.c.detach().item()!r}); map it onto the hyperboloid with projx")
            return True, None

    def _check_vector_on_tangent(
        self, x: torch.Tensor, u: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5, dim: int = -1
    ) -> Tuple[bool, Optional[str]]:
        """``u_0`` is the tangency's ``<x_s, u_s> / x_0`` to ``atol + rtol |u_s|`` (float64)."""
        with torch.no_grad():
            if not bool(torch.isfinite(u).all()):
                return False, "tangent vector has non-finite entries"
            xs = x.double().narrow(dim, 1, x.size(dim) - 1)
            us = u.double().narrow(dim, 1, u.size(dim) - 1)
            x0 = lorentz.project(x.double(), c=self.c.detach(), dim=dim).narrow(dim, 0, 1)
            want0 = torch.sum(xs * us, dim=dim, keepdim=True) / x0
            got = u.double().narrow(dim, 0, 1)
            size = us.norm(dim=dim, keepdim=True)
            bad = (got - want0).abs() > atol + rtol * size
            if bool(bad.any()):
                return False, (f"Minkowski inner product <x, u>_L is not 0: u_0 = {got[bad].flatten()[0].item()!r} "
                               f"where the tangency gives {want0[bad].flatten()[0].item()!r}")
            return True, None

    # ------------------------------------------------------------------------------ metric and projections
    def dist(self, x: torch.Tensor, y: torch.Tensor, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        """Geodesic distance (:func:`hypgeo.lorentz.dist`)."""
        return lorentz.dist(x, y, c=self.c, dim=dim, keepdim=keepdim)

    def dist2(self, x: torch.Tensor, y: torch.Tensor, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        """Squared geodesic distance."""
        return self.dist(x, y, keepdim=keepdim, dim=dim) ** 2

    @__scaling__(geoopt.manifolds.base.ScalingInfo(1))
    def dist0(self, x: torch.Tensor, *, dim: int = -1, keepdim: bool = False) -> torch.Tensor:
        """Distance from the origin (:func:`hypgeo.lorentz.dist0`)."""
        return lorentz.dist0(x, c=self.c, dim=dim, keepdim=keepdim)

    def norm(self, u: torch.Tensor, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        """Minkowski norm ``sqrt(<u, u>_L)`` of the coordinates as given (geoopt's signature has no base point),
        float64, ``<u, u>_L`` floored at 0; :meth:`inner` with a base point reads tangent vectors by the rule."""
        sq = lorentz.lorentz_inner(u.double(), u.double(), dim=dim, keepdim=keepdim)
        return sq.clamp_min(0.0).sqrt().to(u.dtype)

    def inner(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor = None, *, keepdim: bool = False,
              dim: int = -1) -> torch.Tensor:
        """Inner product of tangent vectors at ``x`` (:func:`hypgeo.lorentz.tangent_inner`; ``v=None``: ``u``)."""
        return lorentz.tangent_inner(x, u, v, c=self.c, dim=dim, keepdim=keepdim)

    def inner0(self, v: torch.Tensor = None, *, keepdim: bool = False, dim: int = -1) -> torch.Tensor:
        """Minkowski inner product with the origin ``(1/sqrt(c), 0, ...)``: ``-v_0 / sqrt(c)``."""
        res = -v.narrow(dim, 0, 1) / torch.sqrt(self.c).to(v.dtype)
        return res if keepdim else res.squeeze(dim)

    def projx(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """The point ``x`` stands for: space part kept, time recomputed (:func:`hypgeo.lorentz.project`)."""
        return lorentz.project(x, c=self.c, dim=dim)

    def proju(self, x: torch.Tensor, v: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Projection of an ambient vector onto ``T_x`` (:func:`hypgeo.lorentz.proju`)."""
        return lorentz.proju(x, v, c=self.c, dim=dim)

    def egrad2rgrad(self, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Riemannian gradient (:func:`hypgeo.lorentz.egrad2rgrad`); ``u`` is not modified (geoopt's flips its
        time coordinate in place)."""
        return lorentz.egrad2rgrad(x, u, c=self.c, dim=dim)

    # ------------------------------------------------------------------------------------------------ maps
    def expmap(self, x: torch.Tensor, u: torch.Tensor, *, norm_tan: bool = True, project: bool = True,
               dim: int = -1) -> torch.Tensor:
        """Exponential map (:func:`hypgeo.lorentz.expmap`); ``norm_tan=True`` projects ``u`` onto ``T_x`` first
        (:meth:`proju`, reading its time coordinate), as geoopt does; ``project`` is accepted (the result is on
        the hyperboloid either way)."""
        if norm_tan:
            u = self.proju(x, u, dim=dim)
        return lorentz.expmap(x, u, c=self.c, dim=dim)

    retr = expmap

    @__scaling__(geoopt.manifolds.base.ScalingInfo(u=-1))
    def expmap0(self, u: torch.Tensor, *, project: bool = True, dim: int = -1) -> torch.Tensor:
        """Exponential map at the origin (:func:`hypgeo.lorentz.expmap0`)."""
        return lorentz.expmap0(u, c=self.c, dim=dim)

    def logmap(self, x: torch.Tensor, y: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Logarithmic map (:func:`hypgeo.lorentz.logmap`)."""
        return lorentz.logmap(x, y, c=self.c, dim=dim)

    @__scaling__(geoopt.manifolds.base.ScalingInfo(1))
    def logmap0(self, y: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Logarithmic map at the origin (:func:`hypgeo.lorentz.logmap0`)."""
        return lorentz.logmap0(y, c=self.c, dim=dim)

    def logmap0back(self, x: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """The tangent vector at ``x`` pointing to the origin, ``logmap(x, o)``."""
        return lorentz.logmap(x, torch.zeros_like(x), c=self.c, dim=dim)

    def transp(self, x: torch.Tensor, y: torch.Tensor, v: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Parallel transport from ``x`` to ``y`` (:func:`hypgeo.lorentz.transp`)."""
        return lorentz.transp(x, y, v, c=self.c, dim=dim)

    def transp0(self, y: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Parallel transport of ``u`` from the origin to ``y`` (:func:`hypgeo.lorentz.transp0`)."""
        return lorentz.transp0(y, u, c=self.c, dim=dim)

    def transp0back(self, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1) -> torch.Tensor:
        """Parallel transport of ``u`` from ``x`` back to the origin (:func:`hypgeo.lorentz.transp0back`)."""
        return lorentz.transp0back(x, u, c=self.c, dim=dim)

    def transp_follow_expmap(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor, *, dim: int = -1,
                             project: bool = True) -> torch.Tensor:
        """Transport of ``v`` along the geodesic of ``u``, to ``expmap(x, u)``."""
        y = self.expmap(x, u, dim=dim)
        return self.transp(x, y, v, dim=dim)

    @__scaling__(geoopt.manifolds.base.ScalingInfo(t=-1))
    def geodesic_unit(self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor, *, dim: int = -1,
                      project: bool = True) -> torch.Tensor:
        """The unit-speed geodesic from ``x`` in the direction of the tangent vector ``u``, at time ``t``:
        ``expmap(x, t u / |u|)`` (geoopt's ``cosh(t sqrt(c)) x + sinh(t sqrt(c)) u / sqrt(c)`` for a unit ``u``)."""
        sq = lorentz.tangent_inner(x, u, c=self.c, dim=dim, keepdim=True)
        n = torch.sqrt(sq.clamp_min(0.0))
        step = u * (torch.as_tensor(t, dtype=u.dtype, device=u.device) / torch.where(n > 0, n, torch.ones_like(n)))
        return lorentz.expmap(x, step, c=self.c, dim=dim)

    # ---------------------------------------------------------------------------------------- random points
    @__scaling__(geoopt.manifolds.base.ScalingInfo(std=-1), "random")
    def random_normal(self, *size, mean=0, std=1, dtype=None, device=None) -> "geoopt.ManifoldTensor":
        """Points ``expmap0(v)`` with the space part of ``v`` drawn from ``N(mean, std^2)`` (the tangent-space
        normal at the origin; geoopt's normalises its draw to unit length instead), as a
        :class:`geoopt.ManifoldTensor` of shape ``size`` (the last dimension is ``D + 1``).

        Raises:
            ValueError: ``dtype`` or ``device`` that do not match the manifold's (geoopt's rule), or a shape
                with fewer than 2 coordinates.
        """
        self._assert_check_shape(size2shape(*size), "x")
        if device is not None and torch.device(device) != self.k.device:
            raise ValueError("`device` does not match the manifold's `device`, set the `device` argument to None")
        if dtype is not None and dtype != self.k.dtype:
            raise ValueError("`dtype` does not match the manifold's `dtype`, set the `dtype` argument to None")
        v = torch.randn(*size, device=self.k.device, dtype=self.k.dtype) * std + mean
        return geoopt.ManifoldTensor(self.expmap0(v), manifold=self)

    random = random_normal

    def origin(self, *size, dtype=None, device=None, seed=42) -> "geoopt.ManifoldTensor":
        """The origin ``(1/sqrt(c), 0, ..., 0)`` of shape ``size`` (``seed`` is ignored, as in geoopt)."""
        dtype = self.k.dtype if dtype is None else dtype
        device = self.k.device if device is None else device
        zero = torch.zeros(*size, dtype=dtype, device=device)
        return geoopt.ManifoldTensor(lorentz.project(zero, c=self.c.detach()), manifold=self)


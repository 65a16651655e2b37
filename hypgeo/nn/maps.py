r"""Layers between Euclidean features and the Poincare ball: the exp and log maps at the origin.

Euclidean features are read as tangent vectors at the origin of the ball and embedded with the exponential map
(Ganea et al., NeurIPS 2018, "Hyperbolic neural networks", eq. 13 at x = 0)

.. math::
    \exp^c_0(v) = \tanh(\sqrt{c}\,\|v\|)\,\frac{v}{\sqrt{c}\,\|v\|},

the case :math:`x = 0` of :math:`\exp^c_x(v) = x \oplus_c \tanh(\sqrt{c}\,\lambda^c_x \|v\| / 2)\,v/(\sqrt{c}\|v\|)`
(:math:`\lambda^c_0 = 2`). Its inverse is :math:`\log^c_0(y) = \operatorname{artanh}(\sqrt{c}\|y\|)\,y/(\sqrt{c}\|y\|)`
(their eq. 14 at x = 0).
The ball maths lives in ``hypgeo.poincare``; these modules own the curvature and the options.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hypgeo import poincare
from hypgeo._numerics import as_curvature
from hypgeo._softplus_curvature import curvature_of, isp_parameter, migrate_log_c, refuse_another_curvature
from hypgeo.nn._checks import axis, flag, positive_number

__all__ = ["Curvature", "ToPoincare", "FromPoincare", "check_curvature", "clip_features", "migrate_log_c"]


def check_curvature(c: float) -> float:
    """Return ``c`` as a float after checking that it is a finite number > 0 (the ball has curvature ``-c``)."""
    if isinstance(c, bool) or not isinstance(c, (int, float)):
        raise ValueError(f"curvature c of a layer must be a number > 0, got {c!r}")
    return as_curvature(c).c


class Curvature(nn.Module):
    """The curvature parameter ``c > 0`` of a layer: a fixed float, or learnable as ``c = softplus(isp_c)``.

    Calling the module returns ``c``: a Python float when fixed (so compiled graphs see a constant), a 0-dim
    tensor when learnable (differentiable, and positive for any value of the raw parameter ``isp_c``).

    The learnable form is the one of ``hypgeo.PoincareBall`` and ``geoopt.PoincareBall`` (geoopt's softplus
    parametrisation, ``hypgeo._softplus_curvature``): the parameter ``isp_c`` of a layer's ``...curvature`` and the
    ``isp_c`` of a ball load into each other. A checkpoint of the earlier ``c = exp(log_c)`` form (a key
    ``...curvature.log_c``) still loads: :func:`migrate_log_c` converts the key to the ``isp_c`` of the same ``c``
    before loading.

    A fixed ``c`` is also a float64 buffer ``c`` (it stays float64 through ``.to(dtype)``), so it is saved in the
    layer's ``state_dict``. Loading follows the one rule of both curvature holders (this and ``PoincareBall``,
    ``hypgeo._softplus_curvature``): a learnable ``c`` loads the saved value; a fixed ``c`` refuses a checkpoint
    holding another one (as ``c``, ``isp_c`` or ``log_c``) with a ``ValueError`` naming the key and both values,
    instead of silently running the weights in another geometry: ``c`` is part of the layer's definition, a
    constant of compiled graphs, and adopting another value would leave every copy of it out of date.
    """

    def __init__(self, c: float = 1.0, learnable: bool = False) -> None:
        super().__init__()
        c = check_curvature(c)
        self.learnable = flag("learnable", learnable)
        if self.learnable:
            self.isp_c = isp_parameter(torch.tensor(c, dtype=torch.float64))
        else:
            self.value = c
            self.register_buffer("c", torch.tensor(c, dtype=torch.float64))

    def _apply(self, fn, recurse=True):
        # Module.to(dtype)/half() would round the saved c (0.7 in float16 is 0.7002): keep it float64.
        super()._apply(fn, recurse)
        if not self.learnable:
            self.c = torch.tensor(self.value, dtype=torch.float64, device=self.c.device)
        return self

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        migrate_log_c(state_dict, prefix)
        if not self.learnable:
            refuse_another_curvature(state_dict, prefix, self.c, holder="layer")
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self) -> float | Tensor:
        return curvature_of(self.isp_c) if self.learnable else self.value

    def extra_repr(self) -> str:
        return "learnable" if self.learnable else f"c={self.value}"


def clip_features(x: Tensor, r: float, dim: int = -1) -> Tensor:
    r"""Feature clipping of Guo et al. (CVPR 2022): :math:`x \leftarrow \min(1, r / \|x\|)\, x` along ``dim``.

    Written as ``x * r / max(||x||, r)``, which is the same number and never divides by zero.
    ``x: (..., D)`` -> ``(..., D)``, every row of norm at most ``r``.
    """
    norm = torch.linalg.vector_norm(x, dim=dim, keepdim=True)
    return x * (r / torch.clamp_min(norm, r))


class ToPoincare(nn.Module):
    r"""Embed Euclidean features in the Poincare ball: :math:`y = \mathrm{proj}(\exp^c_0(\mathrm{clip}_r(x)))`.

    Args:
        c: curvature (the ball has curvature ``-c``), > 0.
        learnable_c: learn ``c`` (as ``softplus(isp_c)``, so it stays positive; see ``Curvature``).
        clip_r: if given (> 0), clip feature norms to ``r`` before the map (Guo et al., CVPR 2022); ``r`` around 1
            to 2.3 keeps gradients away from the vanishing region near the boundary.
        max_radius: if given (> 0), project to at most this hyperbolic distance from the origin
            (``poincare.project``); None keeps the dtype's default boundary. A cap on the Euclidean norm,
            :math:`\sqrt c\,\|y\| \le 1 - \delta`, is
            ``max_radius`` :math:`= 2 \operatorname{artanh}(1 - \delta)/\sqrt c`, since :math:`d_c(0, y) = 2 \operatorname{artanh}(\sqrt c\,\|y\|)/\sqrt c`.
        dim: the feature dimension (an int).

    Shapes: ``x: (..., D)`` (e.g. a node set ``(B, N, C)``) -> same shape, every row strictly inside the ball.
    """

    def __init__(
        self,
        c: float = 1.0,
        learnable_c: bool = False,
        clip_r: float | None = None,
        max_radius: float | None = None,
        dim: int = -1,
    ) -> None:
        super().__init__()
        self.curvature = Curvature(c, flag("learnable_c", learnable_c))
        self.max_radius = positive_number("max_radius", max_radius, none_ok=True)
        self.clip_r = positive_number("clip_r", clip_r, none_ok=True)
        self.dim = axis("dim", dim)

    @property
    def c(self) -> float | Tensor:
        """The current curvature ``c``."""
        return self.curvature()

    def forward(self, x: Tensor) -> Tensor:
        c = self.curvature()
        if self.clip_r is not None:
            x = clip_features(x, self.clip_r, dim=self.dim)
        y = poincare.expmap0(x, c=c, dim=self.dim)
        return poincare.project(y, c=c, max_radius=self.max_radius, dim=self.dim)

    def extra_repr(self) -> str:
        return f"clip_r={self.clip_r}, max_radius={self.max_radius}, dim={self.dim}"


class FromPoincare(nn.Module):
    r"""Map ball points back to the tangent space at 0: :math:`v = \log^c_0(y)`.

    Args:
        c: curvature, > 0; pass the ``c`` of the matching ``ToPoincare`` (``to_ball.c``) to invert it.
        learnable_c: learn ``c`` (as ``softplus(isp_c)``).
        dim: the feature dimension (an int).

    Shapes: ``y: (..., D)`` inside the ball -> ``(..., D)``.
    """

    def __init__(self, c: float = 1.0, learnable_c: bool = False, dim: int = -1) -> None:
        super().__init__()
        self.curvature = Curvature(c, flag("learnable_c", learnable_c))
        self.dim = axis("dim", dim)

    @property
    def c(self) -> float | Tensor:
        """The current curvature ``c``."""
        return self.curvature()

    def forward(self, y: Tensor) -> Tensor:
        return poincare.logmap0(y, c=self.curvature(), dim=self.dim)

    def extra_repr(self) -> str:
        return f"dim={self.dim}"

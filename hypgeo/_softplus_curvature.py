r"""The one parametrisation of a learnable curvature, geoopt's, shared by ``PoincareBall`` and the ``hypgeo.nn`` layers.

A learnable curvature magnitude ``c > 0`` is stored as the unconstrained parameter ``isp_c`` ("inverse softplus
of c") with

.. math::
    c = \operatorname{softplus}(\mathrm{isp}_c) = \log(1 + e^{\mathrm{isp}_c}),             \qquad (1)

    \mathrm{isp}_c = \log(e^{c} - 1) = c + \log(1 - e^{-c}),                                 \qquad (2)

so every value of ``isp_c`` gives a ``c > 0``, and a checkpoint of one (``...isp_c``) loads into the other and
into ``geoopt.PoincareBall``. Form (2) is the one evaluated: ``exp(c) - 1`` overflows float32 for ``c > 88``, while
``c + log(-expm1(-c))`` is finite for every ``c > 0`` and exact to rounding (``expm1`` has no cancellation).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["PARAMETER", "curvature_of", "isp_of", "isp_parameter"]

#: the name of the raw parameter in a ``state_dict``, as geoopt's
PARAMETER = "isp_c"


def curvature_of(isp_c: Tensor) -> Tensor:
    """``c = softplus(isp_c)``, eq. (1): positive and differentiable for every ``isp_c``; same shape and dtype."""
    return F.softplus(isp_c)


def isp_of(c: Tensor) -> Tensor:
    """``isp_c = c + log(-expm1(-c))``, eq. (2), the inverse of :func:`curvature_of` for ``c > 0``; same shape."""
    return c + torch.log(-torch.expm1(-c))


def isp_parameter(c64: Tensor, requires_grad: bool = True) -> torch.nn.Parameter:
    """The parameter ``isp_c`` of a curvature ``c64`` (a float64 tensor of validated values ``> 0``): eq. (2)
    evaluated in float64, then rounded once to torch's default dtype (geoopt's dtype for it)."""
    return torch.nn.Parameter(isp_of(c64).to(torch.get_default_dtype()), requires_grad=requires_grad)

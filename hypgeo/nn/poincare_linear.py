r"""HNN++'s Poincare fully-connected layer (Shimizu, Mukuta, Harada, "Hyperbolic Neural Networks++", ICLR 2021).

Unlike :class:`hypgeo.nn.MobiusLinear` (HNN's :math:`\exp_0(W\log_0 x) \oplus b`, ``D_out (D_in + D_out)``
numbers with the ball bias), it has exactly the parameters of ``torch.nn.Linear``: a direction per output and a
scalar offset per output. The maths is :func:`hypgeo.functional.poincare_fc`. A module of its own beside
``hypgeo.nn.linear``, which holds HNN's layers: this one holds HNN++'s.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from hypgeo import functional as F
from hypgeo.nn._checks import check_width, flag, positive_int
from hypgeo.nn.maps import Curvature

__all__ = ["PoincareLinear"]


class PoincareLinear(nn.Module):
    r"""Poincare fully-connected layer of HNN++ (section "Poincare fully-connected layer"), ball to ball:

    .. math:: y = \frac{w}{1 + \sqrt{1 + c\|w\|^2}}, \qquad w_k = \frac{1}{\sqrt c}\sinh\big(\sqrt c\,v_k(x)\big),

    .. math:: v_k(x) = \frac{2\|z_k\|}{\sqrt c}\operatorname{asinh}\Big(\lambda^c_x\sqrt c\,\langle x, [z_k]\rangle
              \cosh(2\sqrt c\,r_k) - (\lambda^c_x - 1)\sinh(2\sqrt c\,r_k)\Big),

    :math:`v_k(x)` being HNN++'s unidirectional Poincare MLR: the signed distance from ``x`` to the
    gyroplane through :math:`\exp^c_0(r_k [z_k])` with normal :math:`z_k`, scaled by :math:`2\|z_k\|`. The output
    ``y`` is the point whose signed distance to the k-th coordinate gyroplane through the origin is
    :math:`v_k(x)`. As :math:`c \to 0` it becomes the Euclidean affine map
    :math:`y_k = 2(\langle z_k, x\rangle - r_k\|z_k\|)`.

    Parameters: ``weight`` :math:`Z` ``(out_features, in_features)`` (row k the unnormalised direction
    :math:`z_k`) and ``bias`` :math:`r` ``(out_features,)``: ``in_features * out_features + out_features``
    numbers, as ``nn.Linear``. Initialised as HNN++'s code does: :math:`z \sim N(0, (2\,d_{in} d_{out})^{-1})`,
    :math:`r = 0`.

    Args:
        in_features: width of the input ball points (a positive int).
        out_features: width of the output ball points (a positive int).
        c: curvature (> 0) of both balls.
        bias: learn the offsets :math:`r_k` (False: every gyroplane passes through the origin).

    Shapes: ``x: (..., in_features)`` -> ``(..., out_features)``, inside the ball (float64 maths, the result in
    the dtype of ``x``).
    """

    def __init__(self, in_features: int, out_features: int, *, c: float = 1.0, bias: bool = True) -> None:
        super().__init__()
        self.in_features = positive_int("in_features", in_features)
        self.out_features = positive_int("out_features", out_features)
        flag("bias", bias)
        self.curvature = Curvature(c)
        std = 1.0 / math.sqrt(2.0 * in_features * out_features)
        self.weight = nn.Parameter(torch.randn(out_features, in_features) * std)
        self.bias = nn.Parameter(torch.zeros(out_features)) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        check_width(x, self.in_features)
        return F.poincare_fc(x, self.weight, self.bias, c=self.curvature())

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, bias={self.bias is not None}"

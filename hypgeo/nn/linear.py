r"""Hyperbolic neural network layers of Ganea et al. (NeurIPS 2018, "Hyperbolic Neural Networks", HNN).

HNN's layers live here and HNN++'s fully-connected layer, with ``nn.Linear``'s parameter count, in
``hypgeo.nn.poincare_linear``.
``MobiusLinear`` is the Mobius version of an affine map; ``HypMLR`` is multinomial logistic regression whose
decision boundaries are gyroplanes. Both take and return ball points ``(..., D)``; the ball maths lives in
``hypgeo.poincare``. Ball-valued parameters (biases, gyroplane offsets) are stored as tangent vectors at the origin
and mapped by :math:`\exp^c_0`, so any ordinary optimiser keeps them inside the ball.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from hypgeo import poincare
from hypgeo.nn._checks import check_width, flag, positive_int
from hypgeo.nn.maps import Curvature

__all__ = ["MobiusLinear", "HypMLR"]


class MobiusLinear(nn.Module):
    r"""Mobius affine map (HNN eq. 26): :math:`y = (W \otimes_c x) \oplus_c b`.

    :math:`W \otimes_c x = \exp^c_0(W \log^c_0(x))` is the Mobius matrix-vector product and
    :math:`b = \exp^c_0(b_0)` a ball point stored through its tangent vector ``b_0`` at the origin.

    Args:
        in_features: width of the input ball points.
        out_features: width of the output ball points.
        c: curvature (> 0) of both balls.
        bias: whether to add the Mobius bias ``b`` (a bool).

    Shapes: ``x: (..., in_features)`` -> ``(..., out_features)``.
    """

    def __init__(self, in_features: int, out_features: int, c: float = 1.0, bias: bool = True) -> None:
        super().__init__()
        self.in_features = positive_int("in_features", in_features)
        self.out_features = positive_int("out_features", out_features)
        flag("bias", bias)
        self.curvature = Curvature(c)
        self.weight = nn.Parameter(torch.empty(out_features, in_features))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        self.bias = nn.Parameter(torch.zeros(out_features)) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        check_width(x, self.in_features)
        c = self.curvature()
        y = poincare.mobius_matvec(self.weight, x, c=c)
        if self.bias is not None:
            y = poincare.mobius_add(y, poincare.expmap0(self.bias, c=c), c=c)
        return poincare.project(y, c=c)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, bias={self.bias is not None}"


class HypMLR(nn.Module):
    r"""Hyperbolic multinomial logistic regression with gyroplanes (HNN Sec. 3.1, eq. 25).

    Class ``k`` has a gyroplane through :math:`p_k = \exp^c_0(p^0_k)` with normal
    :math:`a_k = P_{0 \to p_k}(a^0_k)` (the normal parallel-transported from the origin). The logit is

    .. math::
        \zeta_k(x) = \lambda^c_{p_k} \|a_k\|\; \bar d_c(x, H_{a_k, p_k}),

    with :math:`\bar d_c` the signed distance from ``x`` to the gyroplane (``poincare.dist2plane``), positive on
    the side the normal points to. ``softmax`` of the logits gives class probabilities. The gyroplanes and the
    distances are evaluated in float64 (the logits are returned in the dtype of ``x``), so float32 and float64
    layers with the same weights give the same logits to float32 rounding.

    HNN++'s Poincare MLR (Shimizu et al., ICLR 2021, in its unidirectional reparametrisation) is the same
    function with ``K (D + 1)`` numbers instead of ``2 K D``: its logit for direction :math:`z_k` and offset
    :math:`r_k` equals this layer's with ``offset[k] = r_k z_k/|z_k|`` and ``normal[k] = z_k`` (tested in
    ``tests/hypgeo/nn/test_poincare_linear.py``); it is :func:`hypgeo.functional.unidirectional_mlr`, so hypgeo has
    no separate ``PoincareMLR`` class.

    Args:
        in_features: width ``D`` of the input ball points.
        n_classes: number of classes ``K``.
        c: curvature, > 0.

    Shapes: ``x: (..., D)`` -> logits ``(..., K)``.
    """

    def __init__(self, in_features: int, n_classes: int, c: float = 1.0) -> None:
        super().__init__()
        self.in_features = positive_int("in_features", in_features)
        self.n_classes = positive_int("n_classes", n_classes)
        self.curvature = Curvature(c)
        self.offset = nn.Parameter(torch.zeros(n_classes, in_features))
        self.normal = nn.Parameter(torch.empty(n_classes, in_features))
        nn.init.kaiming_uniform_(self.normal, a=math.sqrt(5))

    def forward(self, x: Tensor) -> Tensor:
        check_width(x, self.in_features)
        c = self.curvature()
        # The K gyroplanes in float64 whatever the layer's dtype (K x D numbers): a float32 p_k near the boundary
        # would move its plane by the rounding of p_k itself (a gap of 3e-6 known to 1e-7), so float32 and
        # float64 layers with the same weights would disagree beyond the float32 rounding of the logits.
        p = poincare.expmap0(self.offset.double(), c=c)
        a = poincare.transp0(p, self.normal.double(), c=c)
        scale = poincare.conformal_factor(p, c=c) * torch.linalg.vector_norm(a, dim=-1)  # (K,)
        # Broadcast the K gyroplanes against the points: x (..., 1, D) against p, a (K, D).
        dist = poincare.dist2plane(x.unsqueeze(-2), p, a, c=c, signed=True)
        return (scale * dist).to(x.dtype)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, n_classes={self.n_classes}"

r"""A transformer encoder on the Poincare ball, from HNN++'s layers (Shimizu et al., ICLR 2021).

Blocks, each ball to ball on node sets ``x: (B, N, D)`` with ``mask: (B, N)`` bool (True for real tokens, as the
attention layers of :mod:`hypgeo.nn.attention`): ``PoincareMultiheadAttention`` (HNN++: Poincare FC
projections, beta-split heads, distance scores, gyromidpoint aggregation, beta-concatenated heads),
``PoincareResidual`` (Mobius addition or gyromidpoint), ``PoincareFeedForward``, and the pre-norm
``PoincareTransformerLayer`` / ``PoincareTransformer``. Padded tokens get no attention weight, so they never change
real tokens' outputs; their own outputs are the origin.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from hypgeo import functional as F
from hypgeo import poincare
from hypgeo._numerics import same_size
from hypgeo.nn._checks import check_nodes, check_width, flag, head_width, one_of, positive_int, zero_padded_rows
from hypgeo.nn.attention import masked_softmax
from hypgeo.nn.maps import Curvature
from hypgeo.nn.norm import PoincareBatchNorm, PoincareLayerNorm
from hypgeo.nn.poincare_linear import PoincareLinear

__all__ = [
    "ACTIVATIONS",
    "NORMS",
    "RESIDUALS",
    "PoincareMultiheadAttention",
    "PoincareResidual",
    "PoincareFeedForward",
    "PoincareTransformerLayer",
    "PoincareTransformer",
]

#: Tangent-space nonlinearities of :class:`PoincareFeedForward`.
ACTIVATIONS = {"gelu": torch.nn.functional.gelu, "relu": torch.relu, "tanh": torch.tanh}
#: Residual connections of :class:`PoincareResidual`.
RESIDUALS = ("add", "midpoint")
#: Normalisations of :class:`PoincareTransformerLayer`.
NORMS = ("layer", "batch", None)


class PoincareMultiheadAttention(nn.Module):
    r"""Multi-head attention of HNN++ (Shimizu et al., ICLR 2021, "Poincare multi-head attention"):

    .. math:: q_i, k_i, v_i = \mathcal F^c_Q(x_i), \mathcal F^c_K(x_i), \mathcal F^c_V(x_i)
              \quad (\text{PoincareLinear}, D \to D),

    each split into ``heads`` points of width ``d = D / heads`` by the beta-split
    (:func:`hypgeo.functional.beta_split`); per head

    .. math:: \alpha_{ij} = \mathrm{softmax}_j\big(-\tau\, d_c(q_i, k_j)\big), \qquad
              m_i = \mathrm{mid}_c(\{v_j\}, \{\alpha_{ij}\}),

    with a learnable inverse temperature :math:`\tau = \exp(\text{log_tau}) > 0` and the weighted gyromidpoint
    (``poincare.attention_midpoint``: two matrix products, as HNN++ computes it); the heads are joined by the
    beta-concatenation (:func:`hypgeo.functional.beta_concat`) and mapped by a last ``PoincareLinear``
    :math:`\mathcal F^c_O`. Parameters: those of ``nn.MultiheadAttention`` (four ``D x D`` maps with biases)
    plus :math:`\log\tau`.

    Args:
        dim: token width ``D``.
        heads: number of heads; must divide ``dim``.
        c: curvature, > 0.
        bias: whether the Poincare FC maps learn offsets.

    Shapes: ``x: (B, N, D)`` ball points, ``mask: (B, N)`` bool or None -> ``(B, N, D)`` ball points; padded tokens
    get no weight and output the origin.
    """

    def __init__(self, dim: int, heads: int = 8, *, c: float = 1.0, bias: bool = True) -> None:
        super().__init__()
        self.head_dim = head_width(dim, heads)
        self.dim, self.heads = dim, heads
        flag("bias", bias)
        self.curvature = Curvature(c)
        self.q, self.k, self.v, self.out = (PoincareLinear(dim, dim, c=c, bias=bias) for _ in range(4))
        self.log_tau = nn.Parameter(torch.zeros(()))

    def _split(self, y: Tensor, c: float) -> Tensor:
        """``(B, N, D)`` -> ``(B, H, N, d)`` by the beta-split."""
        return torch.stack(F.beta_split(y, [self.head_dim] * self.heads, c=c), dim=1)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        check_nodes(x, self.dim, mask)
        c = self.curvature()
        q, k, v = (self._split(f(x), c) for f in (self.q, self.k, self.v))
        weights = masked_softmax(-torch.exp(self.log_tau) * poincare.cdist(q, k, c=c), mask)  # (B, H, N, N)
        if mask is not None:
            # a batch element with no real token has all-zero weights (an unbounded midpoint gradient): give it
            # ones; its outputs are zeroed below
            weights = weights + (~mask.any(dim=-1))[:, None, None, None].to(weights.dtype)
        heads = poincare.attention_midpoint(v, weights, c=c).to(v.dtype).unbind(dim=1)  # H x (B, N, d)
        return zero_padded_rows(self.out(F.beta_concat(heads, c=c)), mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}"


class PoincareResidual(nn.Module):
    r"""Residual connection on the ball: ``mode="add"`` (default) :math:`y = x \oplus_c f(x)`, Mobius addition;
    ``mode="midpoint"``: :math:`y = \mathrm{mid}_c(x, f(x))`, the gyromidpoint of the two with equal weights
    (``poincare.weighted_midpoint``), i.e. the midpoint of the geodesic between them.

    Why ``"add"`` is the default (a choice by construction; the two have not been compared in training):
    :math:`x \oplus_c 0 = x` exactly, so a block whose sublayer outputs the origin is the identity, as
    ``x + f(x)`` is in a Euclidean residual network, and ``x \oplus_c f(x)`` is the gyro-translation of
    :math:`f(x)` by :math:`x` (HNN's analogue of adding a vector). The midpoint instead maps
    :math:`(x, 0)` to the point halfway to the origin: each block halves the distance of an unchanged token from
    the origin, so a deep stack contracts its input unless every sublayer learns to undo it (the Euclidean
    analogue is ``(x + f(x)) / 2``). The midpoint is bounded by its two inputs, which makes it the safer option
    when sublayer outputs can be far out.

    Args:
        mode: ``"add"`` or ``"midpoint"``.
        c: curvature, > 0.

    Shapes: ``x, fx: (..., D)`` ball points -> ``(..., D)`` ball points.
    """

    def __init__(self, mode: str = "add", *, c: float = 1.0) -> None:
        super().__init__()
        self.mode = one_of("mode", mode, RESIDUALS, "residual mode")
        self.curvature = Curvature(c)

    def forward(self, x: Tensor, fx: Tensor) -> Tensor:
        if x.dim() != fx.dim() or not all(same_size(a, b) for a, b in zip(x.shape, fx.shape)):
            raise ValueError(f"x of shape {tuple(x.shape)} and fx of shape {tuple(fx.shape)} must have one shape")
        c = self.curvature()
        if self.mode == "add":
            return poincare.mobius_add(x, fx, c=c)
        return poincare.weighted_midpoint(torch.stack([x, fx], dim=-2), c=c)

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}"


class PoincareFeedForward(nn.Module):
    r"""Feed-forward block on the ball: :math:`y = \mathcal F^c_2\big(\exp^c_0(\sigma(\log^c_0
    \mathcal F^c_1(x)))\big)`, two HNN++ Poincare FC layers (``PoincareLinear``, ``D -> hidden -> D``) with the
    nonlinearity :math:`\sigma` applied to the tangent vector at the origin (as HNN++ and HNN apply theirs).

    Args:
        dim: token width ``D``.
        hidden: hidden width (default ``4 * dim``).
        c: curvature, > 0.
        activation: ``"gelu"`` (default), ``"relu"`` or ``"tanh"``.
        bias: whether the FC layers learn offsets.

    Shapes: ``x: (..., D)`` -> ``(..., D)`` ball points.
    """

    def __init__(
        self, dim: int, hidden: int | None = None, *, c: float = 1.0, activation: str = "gelu", bias: bool = True
    ) -> None:
        super().__init__()
        self.dim = positive_int("dim", dim)
        self.hidden = 4 * dim if hidden is None else positive_int("hidden", hidden)
        self.activation = one_of("activation", activation, sorted(ACTIVATIONS), "activation")
        self.curvature = Curvature(c)
        self.fc1 = PoincareLinear(dim, self.hidden, c=c, bias=bias)
        self.fc2 = PoincareLinear(self.hidden, dim, c=c, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        check_width(x, self.dim)
        c = self.curvature()
        h = poincare.expmap0(ACTIVATIONS[self.activation](poincare.logmap0(self.fc1(x), c=c)), c=c)
        return self.fc2(h)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, hidden={self.hidden}, activation={self.activation!r}"


class PoincareTransformerLayer(nn.Module):
    r"""Pre-norm transformer encoder layer on the ball:

    .. math:: h = x \boxplus \mathrm{Attn}(\mathrm{Norm}_1(x)), \qquad y = h \boxplus \mathrm{FFN}(\mathrm{Norm}_2(h)),

    with :math:`\boxplus` the :class:`PoincareResidual` (Mobius addition by default), ``Attn`` the
    :class:`PoincareMultiheadAttention` of HNN++, ``FFN`` the :class:`PoincareFeedForward` and ``Norm`` the
    :class:`PoincareLayerNorm` (``norm="layer"``), the Riemannian :class:`PoincareBatchNorm` (``norm="batch"``,
    over the real tokens of the batch) or nothing (``norm=None``). Pre-norm (as in most current encoders): the
    residual stream itself is never renormalised, so with Mobius addition a layer whose sublayers output the
    origin is exactly the identity.

    Args:
        dim: token width ``D``.
        heads: attention heads; must divide ``dim``.
        c: curvature, > 0.
        ffn_dim: hidden width of the feed-forward block (default ``4 * dim``).
        activation: the feed-forward nonlinearity (``"gelu"``, ``"relu"``, ``"tanh"``).
        residual: ``"add"`` or ``"midpoint"`` (:class:`PoincareResidual`).
        norm: ``"layer"``, ``"batch"`` or None.
        bias: whether the Poincare FC maps learn offsets.

    Shapes: ``x: (B, N, D)`` ball points, ``mask: (B, N)`` bool or None -> ``(B, N, D)`` ball points; padded tokens
    output the origin and do not change real tokens' outputs.
    """

    def __init__(
        self,
        dim: int,
        heads: int = 8,
        *,
        c: float = 1.0,
        ffn_dim: int | None = None,
        activation: str = "gelu",
        residual: str = "add",
        norm: str | None = "layer",
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.dim, self.norm = dim, one_of("norm", norm, NORMS, "norm")
        # named as this layer's arguments (the blocks call them ``hidden`` and ``mode``)
        if ffn_dim is not None:
            positive_int("ffn_dim", ffn_dim)
        one_of("residual", residual, RESIDUALS, "residual mode")
        self.attn = PoincareMultiheadAttention(dim, heads, c=c, bias=bias)
        self.ffn = PoincareFeedForward(dim, ffn_dim, c=c, activation=activation, bias=bias)
        self.residual = PoincareResidual(residual, c=c)
        self.norm1, self.norm2 = (self._make_norm(dim, c) for _ in range(2))

    def _make_norm(self, dim: int, c: float) -> nn.Module | None:
        if self.norm == "layer":
            return PoincareLayerNorm(dim, c=c)
        return PoincareBatchNorm(dim, c=c) if self.norm == "batch" else None

    @staticmethod
    def _apply_norm(norm: nn.Module | None, x: Tensor, mask: Tensor | None) -> Tensor:
        if norm is None:
            return x
        return norm(x, mask) if isinstance(norm, PoincareBatchNorm) else norm(x)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        check_nodes(x, self.dim, mask)
        h = self.residual(x, self.attn(self._apply_norm(self.norm1, x, mask), mask))
        y = self.residual(h, self.ffn(self._apply_norm(self.norm2, h, mask)))
        return zero_padded_rows(y, mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, norm={self.norm!r}"


class PoincareTransformer(nn.Module):
    r"""Transformer encoder on the ball: ``depth`` :class:`PoincareTransformerLayer` in sequence (no final
    normalisation: the output is the residual stream, points of the ball).

    Args:
        dim: token width ``D``.
        depth: number of layers (a positive int).
        heads: attention heads per layer; must divide ``dim``.
        c: curvature, > 0, shared by all layers.
        **layer_kwargs: the other keyword arguments of :class:`PoincareTransformerLayer` (``ffn_dim``,
            ``activation``, ``residual``, ``norm``, ``bias``).

    Shapes: ``x: (B, N, D)`` ball points, ``mask: (B, N)`` bool or None -> ``(B, N, D)`` ball points.
    """

    def __init__(self, dim: int, depth: int, heads: int = 8, *, c: float = 1.0, **layer_kwargs: Any) -> None:
        super().__init__()
        self.depth = positive_int("depth", depth)
        self.layers = nn.ModuleList(
            PoincareTransformerLayer(dim, heads, c=c, **layer_kwargs) for _ in range(depth)
        )

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        for layer in self.layers:
            x = layer(x, mask)
        return x

    def extra_repr(self) -> str:
        return f"depth={self.depth}"

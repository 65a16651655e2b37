r"""A transformer encoder on the hyperboloid, from HyboNet's and LResNet's layers.

Blocks, each hyperboloid to hyperboloid on node sets ``x: (B, N, D + 1)`` (time coordinate first; a tensor stands
for the point of its space part, :mod:`hypgeo.lorentz`) with ``mask: (B, N)`` bool (True for real tokens, as
:class:`hypgeo.nn.PoincareTransformer`): ``LorentzMultiheadAttention`` (Chen et al., ACL 2022, HyboNet:
``LorentzLinear`` projections, squared-Lorentzian-distance scores, aggregation by the weighted Lorentz centroid),
``LorentzResidual`` (He et al. 2024, LResNet: the weighted sum of the two points normalised back onto the
hyperboloid), ``LorentzFeedForward`` and the pre-norm ``LorentzTransformerLayer`` / ``LorentzTransformer``.
Padded tokens get no attention weight, so they never change real tokens' outputs; their own outputs are the
origin :math:`(1/\sqrt{c}, 0, \dots, 0)`.

The weighted Lorentz centroid of Law, Liao, Snell, Zemel (ICML 2019) that aggregates the attention heads and
joins the residual stream is :func:`hypgeo.lorentz.centroid` (cancellation-free normalisation; float64).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from hypgeo import lorentz
from hypgeo._numerics import same_size
from hypgeo.nn._checks import check_lorentz_width, check_nodes, flag, head_width, one_of, positive_int, positive_number
from hypgeo.nn.attention import masked_softmax
from hypgeo.nn.lorentz_linear import LorentzLinear
from hypgeo.nn.lorentz_norm import LorentzBatchNorm
from hypgeo.nn.maps import Curvature
from hypgeo.nn.transformer import ACTIVATIONS  # the ball's feed-forward nonlinearities, the same table

__all__ = [
    "LORENTZ_NORMS",
    "LorentzMultiheadAttention",
    "LorentzResidual",
    "LorentzFeedForward",
    "LorentzTransformerLayer",
    "LorentzTransformer",
]

#: Normalisations of :class:`LorentzTransformerLayer`.
LORENTZ_NORMS = (None, "batch")


def _origin_at_padded(y: Tensor, mask: Tensor | None, c: float) -> Tensor:
    """``y: (B, N, D + 1)`` with the rows where ``mask`` is False set to the origin (space part zero)."""
    if mask is None:
        return y
    return lorentz.from_space(y[..., 1:] * mask.unsqueeze(-1).to(y.dtype), c=c)


class LorentzMultiheadAttention(nn.Module):
    r"""Multi-head attention on the hyperboloid (Chen et al., ACL 2022, HyboNet, "Lorentz attention"):

    .. math:: q_i, k_i, v_i = f_Q(x_i), f_K(x_i), f_V(x_i) \quad (\text{LorentzLinear}, D \to D),

    each split into ``heads`` points of space width ``d = D / heads`` (head ``h`` takes space coordinates
    :math:`hd \dots (h+1)d - 1`, its time coordinate recomputed); per head

    .. math:: \alpha_{ij} = \mathrm{softmax}_j\Big(-\frac{\tau}{\sqrt{d}}\, d_L^2(q_i, k_j)\Big), \qquad
              d_L^2(q, k) = -\frac{2}{c} - 2\langle q, k\rangle_L = \frac{4}{c} \sinh^2\frac{\sqrt{c}\,
              d(q, k)}{2}, \qquad m_i = \mathrm{centroid}(\{v_j\}, \{\alpha_{ij}\}),

    the squared Lorentzian distance of HyboNet's scores (computed from :func:`hypgeo.lorentz.cdist`, not from
    the cancelling inner product), a learnable inverse temperature :math:`\tau = \exp(\text{log_tau}) > 0`
    (HyboNet learns a scale too) and the weighted Lorentz centroid (:func:`hypgeo.lorentz.centroid`, float64
    weights); the heads' space parts are concatenated into one point and mapped by a last ``LorentzLinear``
    :math:`f_O`. Parameters: four ``LorentzLinear(D, D)`` and :math:`\log\tau`.

    Args:
        dim: space width ``D`` of the tokens (the tensors have ``D + 1`` coordinates).
        heads: number of heads; must divide ``dim``.
        c: curvature magnitude, > 0.
        bias: whether the ``LorentzLinear`` maps learn offsets.

    Shapes: ``x: (B, N, D + 1)``, ``mask: (B, N)`` bool or None -> ``(B, N, D + 1)``; padded tokens get no
    weight and output the origin. Float64 temporaries of ``(B, heads, N, N, d)`` (the pairwise distances and the
    centroids' sums).
    """

    def __init__(self, dim: int, heads: int = 8, *, c: float = 1.0, bias: bool = True) -> None:
        super().__init__()
        self.head_dim = head_width(dim, heads)
        self.dim, self.heads = dim, heads
        flag("bias", bias)
        self.curvature = Curvature(c)
        self.q, self.k, self.v, self.out = (LorentzLinear(dim, dim, c=c, bias=bias) for _ in range(4))
        self.log_tau = nn.Parameter(torch.zeros(()))

    def _split(self, y: Tensor, c: float) -> Tensor:
        """``(B, N, D + 1)`` -> ``(B, H, N, d + 1)``: each head's slice of the space part, time recomputed."""
        b, n = y.shape[:2]
        return lorentz.from_space(y[..., 1:].reshape(b, n, self.heads, self.head_dim).transpose(1, 2), c=c)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        check_nodes(x, self.dim + 1, mask)
        c = self.curvature()
        q, k, v = (self._split(f(x), c) for f in (self.q, self.k, self.v))
        # float64 distances (q, k converted exactly): the gradient of sinh^2 at distance 16 exceeds float16's range
        sq = (4.0 / c) * torch.sinh(math.sqrt(c) * lorentz.cdist(q.double(), k.double(), c=c) / 2.0).square()
        scores = (-torch.exp(self.log_tau.double()) / math.sqrt(self.head_dim)) * sq  # (B, H, N, N)
        weights = masked_softmax(scores, mask)
        if mask is not None:
            # a batch element with no real token has all-zero weights: give it ones; its outputs are reset below
            weights = weights + (~mask.any(dim=-1))[:, None, None, None].to(weights.dtype)
        # query i's centroid over the keys j with float64 weights (a float64 result: the gradient of a weight,
        # of the size of the points' coordinates, stays float64), its space part rounded to the dtype of x
        heads = lorentz.centroid(v.unsqueeze(-3), weights, c=c)  # (B, H, N, d + 1)
        b, n = x.shape[:2]
        joined = lorentz.from_space(heads[..., 1:].transpose(1, 2).reshape(b, n, self.dim).to(x.dtype), c=c)
        return _origin_at_padded(self.out(joined), mask, c)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}"


class LorentzResidual(nn.Module):
    r"""Residual connection on the hyperboloid of LResNet (He et al., "Lorentzian Residual Neural Networks",
    2024, their eq. for :math:`x \oplus_L y`): the weighted sum of the two points normalised back onto
    the hyperboloid,

    .. math:: z = \frac{w_x x + w_y\, f(x)}{\sqrt{c}\, \big|\|w_x x + w_y f(x)\|_L\big|}, \qquad w_x, w_y > 0,

    the weighted Lorentz centroid of the two (:func:`hypgeo.lorentz.centroid`, whose normalisation does not
    cancel; float64 weights, the space part rounded to the dtype of ``x``). Fixed weights (default 1 and 1: the
    midpoint of the geodesic between them; Python floats, exact in float64), or learnable (``learnable=True``:
    :math:`w = \exp(\text{log_w})`, initialised to the given weights). It is bounded by its inputs (on the
    geodesic between them), the safe choice when the sublayer outputs can be far out, and contracts an unchanged
    token towards the origin when the sublayer outputs the origin.

    Args:
        c: curvature magnitude, > 0.
        weight_x: :math:`w_x` (> 0).
        weight_y: :math:`w_y` (> 0).
        learnable: learn the two weights.

    Shapes: ``x, fx: (..., D + 1)`` -> ``(..., D + 1)``.
    """

    def __init__(self, *, c: float = 1.0, weight_x: float = 1.0, weight_y: float = 1.0,
                 learnable: bool = False) -> None:
        super().__init__()
        self.curvature = Curvature(c)
        self.weights = (positive_number("weight_x", weight_x), positive_number("weight_y", weight_y))
        self.learnable = flag("learnable", learnable)
        if learnable:
            self.log_w = nn.Parameter(torch.tensor(self.weights).log())

    def forward(self, x: Tensor, fx: Tensor) -> Tensor:
        if x.dim() == 0 or x.dim() != fx.dim() or not all(same_size(a, b) for a, b in zip(x.shape, fx.shape)):
            raise ValueError(f"x of shape {tuple(x.shape)} and fx of shape {tuple(fx.shape)} must have one shape")
        if x.shape[-1] < 2:
            raise ValueError(f"a Lorentz point needs at least 2 coordinates, got shape {tuple(x.shape)}")
        w = torch.exp(self.log_w) if self.learnable else torch.tensor(self.weights, dtype=torch.float64)
        c = self.curvature()
        z = lorentz.centroid(torch.stack([x, fx], dim=-2), w.double(), c=c)  # float64, as the attention's
        return lorentz.from_space(z[..., 1:].to(x.dtype), c=c)

    def extra_repr(self) -> str:
        return f"weights={self.weights}, learnable={self.learnable}"


class LorentzFeedForward(nn.Module):
    r"""Feed-forward block on the hyperboloid: :math:`y = f_2\big(\sigma(f_1(x))\big)`, two ``LorentzLinear``
    layers (``D -> hidden -> D``) with the nonlinearity :math:`\sigma` applied to the space part and the time
    coordinate recomputed (as Bdeir et al., ICLR 2024, apply their Lorentz ReLU; HyboNet applies it inside the
    next linear layer, to the same effect on the space part).

    Args:
        dim: space width ``D`` of the tokens.
        hidden: hidden space width (default ``4 * dim``).
        c: curvature magnitude, > 0.
        activation: ``"gelu"`` (default), ``"relu"`` or ``"tanh"``.
        bias: whether the linear layers learn offsets.

    Shapes: ``x: (..., D + 1)`` -> ``(..., D + 1)``.
    """

    def __init__(
        self, dim: int, hidden: int | None = None, *, c: float = 1.0, activation: str = "gelu", bias: bool = True
    ) -> None:
        super().__init__()
        self.dim = positive_int("dim", dim)
        self.hidden = 4 * dim if hidden is None else positive_int("hidden", hidden)
        self.activation = one_of("activation", activation, sorted(ACTIVATIONS), "activation")
        self.curvature = Curvature(c)
        self.fc1 = LorentzLinear(dim, self.hidden, c=c, bias=bias)
        self.fc2 = LorentzLinear(self.hidden, dim, c=c, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        check_lorentz_width(x, self.dim)
        h = self.fc1(x)
        act = ACTIVATIONS[self.activation]
        return self.fc2(lorentz.from_space(act(h[..., 1:]), c=self.curvature()))

    def extra_repr(self) -> str:
        return f"dim={self.dim}, hidden={self.hidden}, activation={self.activation!r}"


class LorentzTransformerLayer(nn.Module):
    r"""Pre-norm transformer encoder layer on the hyperboloid:

    .. math:: h = x \oplus_L \mathrm{Attn}(\mathrm{Norm}_1(x)), \qquad
              y = h \oplus_L \mathrm{FFN}(\mathrm{Norm}_2(h)),

    with :math:`\oplus_L` the :class:`LorentzResidual` of LResNet, ``Attn`` the
    :class:`LorentzMultiheadAttention`, ``FFN`` the :class:`LorentzFeedForward` and ``Norm`` nothing
    (``norm=None``, default) or the :class:`hypgeo.nn.LorentzBatchNorm` of Bdeir et al. (``norm="batch"``, over
    the real tokens of the batch).

    Args:
        dim: space width ``D`` of the tokens.
        heads: attention heads; must divide ``dim``.
        c: curvature magnitude, > 0.
        ffn_dim: hidden width of the feed-forward block (default ``4 * dim``).
        activation: the feed-forward nonlinearity (``"gelu"``, ``"relu"``, ``"tanh"``).
        norm: None or ``"batch"``.
        learnable_residual: learn the weights of the residual connections (:class:`LorentzResidual`).
        bias: whether the ``LorentzLinear`` maps learn offsets.

    Shapes: ``x: (B, N, D + 1)``, ``mask: (B, N)`` bool or None -> ``(B, N, D + 1)``; padded tokens output the
    origin and do not change real tokens' outputs.
    """

    def __init__(
        self,
        dim: int,
        heads: int = 8,
        *,
        c: float = 1.0,
        ffn_dim: int | None = None,
        activation: str = "gelu",
        norm: str | None = None,
        learnable_residual: bool = False,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.dim, self.norm = dim, one_of("norm", norm, LORENTZ_NORMS, "norm")
        if ffn_dim is not None:
            positive_int("ffn_dim", ffn_dim)  # named as this layer's argument (the block calls it ``hidden``)
        self.curvature = Curvature(c)
        self.attn = LorentzMultiheadAttention(dim, heads, c=c, bias=bias)
        self.ffn = LorentzFeedForward(dim, ffn_dim, c=c, activation=activation, bias=bias)
        self.residual1, self.residual2 = (LorentzResidual(c=c, learnable=flag("learnable_residual",
                                                                             learnable_residual))
                                          for _ in range(2))
        self.norm1, self.norm2 = (_make_norm(norm, dim, c) for _ in range(2))

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        check_nodes(x, self.dim + 1, mask)
        h = self.residual1(x, self.attn(_apply_norm(self.norm1, x, mask), mask))
        y = self.residual2(h, self.ffn(_apply_norm(self.norm2, h, mask)))
        return _origin_at_padded(y, mask, self.curvature())

    def extra_repr(self) -> str:
        return f"dim={self.dim}, norm={self.norm!r}"


def _make_norm(norm: str | None, dim: int, c: float) -> nn.Module | None:
    return None if norm is None else LorentzBatchNorm(dim, c=c)


def _apply_norm(norm: nn.Module | None, x: Tensor, mask: Tensor | None) -> Tensor:
    return x if norm is None else norm(x, mask)


class LorentzTransformer(nn.Module):
    r"""Transformer encoder on the hyperboloid: ``depth`` :class:`LorentzTransformerLayer` in sequence (no final
    normalisation: the output is the residual stream), with the call shape of
    :class:`hypgeo.nn.PoincareTransformer`.

    Args:
        dim: space width ``D`` of the tokens (the tensors have ``D + 1`` coordinates).
        depth: number of layers (a positive int).
        heads: attention heads per layer; must divide ``dim``.
        c: curvature magnitude, > 0, shared by all layers.
        **layer_kwargs: the other keyword arguments of :class:`LorentzTransformerLayer` (``ffn_dim``,
            ``activation``, ``norm``, ``learnable_residual``, ``bias``).

    Shapes: ``x: (B, N, D + 1)``, ``mask: (B, N)`` bool or None -> ``(B, N, D + 1)``.
    """

    def __init__(self, dim: int, depth: int, heads: int = 8, *, c: float = 1.0, **layer_kwargs: Any) -> None:
        super().__init__()
        self.depth = positive_int("depth", depth)
        self.layers = nn.ModuleList(LorentzTransformerLayer(dim, heads, c=c, **layer_kwargs) for _ in range(depth))

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        for layer in self.layers:
            x = layer(x, mask)
        return x

    def extra_repr(self) -> str:
        return f"depth={self.depth}"

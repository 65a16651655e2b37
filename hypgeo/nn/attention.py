"""Attention over node sets: the GA layer of HypLiLoc, its learnable-metric form, and hyperbolic attention.

All layers read node sets batch-first, ``x: (B, N, C)``, and an optional ``mask: (B, N)`` bool tensor that is True
for real nodes. Padded nodes (mask False) receive no attention weight, so they never change the outputs of real
nodes; the outputs at padded nodes are zero (the origin, for the hyperbolic layer). A row whose keys are all padded
gives zero weights, never NaN.

In the Euclidean layers each head ``k`` works on its own slice of width ``d = C / heads`` of one shared linear map,
as in the paper's eq. (FC) ``P_k = P W_k + b_k``, and queries, keys and values are all ``P_k``. The hyperbolic layer
has separate query, key and value maps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hypgeo import poincare
from hypgeo._numerics import same_size
from hypgeo.nn.maps import Curvature

__all__ = [
    "AttentionStyle",
    "ATTENTION_STYLES",
    "METRICS",
    "METRIC_INITS",
    "GraphAttention",
    "MetricAttention",
    "HyperbolicAttention",
    "masked_softmax",
    "default_metric_init",
    "resolve_style",
]


@dataclass(frozen=True)
class AttentionStyle:
    """What happens around the attention product ``A_k P_k`` of a Euclidean attention layer.

    The output is built in this order: ``y = concat_k A_k P_k``; ``y = y + x`` if ``residual``;
    ``y = LayerNorm(y)`` if ``layer_norm``; ``y = ReLU(y)`` if ``relu``. ``scaled`` divides the attention scores
    by ``sqrt(d)`` before the softmax.

    Presets (see ``ATTENTION_STYLES``): ``"plain"`` is the bare product (no scaling, nothing around it: the
    GA equations (Ak)/(AMk) of HypLiLoc as printed); ``"layernorm_relu"`` is LayerNorm then ReLU on the output (no
    scaling, no residual: the HypLiLoc authors' code); ``"transformer"`` is the usual post-norm block (scaled,
    residual, LayerNorm).
    """

    scaled: bool = False
    residual: bool = False
    layer_norm: bool = False
    relu: bool = False


ATTENTION_STYLES: dict[str, AttentionStyle] = {
    "plain": AttentionStyle(),
    "layernorm_relu": AttentionStyle(layer_norm=True, relu=True),
    "transformer": AttentionStyle(scaled=True, residual=True, layer_norm=True),
}

#: the constraints ``metric`` of ``MetricAttention`` accepts (None: no metric)
METRICS = ("free", "symmetric", "positive_definite", "riemannian", None)
#: the starts ``metric_init`` accepts; ``default_metric_init`` gives the one each metric can start from
METRIC_INITS = ("zeros", "identity")


def resolve_style(style: str | AttentionStyle) -> AttentionStyle:
    """Return the ``AttentionStyle`` named by ``style`` (a key of ``ATTENTION_STYLES``) or ``style`` itself."""
    if isinstance(style, AttentionStyle):
        return style
    if isinstance(style, str) and style in ATTENTION_STYLES:
        return ATTENTION_STYLES[style]
    raise ValueError(f"unknown attention style {style!r}; expected an AttentionStyle or one of {sorted(ATTENTION_STYLES)}")


def _check_heads(dim: int, heads: int) -> int:
    """Validate ``dim`` and ``heads`` and return the per-head width ``dim // heads``."""
    if not isinstance(dim, int) or dim <= 0:
        raise ValueError(f"dim must be a positive int, got {dim!r}")
    if not isinstance(heads, int) or heads <= 0:
        raise ValueError(f"heads must be a positive int, got {heads!r}")
    if dim % heads != 0:
        raise ValueError(f"heads={heads} does not divide dim={dim}")
    return dim // heads


def _check_nodes(x: Tensor, dim: int, mask: Tensor | None) -> None:
    """Check that ``x`` is a ``(B, N, dim)`` node set and ``mask`` a matching ``(B, N)`` bool tensor."""
    if x.dim() != 3 or not same_size(x.shape[-1], dim):
        raise ValueError(f"expected nodes of shape (B, N, {dim}), got {tuple(x.shape)}")
    if mask is not None:
        if mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor, got dtype {mask.dtype}")
        if mask.dim() != 2 or not all(same_size(a, b) for a, b in zip(mask.shape, x.shape[:2])):
            raise ValueError(f"mask shape {tuple(mask.shape)} does not match nodes {tuple(x.shape[:2])}")


def masked_softmax(scores: Tensor, mask: Tensor | None) -> Tensor:
    """Row-wise softmax of ``scores: (B, H, N, N)`` over keys, with padded keys given exactly zero weight.

    ``mask: (B, N)`` is True for real nodes. Padded keys are filled with the dtype's most negative finite value
    rather than -inf, so a row with no real key gives a uniform softmax that the final multiplication by the
    key mask turns into zeros (no NaN in the forward or the backward pass). Where a row has a real key, the
    filled entries underflow to exactly 0, as -inf would. 16-bit scores are taken in float32 and the weights
    returned in float32: the gradient of a midpoint with respect to a tiny weight exceeds float16's 65504 at once
    (weights scaled by 30, c = 1e-3), and cast back to float16 it made the softmax's backward NaN.
    """
    if scores.dtype in (torch.float16, torch.bfloat16):
        scores = scores.float()
    if mask is None:
        return torch.softmax(scores, dim=-1)
    keep = mask[:, None, None, :]
    scores = scores.masked_fill(~keep, torch.finfo(scores.dtype).min)
    return torch.softmax(scores, dim=-1) * keep


def _zero_padded(y: Tensor, mask: Tensor | None) -> Tensor:
    """Set the rows of padded nodes of ``y: (B, N, C)`` to zero."""
    return y if mask is None else y * mask[..., None]


class _MultiHeadNodeAttention(nn.Module):
    """Shared body of the Euclidean attention layers: one linear map split into heads, a styled output."""

    def __init__(self, dim: int, heads: int, *, bias: bool, style: str | AttentionStyle) -> None:
        super().__init__()
        self.head_dim = _check_heads(dim, heads)
        self.dim = dim
        self.heads = heads
        self.style = resolve_style(style)
        self.proj = nn.Linear(dim, dim, bias=bias)
        self.norm = nn.LayerNorm(dim) if self.style.layer_norm else None

    def _scores(self, h: Tensor) -> Tensor:
        """Attention logits ``(B, H, N, N)`` from per-head features ``h: (B, H, N, d)``."""
        raise NotImplementedError

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """``x: (B, N, C)``, ``mask: (B, N)`` bool or None -> ``(B, N, C)``."""
        _check_nodes(x, self.dim, mask)
        b, n, _ = x.shape
        h = self.proj(x).view(b, n, self.heads, self.head_dim).transpose(1, 2)
        scores = self._scores(h)
        if self.style.scaled:
            scores = scores / math.sqrt(self.head_dim)
        weights = masked_softmax(scores, mask).to(h.dtype)
        y = (weights @ h).transpose(1, 2).reshape(b, n, self.dim)
        if self.style.residual:
            y = y + x
        if self.norm is not None:
            y = self.norm(y)
        if self.style.relu:
            y = torch.relu(y)
        return _zero_padded(y, mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}, style={self.style}"


class GraphAttention(_MultiHeadNodeAttention):
    r"""Multi-head attention over the complete graph of the nodes: the GA layer of HypLiLoc (Sec. 3.2).

    .. math::
        P_k = P W_k + b_k \quad\text{(eq. FC)}, \qquad
        A_k = \mathrm{softmax}(P_k P_k^\top) \quad\text{(eq. Ak)}, \qquad
        P^{GA} = \Vert_k\, A_k P_k .

    Args:
        dim: node width ``C`` (input and output).
        heads: number of heads; must divide ``dim``.
        bias: whether the linear map has the bias ``b_k``.
        style: an ``AttentionStyle`` or a preset name: ``"plain"`` (default, the equations as printed),
            ``"layernorm_relu"`` (LayerNorm and ReLU on the output, as the authors' code), ``"transformer"``.

    Shapes: ``x: (B, N, C)``, ``mask: (B, N)`` bool (True for real nodes) -> ``(B, N, C)``.
    """

    def __init__(self, dim: int, heads: int = 8, *, bias: bool = True, style: str | AttentionStyle = "plain") -> None:
        super().__init__(dim, heads, bias=bias, style=style)

    def _scores(self, h: Tensor) -> Tensor:
        return h @ h.transpose(-1, -2)


def default_metric_init(metric: str | None) -> str:
    """The initialisation a metric can start from: ``"identity"`` for the positive definite constraints
    (``"positive_definite"``, ``"riemannian"``: zeros are not positive definite), ``"zeros"`` otherwise."""
    return "identity" if metric in ("positive_definite", "riemannian") else "zeros"


class _LearnableMetric(nn.Module):
    """A learnable ``(d, d)`` (or ``(heads, d, d)``) matrix under one of the constraints of the paper's Table 4.

    Parametrisations (``W``, ``S`` unconstrained, ``L`` lower triangular with diagonal ``exp(l)``):

    - ``"free"``: ``M = W``.
    - ``"symmetric"``: ``M = (W + W^T) / 2``.
    - ``"positive_definite"``: ``M = L L^T + (S - S^T) / 2``, so ``x^T M x = |L^T x|^2 > 0`` for ``x != 0``
      while ``M`` need not be symmetric.
    - ``"riemannian"``: ``M = L L^T``, symmetric positive definite (a Cholesky factor with positive diagonal).
    """

    def __init__(self, metric: str, init: str, size: tuple[int, ...]) -> None:
        super().__init__()
        if metric not in METRICS or metric is None:
            raise ValueError(f"unknown metric {metric!r}; expected one of {list(METRICS)}")
        if init not in METRIC_INITS:
            raise ValueError(f"unknown metric init {init!r}; expected one of {list(METRIC_INITS)}")
        self.metric = metric
        d = size[-1]
        eye = torch.eye(d).expand(size).clone()
        if metric in ("free", "symmetric"):
            self.weight = nn.Parameter(eye if init == "identity" else torch.zeros(size))
            return
        if init == "zeros":
            raise ValueError(
                f"init='zeros' is not positive definite, so it cannot start metric={metric!r}; use init='identity'"
            )
        # Raw Cholesky factor: strict lower part as is, diagonal as log; zeros give L = I, so M starts at I.
        self.cholesky = nn.Parameter(torch.zeros(size))
        if metric == "positive_definite":
            self.skew = nn.Parameter(torch.zeros(size))

    def forward(self) -> Tensor:
        if self.metric == "free":
            return self.weight
        if self.metric == "symmetric":
            return 0.5 * (self.weight + self.weight.transpose(-1, -2))
        raw = self.cholesky
        factor = torch.tril(raw, diagonal=-1) + torch.diag_embed(torch.exp(raw.diagonal(dim1=-2, dim2=-1)))
        m = factor @ factor.transpose(-1, -2)
        if self.metric == "positive_definite":
            m = m + 0.5 * (self.skew - self.skew.transpose(-1, -2))
        return m


class MetricAttention(_MultiHeadNodeAttention):
    r"""Graph attention with a learnable feature metric ``M``: the fusion GA layer of HypLiLoc, eq. (AMk).

    .. math::
        A_k^M = \mathrm{softmax}(P_k M P_k^\top), \qquad P^{GA} = \Vert_k\, A_k^M P_k .

    Args:
        dim: node width ``C``.
        heads: number of heads; must divide ``dim``. ``M`` has the per-head width ``d = C / heads``.
        metric: the constraint on ``M`` (the paper's Table 4): ``"free"`` (no constraint, the paper's best and the
            default), ``"symmetric"``, ``"positive_definite"`` (``x^T M x > 0`` for ``x != 0``, not necessarily
            symmetric), ``"riemannian"`` (symmetric positive definite), or ``None`` (no ``M``: plain GA).
        metric_init: ``"zeros"`` (the published code: attention starts uniform) or ``"identity"`` (starts as
            plain GA); None (the default) picks the one the metric can start from: ``"zeros"`` for ``"free"`` and
            ``"symmetric"``, ``"identity"`` for the positive definite constraints, which cannot start at zeros.
        share_metric: one ``M`` for all heads (the published code, default) or one per head.
        bias: whether the linear map has a bias.
        style: an ``AttentionStyle`` or preset name (``"plain"``, ``"layernorm_relu"``, ``"transformer"``).

    ``metric_matrix`` is the constrained matrix, ``(d, d)`` or ``(heads, d, d)``, or None when ``metric=None``.

    Shapes: ``x: (B, N, C)``, ``mask: (B, N)`` bool -> ``(B, N, C)``.
    """

    def __init__(
        self,
        dim: int,
        heads: int = 8,
        *,
        metric: str | None = "free",
        metric_init: str | None = None,
        share_metric: bool = True,
        bias: bool = True,
        style: str | AttentionStyle = "plain",
    ) -> None:
        super().__init__(dim, heads, bias=bias, style=style)
        if metric not in METRICS:
            raise ValueError(f"unknown metric {metric!r}; expected one of {list(METRICS)}")
        size = (self.head_dim, self.head_dim) if share_metric else (heads, self.head_dim, self.head_dim)
        if metric_init is None:
            metric_init = default_metric_init(metric)
        self.metric = None if metric is None else _LearnableMetric(metric, metric_init, size)

    @property
    def metric_matrix(self) -> Tensor | None:
        """The constrained metric ``M``: ``(d, d)`` if shared across heads, else ``(heads, d, d)``."""
        return None if self.metric is None else self.metric()

    def _scores(self, h: Tensor) -> Tensor:
        if self.metric is None:
            return h @ h.transpose(-1, -2)
        return (h @ self.metric()) @ h.transpose(-1, -2)


class HyperbolicAttention(nn.Module):
    r"""Multi-head attention inside the Poincare ball: distance scores, gyromidpoint aggregation.

    For each head ``k`` (width ``d = C / heads``), queries, keys and values are ball points of the ``d``-ball,
    made by a tangent-space affine map (the Mobius matrix-vector product plus a tangent bias):

    .. math::
        q_i = \exp^c_0(W^Q_k \log^c_0 x_i + b^Q_k), \quad k_j = \dots, \quad v_j = \dots

    Scores are negative hyperbolic distances with a learnable inverse temperature :math:`\beta > 0`
    (Gulcehre et al., ICLR 2019, "Hyperbolic Attention Networks"), and each output is the gyromidpoint
    (Ungar's weighted midpoint, ``poincare.weighted_midpoint``, computed by ``poincare.attention_midpoint`` with
    matrix products) of the values:

    .. math::
        \alpha_{ij} = \mathrm{softmax}_j\big(-\beta\, d_c(q_i, k_j)\big), \qquad
        m_i = \mathrm{mid}_c\big(\{v_j\}, \{\alpha_{ij}\}\big).

    The heads are joined in the tangent space at 0 and mapped back:
    :math:`y_i = \exp^c_0\big(W^O [\log^c_0 m_i^{(1)}, \dots, \log^c_0 m_i^{(H)}] + b^O\big)`, so every output
    lies in the ball. As :math:`c \to 0` the exp/log maps become the identity, :math:`d_c(q, k) \to 2\|q - k\|`
    and the gyromidpoint becomes the weighted mean: the layer becomes Euclidean attention with scores
    :math:`-2\beta\|q_i - k_j\|`.

    Args:
        dim: node width ``C``.
        heads: number of heads; must divide ``dim``.
        c: curvature, > 0.
        bias: whether the affine maps have biases.

    Shapes: ``x: (B, N, C)`` ball points, ``mask: (B, N)`` bool -> ``(B, N, C)`` ball points; padded nodes
    (mask False) get no weight and output the origin.
    """

    def __init__(self, dim: int, heads: int = 8, c: float = 1.0, *, bias: bool = True) -> None:
        super().__init__()
        self.head_dim = _check_heads(dim, heads)
        self.dim = dim
        self.heads = heads
        self.curvature = Curvature(c)
        self.qkv = nn.Linear(dim, 3 * dim, bias=bias)
        self.out = nn.Linear(dim, dim, bias=bias)
        self.log_beta = nn.Parameter(torch.zeros(()))

    @property
    def beta(self) -> Tensor:
        """Inverse temperature of the distance scores, ``exp(log_beta)``."""
        return torch.exp(self.log_beta)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """``x: (B, N, C)`` in the ball, ``mask: (B, N)`` bool or None -> ``(B, N, C)`` in the ball."""
        _check_nodes(x, self.dim, mask)
        c = self.curvature()
        b, n, _ = x.shape
        # under autocast the maps run in the autocast dtype; their outputs are cast back to the points' dtype
        tangent = self.qkv(poincare.logmap0(x, c=c)).to(x.dtype).view(b, n, 3, self.heads, self.head_dim)
        q, k, v = poincare.expmap0(tangent, c=c).permute(2, 0, 3, 1, 4).unbind(0)  # each (B, H, N, d)
        scores = -self.beta * poincare.cdist(q, k, c=c)  # (B, H, N, N)
        weights = masked_softmax(scores, mask)
        if mask is not None:
            # A row with no real key has all-zero weights, where the midpoint's gradient with respect to the weights
            # is unbounded; give it ones (its output is zeroed below, being a padded-only batch element).
            weights = weights + (~mask.any(dim=-1))[:, None, None, None].to(weights.dtype)
        mid = poincare.attention_midpoint(v, weights, c=c).to(v.dtype)  # (B, H, N, d); float32 weights for 16 bits
        joined = poincare.logmap0(mid, c=c).transpose(1, 2).reshape(b, n, self.dim)
        y = poincare.project(poincare.expmap0(self.out(joined).to(x.dtype), c=c), c=c)
        return _zero_padded(y, mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}"

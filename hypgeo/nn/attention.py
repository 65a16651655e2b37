r"""Attention over node sets: dot-product graph attention, attention with a learnable metric, attention on the ball.

Every node attends to every node of its set (attention over the complete graph of the nodes). All layers read
node sets batch-first, ``x: (B, N, C)``, and an optional ``mask: (B, N)`` bool tensor that is True for real nodes.
Padded nodes (mask False) receive no attention weight, so they never change the outputs of real nodes; the outputs
at padded nodes are zero (the origin, for the hyperbolic layer). A row whose keys are all padded gives zero
weights, never NaN.

In the Euclidean layers (``GraphAttention``, ``MetricAttention``) each head ``k`` works on its own slice of width
``d = C / heads`` of one shared linear map, :math:`P_k = X W_k + b_k` (``X: (N, C)`` the nodes of one set,
``P_k: (N, d)``), and :math:`P_k` serves as the queries, the keys and the values: the dot-product attention
:math:`\mathrm{softmax}(Q K^\top / \sqrt{d})\, V` of Vaswani et al. (NeurIPS 2017, "Attention is all you need",
eq. 1) with :math:`Q = K = V = P_k`, the scaling by :math:`1/\sqrt d` optional (``AttentionStyle.scaled``), and the
heads concatenated as in their multi-head attention (Sec. 3.2.2) without the output map :math:`W^O`.
``HyperbolicAttention`` has separate query, key and value maps into the ball (Gulcehre et al., ICLR 2019).

The hypliloc example builds its graph attention layers from ``GraphAttention`` and ``MetricAttention``: see
examples/hypliloc/hypliloc/model/config.py for the settings the paper uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hypgeo import poincare
from hypgeo._limits import largest
from hypgeo.nn._checks import check_nodes, flag, head_width, one_of, zero_padded_rows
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
    r"""What happens around the attention product :math:`A_k P_k` of a Euclidean attention layer.

    The output is built in this order: :math:`y = \Vert_k\, A_k P_k` (the heads concatenated);
    :math:`y \leftarrow y + x` if ``residual``; :math:`y \leftarrow \mathrm{LayerNorm}(y)` if ``layer_norm`` (Ba,
    Kiros, Hinton, "Layer normalization", 2016); :math:`y \leftarrow \mathrm{ReLU}(y)` if ``relu``. ``scaled``
    divides the attention scores by :math:`\sqrt d` before the softmax (Vaswani et al. 2017, eq. 1).

    Presets (see ``ATTENTION_STYLES``):

    - ``"plain"``: the bare product, :math:`y = \Vert_k\, \mathrm{softmax}(S_k) P_k` with unscaled scores
      :math:`S_k` (nothing around it).
    - ``"layernorm_relu"``: :math:`y = \mathrm{ReLU}(\mathrm{LayerNorm}(\Vert_k\, \mathrm{softmax}(S_k) P_k))`,
      unscaled, no residual.
    - ``"transformer"``: the post-norm sublayer of Vaswani et al. (2017, Sec. 3.1),
      :math:`y = \mathrm{LayerNorm}(x + \Vert_k\, \mathrm{softmax}(S_k / \sqrt d) P_k)`.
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
    one_of("style", style, ATTENTION_STYLES, "attention style", expected="an AttentionStyle or ")
    return ATTENTION_STYLES[style]


def _check_metric(metric: str | None, metric_init: str | None) -> str | None:
    """Check ``metric`` (one of ``METRICS``) and ``metric_init`` (one of ``METRIC_INITS`` or None, and one that
    ``metric`` can start from); return the start, ``default_metric_init(metric)`` for None."""
    one_of("metric", metric, METRICS, "metric")
    if metric_init is None:
        return default_metric_init(metric)
    one_of("metric_init", metric_init, METRIC_INITS, "metric init")
    if metric_init == "zeros" and default_metric_init(metric) != "zeros":
        raise ValueError(
            f"metric_init='zeros' is not positive definite, so it cannot start metric={metric!r}; "
            "use metric_init='identity'"
        )
    return metric_init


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
    scores = scores.masked_fill(~keep, -largest(scores.dtype))
    return torch.softmax(scores, dim=-1) * keep


class _MultiHeadNodeAttention(nn.Module):
    """Shared body of the Euclidean attention layers: one linear map split into heads, a styled output."""

    def __init__(self, dim: int, heads: int, *, bias: bool, style: str | AttentionStyle) -> None:
        super().__init__()
        self.head_dim = head_width(dim, heads)
        self.dim = dim
        self.heads = heads
        self.style = resolve_style(style)
        flag("bias", bias)
        self.proj = nn.Linear(dim, dim, bias=bias)
        self.norm = nn.LayerNorm(dim) if self.style.layer_norm else None

    def _scores(self, h: Tensor) -> Tensor:
        """Attention logits ``(B, H, N, N)`` from per-head features ``h: (B, H, N, d)``."""
        raise NotImplementedError

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """``x: (B, N, C)``, ``mask: (B, N)`` bool or None -> ``(B, N, C)``."""
        check_nodes(x, self.dim, mask)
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
        return zero_padded_rows(y, mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}, style={self.style}"


class GraphAttention(_MultiHeadNodeAttention):
    r"""Multi-head dot-product attention over the complete graph of the nodes, queries = keys = values.

    For the nodes :math:`X` ``(N, C)`` of one set and each head ``k`` (width ``d = C / heads``):

    .. math::
        P_k = X W_k + b_k, \qquad
        A_k = \mathrm{softmax}\big(P_k P_k^\top\big), \qquad
        Y = \Vert_k\, A_k P_k ,

    the dot-product attention of Vaswani et al. (NeurIPS 2017, eq. 1) with :math:`Q = K = V = P_k` (``W_k: (C, d)``,
    ``P_k: (N, d)``, ``A_k: (N, N)`` row-stochastic over the real keys, ``Y: (N, C)``). That is the ``"plain"`` style;
    the ``style`` adds the scaling by :math:`1/\sqrt d`, a residual, LayerNorm or ReLU around it
    (``AttentionStyle``).

    Args:
        dim: node width ``C`` (input and output), a positive int.
        heads: number of heads, a positive int dividing ``dim``.
        bias: whether the linear map has the biases :math:`b_k` (a bool).
        style: an ``AttentionStyle`` or a preset name of ``ATTENTION_STYLES``: ``"plain"`` (default, the bare
            product above), ``"layernorm_relu"`` (LayerNorm then ReLU on the output), ``"transformer"`` (scaled
            scores, a residual and a post-norm LayerNorm).

    Shapes: ``x: (B, N, C)``, ``mask: (B, N)`` bool (True for real nodes) or None -> ``(B, N, C)``.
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
    r"""A learnable ``(d, d)`` (or ``(heads, d, d)``) matrix :math:`M` under one of four constraints.

    Parametrisations (:math:`W`, :math:`S` unconstrained, :math:`L` lower triangular with diagonal
    :math:`\exp(l)`, the log-Cholesky parametrisation of Pinheiro and Bates, "Unconstrained parametrizations for
    variance-covariance matrices", Statistics and Computing, 1996):

    - ``"free"``: :math:`M = W`.
    - ``"symmetric"``: :math:`M = (W + W^\top) / 2`.
    - ``"positive_definite"``: :math:`M = L L^\top + (S - S^\top) / 2`, so
      :math:`x^\top M x = \|L^\top x\|^2 > 0` for :math:`x \ne 0` (the skew part adds nothing to the quadratic
      form) while :math:`M` need not be symmetric.
    - ``"riemannian"``: :math:`M = L L^\top`, symmetric positive definite.

    ``init="identity"`` starts at :math:`M = I` (:math:`W = I`, or :math:`l = 0`, :math:`L = I`, :math:`S = 0`);
    ``init="zeros"`` starts at :math:`M = 0` and is refused by the positive definite constraints.
    """

    def __init__(self, metric: str, init: str, size: tuple[int, ...]) -> None:
        super().__init__()
        one_of("metric", metric, METRICS[:-1], "metric")
        _check_metric(metric, one_of("metric_init", init, METRIC_INITS, "metric init"))
        self.metric = metric
        d = size[-1]
        eye = torch.eye(d).expand(size).clone()
        if metric in ("free", "symmetric"):
            self.weight = nn.Parameter(eye if init == "identity" else torch.zeros(size))
            return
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
    r"""Graph attention whose scores are a learnable bilinear form: a feature metric :math:`M` between the nodes.

    With :math:`P_k = X W_k + b_k` as in ``GraphAttention`` (``(N, d)`` per head, ``d = C / heads``):

    .. math::
        A^M_k = \mathrm{softmax}\big(P_k M P_k^\top\big), \qquad Y = \Vert_k\, A^M_k P_k ,

    the score :math:`s(p_i, p_j) = p_i^\top M p_j` being the "general" score of Luong, Pham, Manning (EMNLP 2015,
    "Effective approaches to attention-based neural machine translation", Sec. 3.1) between the nodes of one set,
    with :math:`M` ``(d, d)`` (one for all heads) or ``(heads, d, d)`` under one of the constraints ``METRICS``.
    :math:`M = I` is ``GraphAttention``; :math:`M = 0` gives uniform weights over the real keys.

    Args:
        dim: node width ``C``, a positive int.
        heads: number of heads, a positive int dividing ``dim``; :math:`M` has the per-head width ``d = C / heads``.
        metric: the constraint on :math:`M`: ``"free"`` (none; the default), ``"symmetric"``
            (:math:`M = M^\top`), ``"positive_definite"`` (:math:`x^\top M x > 0` for :math:`x \ne 0`, not
            necessarily symmetric), ``"riemannian"`` (symmetric positive definite), or None (no :math:`M`: the
            scores of ``GraphAttention``).
        metric_init: ``"zeros"`` (:math:`M = 0`: attention starts uniform) or ``"identity"`` (:math:`M = I`:
            starts as ``GraphAttention``); None (the default) picks the one the metric can start from
            (``default_metric_init``): ``"zeros"`` for ``"free"`` and ``"symmetric"``, ``"identity"`` for the
            positive definite constraints, which cannot start at zeros.
        share_metric: one :math:`M` for all heads (default) or one per head (a bool).
        bias: whether the linear map has the biases :math:`b_k` (a bool).
        style: an ``AttentionStyle`` or preset name (``"plain"``, ``"layernorm_relu"``, ``"transformer"``), as
            in ``GraphAttention``.

    ``metric_matrix`` is the constrained matrix, ``(d, d)`` or ``(heads, d, d)``, or None when ``metric=None``.

    Shapes: ``x: (B, N, C)``, ``mask: (B, N)`` bool or None -> ``(B, N, C)``.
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
        metric_init = _check_metric(metric, metric_init)
        size = (self.head_dim, self.head_dim)
        if not flag("share_metric", share_metric):
            size = (heads, *size)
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
    made by a tangent-space affine map, the Mobius version of :math:`u \mapsto W u + b` (Ganea et al., NeurIPS 2018,
    "Hyperbolic neural networks", eq. 26, with the exp and log maps at the origin of their eqs. 13-14):

    .. math::
        q_i = \exp^c_0(W^Q_k \log^c_0 x_i + b^Q_k), \quad k_j = \dots, \quad v_j = \dots

    Scores are negative hyperbolic distances :math:`d_c` (Ganea et al. 2018, eq. 9) with a learnable inverse
    temperature :math:`\beta > 0` (Gulcehre et al., ICLR 2019, "Hyperbolic attention networks"), and each output
    is the weighted gyromidpoint of the values (Ungar, "Barycentric calculus in Euclidean and hyperbolic geometry",
    2010; ``poincare.weighted_midpoint``, computed by ``poincare.attention_midpoint`` with matrix products):

    .. math::
        \alpha_{ij} = \mathrm{softmax}_j\big(-\beta\, d_c(q_i, k_j)\big), \qquad
        m_i = \mathrm{mid}_c\big(\{v_j\}, \{\alpha_{ij}\}\big).

    The heads are joined in the tangent space at 0 and mapped back:
    :math:`y_i = \exp^c_0\big(W^O [\log^c_0 m_i^{(1)}, \dots, \log^c_0 m_i^{(H)}] + b^O\big)`, so every output
    lies in the ball. As :math:`c \to 0` the exp/log maps become the identity, :math:`d_c(q, k) \to 2\|q - k\|`
    and the gyromidpoint becomes the weighted mean: the layer becomes Euclidean attention with scores
    :math:`-2\beta\|q_i - k_j\|`.

    Args:
        dim: node width ``C``, a positive int.
        heads: number of heads, a positive int dividing ``dim``.
        c: curvature, a finite number > 0 (the ball has curvature ``-c``).
        bias: whether the affine maps have biases (a bool).

    Parameters: ``qkv`` (``C -> 3C``: the query, key and value maps), ``out`` (:math:`W^O`, :math:`b^O`,
    ``C -> C``) and ``log_beta`` (:math:`\log\beta`, zero: :math:`\beta = 1`).

    Shapes: ``x: (B, N, C)`` ball points, ``mask: (B, N)`` bool or None -> ``(B, N, C)`` ball points; padded nodes
    (mask False) get no weight and output the origin.
    """

    def __init__(self, dim: int, heads: int = 8, c: float = 1.0, *, bias: bool = True) -> None:
        super().__init__()
        self.head_dim = head_width(dim, heads)
        self.dim = dim
        self.heads = heads
        flag("bias", bias)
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
        check_nodes(x, self.dim, mask)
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
        return zero_padded_rows(y, mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}"

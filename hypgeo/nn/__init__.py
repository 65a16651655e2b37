"""Hyperbolic and graph-attention layers on node sets ``(B, N, C)``.

``maps`` (ToPoincare, FromPoincare), ``linear`` (MobiusLinear, HypMLR), ``attention`` (GraphAttention,
MetricAttention, HyperbolicAttention) and ``fusion`` (DualSpaceAttention). The layers call ``hypgeo.poincare``
for all ball maths.
"""

from hypgeo.nn.attention import ATTENTION_STYLES, METRICS, AttentionStyle, GraphAttention, MetricAttention

__all__ = ["ATTENTION_STYLES", "METRICS", "AttentionStyle", "GraphAttention", "MetricAttention"]

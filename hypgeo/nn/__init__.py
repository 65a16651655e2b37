"""Hyperbolic and graph-attention layers on node sets ``(B, N, C)``.

``maps`` (ToPoincare, FromPoincare), ``linear`` (MobiusLinear, HypMLR), ``attention`` (GraphAttention,
MetricAttention, HyperbolicAttention) and ``fusion`` (DualSpaceAttention). The layers call ``hypgeo.poincare``
for all ball maths.
"""

from hypgeo.nn.attention import (
    ATTENTION_STYLES,
    METRICS,
    AttentionStyle,
    GraphAttention,
    HyperbolicAttention,
    MetricAttention,
)
from hypgeo.nn.fusion import HYPERBOLIC_BRANCHES, DualSpaceAttention
from hypgeo.nn.linear import HypMLR, MobiusLinear
from hypgeo.nn.maps import Curvature, FromPoincare, ToPoincare

__all__ = [
    "ATTENTION_STYLES",
    "HYPERBOLIC_BRANCHES",
    "METRICS",
    "AttentionStyle",
    "Curvature",
    "DualSpaceAttention",
    "FromPoincare",
    "GraphAttention",
    "HyperbolicAttention",
    "HypMLR",
    "MetricAttention",
    "MobiusLinear",
    "ToPoincare",
]

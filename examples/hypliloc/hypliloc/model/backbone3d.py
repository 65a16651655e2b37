"""The 3D branch of HypLiLoc (Sec. 3.2, Figure 3): PointNet++ with SAGA layers, giving F^3D.

    points (B, N, 3) -> [SA -> GA] x L_3D -> group-all MLP -> per-node MLP -> linear -> F^3D (B, K, C)

A SAGA layer is a set abstraction (local max-pooled neighbourhoods, :class:`SetAbstraction`) followed by a
graph attention layer over the complete graph of its centroids (eqs. FC, Ak: ``hypgeo.nn.GraphAttention``),
which lets every centroid aggregate global context. With the paper preset: 4096 points -> 384 centroids x 128
-> 64 centroids x 256 -> group-all 64 x 1024 -> 64 x 256 -> F^3D: 64 nodes x 512.
"""

from __future__ import annotations

import torch
from torch import nn

from hypgeo.nn import GraphAttention
from hypliloc.model.config import ModelConfig
from hypliloc.model.pointnet2 import GroupAll, SetAbstraction, SharedMLP

__all__ = ["GlobalAttention", "PointBackbone"]


class GlobalAttention(nn.Module):
    """The GA of a SAGA layer, applied ``passes`` times with shared weights, outputs summed.

    ``passes = 1``: ``GA(P)`` (the paper); ``passes = 2``: ``GA(P) + GA(GA(P))`` (the published code).
    ``style``: a ``hypgeo.nn`` attention style (``ModelConfig.nn_attention_style``).

    Shapes: ``x: (B, K, C) -> (B, K, C)``.
    """

    def __init__(self, dim: int, heads: int, style: str, passes: int = 1):
        super().__init__()
        self.attention = GraphAttention(dim, heads, style=style)
        self.passes = passes

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.attention(x)
        out = x
        for _ in range(self.passes - 1):
            x = self.attention(x)
            out = out + x
        return out


class PointBackbone(nn.Module):
    """PointNet++ with a GA layer after each SA layer (SAGA, L_3D = ``len(config.sa_centroids)``).

    Shapes: ``points: (B, N, 3)`` -> ``F^3D: (B, sa_centroids[-1], feature_dim)``.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.sa = nn.ModuleList()
        in_dim = 0
        for k, radius, nsample, widths in zip(
            config.sa_centroids, config.sa_radii, config.sa_neighbours, config.sa_mlps
        ):
            self.sa.append(SetAbstraction(k, float(radius), nsample, in_dim, widths, sampling=config.sampling))
            in_dim = widths[-1]
        self.ga = None
        if config.graph_attention_3d:
            self.ga = nn.ModuleList(
                GlobalAttention(w[-1], config.heads, config.nn_attention_style, config.ga_passes)
                for w in config.sa_mlps
            )
        self.group_all = GroupAll(in_dim, config.global_mlp)
        self.node_mlp = SharedMLP(config.global_mlp[-1], config.node_mlp)
        self.out = nn.Linear(config.node_mlp[-1], config.feature_dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        xyz, feats = points, None
        for i, sa in enumerate(self.sa):
            xyz, feats = sa(xyz, feats)
            if self.ga is not None:
                feats = self.ga[i](feats)
        return self.out(self.node_mlp(self.group_all(xyz, feats)))

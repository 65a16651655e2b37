"""The feature fusion block of HypLiLoc (Sec. 3.4): merge, space-specific and modal-specific interaction.

The model's block, built on the general two-space layer :class:`hypgeo.nn.DualSpaceAttention` (``hypgeo/nn/fusion.py``).

Feature merging (eq. merge): every modality's nodes, l2-normalised, and one mean-pooled node per modality
(pooled, then l2-normalised, as the published code) form one complete graph:

    F = { F^3D, F^sph, Pooling(F^3D), Pooling(F^sph) }          (paper preset: 64 + 23 + 2 = 89 nodes)

Space-specific interaction: ``F^space = w^E GA_E(F) + w^H GA_H(exp_0^c(F))`` with the learnable metric of eq. AMk
(``hypgeo.nn.DualSpaceAttention``). Modal-specific interaction: the merged nodes are split back per modality
(the pooled nodes dropped); the 3D nodes pass MLP -> GA with the metric -> MLP, the projection nodes, put back
on their H' x W' grid, a ResNet basic block; then they are merged again.
"""

from __future__ import annotations

import torch
from torch import nn

from hypgeo.nn import DualSpaceAttention, MetricAttention
from hypliloc.model.config import ModelConfig
from hypliloc.model.resnet import BasicBlock
from hypliloc.model.spherical import nodes_to_grid

__all__ = ["merge", "NodeMLP", "PointInteraction", "GridInteraction", "FeatureFusionBlock"]


def merge(node_sets: list[torch.Tensor], normalise: bool = True) -> torch.Tensor:
    """Eq. merge: ``[n(F_1); ...; n(F_m); n(mean F_1); ...; n(mean F_m)]`` with ``n`` the l2 normalisation.

    ``normalise=False`` skips ``n`` (the published code's later merges).

    Shapes: ``node_sets[i]: (B, N_i, C)`` -> ``(B, sum_i N_i + m, C)``.
    """
    pooled = [x.mean(dim=1, keepdim=True) for x in node_sets]
    nodes = torch.cat([*node_sets, *pooled], dim=1)
    return nn.functional.normalize(nodes, dim=-1) if normalise else nodes


class NodeMLP(nn.Module):
    """``x -> ReLU(LayerNorm(x W + b))`` on each node (the MLPs around the 3D nodes' GA).

    Shapes: ``(B, N, C) -> (B, N, C)``.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.linear = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.norm(self.linear(x)))


class PointInteraction(nn.Module):
    """Modal-specific interaction of the 3D nodes: MLP -> GA with the learnable metric (eq. AMk) -> MLP.

    Shapes: ``(B, N, C) -> (B, N, C)``.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        dim = config.feature_dim
        self.mlp_in = NodeMLP(dim)
        self.attention = MetricAttention(
            dim, config.heads, metric=config.metric, metric_init=config.metric_init,
            style=config.nn_attention_style,
        )
        self.mlp_out = NodeMLP(dim)

    def forward(self, nodes: torch.Tensor, grid: tuple[int, int] | None = None) -> torch.Tensor:
        return self.mlp_out(self.attention(self.mlp_in(nodes)))


class GridInteraction(nn.Module):
    """Modal-specific interaction of projection nodes: a ResNet basic block on their H' x W' grid.

    Shapes: ``nodes: (B, H' W', C)``, ``grid = (H', W')`` -> ``(B, H' W', C)``.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.block = BasicBlock(dim, dim)

    def forward(self, nodes: torch.Tensor, grid: tuple[int, int] | None = None) -> torch.Tensor:
        if grid is None:
            raise ValueError("GridInteraction needs the (H', W') grid of the projection nodes")
        return self.block(nodes_to_grid(nodes, grid)).flatten(2).transpose(1, 2)


class FeatureFusionBlock(nn.Module):
    """One feature fusion block (FFB): space-specific interaction, then (optionally) modal-specific + merge.

    Args:
        config: the model configuration (width, heads, metric, curvature, branches, style).
        modalities: the modalities in merge order, e.g. ("3d", "sph").
        modal_stage: False drops the modal-specific stage and the merge (the published code's last block).
        normalise: whether the closing merge l2-normalises (paper) or not (published code).

    ``forward(fused (B, M, C), counts, grids, raw (B, M, C)) -> (fused, raw)``, each ``(B, M, C)``, with
    ``counts[i]`` the node count of modality i (M = sum(counts) + len(counts)), ``grids[i]`` its (H', W') grid or
    None for the 3D nodes, and ``raw`` the nodes before the merge's l2 normalisation (what the hyperbolic branch
    maps when ``config.ball_input == "raw"``).
    """

    def __init__(self, config: ModelConfig, modalities: tuple[str, ...], modal_stage: bool = True,
                 normalise: bool = True):
        super().__init__()
        self.space = DualSpaceAttention(
            config.feature_dim,
            config.heads,
            config.curvature,
            metric=config.metric,
            metric_init=config.metric_init,
            style=config.nn_attention_style,
            hyperbolic=config.nn_hyperbolic,
            learnable_c=config.learnable_curvature,
            euclidean_branch=config.euclidean_branch,
            hyperbolic_branch=config.hyperbolic_branch,
        )
        self.modal = None
        if modal_stage:
            self.modal = nn.ModuleList(
                PointInteraction(config) if m == "3d" else GridInteraction(config.feature_dim) for m in modalities
            )
        self.normalise = normalise
        self.raw_ball_input = config.ball_input == "raw"

    def forward(
        self, fused: torch.Tensor, counts: list[int], grids: list[tuple[int, int] | None], raw: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``fused`` the block's input, ``raw`` the same nodes before the l2 normalisation of the merge that made
        them (``fused`` itself where that merge did not normalise) -> ``(fused, raw)`` of the block's output."""
        if fused.shape[1] != sum(counts) + len(counts):
            raise ValueError(f"{fused.shape[1]} fused nodes, expected {sum(counts)} + {len(counts)} pooled")
        fused = self.space(fused, ball_x=raw if self.raw_ball_input else None)
        if self.modal is None:
            return fused, fused
        parts = fused.split([*counts, len(counts)], dim=1)[:-1]
        parts = [stage(x, grid) for stage, x, grid in zip(self.modal, parts, grids)]
        raw = merge(parts, normalise=False)
        return (nn.functional.normalize(raw, dim=-1) if self.normalise else raw), raw

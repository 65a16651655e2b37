"""Pose regression heads (paper eq. regression): global average pooling, then two parallel MLPs.

As PointLoc's decoding head: one MLP regresses the translation t, the other the rotation as the 3-vector
logarithm of the unit quaternion, log q. Hidden layers use LeakyReLU(0.2); the output layers are linear.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PoseHead"]


def _mlp(in_dim: int, hidden: tuple[int, ...], slope: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.LeakyReLU(slope)]
        in_dim = width
    layers.append(nn.Linear(in_dim, 3))
    return nn.Sequential(*layers)


class PoseHead(nn.Module):
    """``(t, log q) = g(Pooling(F))`` with ``g`` two MLPs ``C -> hidden... -> 3``.

    Args:
        in_dim: node channels C.
        hidden: hidden widths of each MLP (paper preset (128, 64), as the published head).
        slope: LeakyReLU negative slope.

    Shapes: ``nodes: (B, N, C)`` -> ``{"t": (B, 3), "q": (B, 3)}``.
    """

    def __init__(self, in_dim: int, hidden: tuple[int, ...] = (128, 64), slope: float = 0.2):
        super().__init__()
        self.translation = _mlp(in_dim, hidden, slope)
        self.rotation = _mlp(in_dim, hidden, slope)

    def forward(self, nodes: torch.Tensor) -> dict[str, torch.Tensor]:
        pooled = nodes.mean(dim=1)
        return {"t": self.translation(pooled), "q": self.rotation(pooled)}

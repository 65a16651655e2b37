"""The projection branches of HypLiLoc (Sec. 3.1, eq. Fsph): a ResNet on the spherical (or BEV) image.

    I^sph (B, C_in, H, W) -> ResNet34 conv1..layer4 -> F^sph (B, C, H', W') -> nodes (B, H' W', C)

The nodes are the cells of the last feature map in row-major order (paper preset: 1 x 32 x 720 -> 512 x 1 x 23
-> 23 nodes). The same module, with its own weights, serves the BEV image of Table 5.
"""

from __future__ import annotations

import torch
from torch import nn

from hypliloc.model.resnet import ResNet, load_imagenet_weights

__all__ = ["ProjectionBranch", "nodes_to_grid"]


def nodes_to_grid(nodes: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Inverse of the node flattening: ``(B, H' W', C) -> (B, C, H', W')``."""
    b, n, c = nodes.shape
    if n != grid[0] * grid[1]:
        raise ValueError(f"{n} nodes do not fill a {grid[0]} x {grid[1]} grid")
    return nodes.transpose(1, 2).reshape(b, c, grid[0], grid[1])


class ProjectionBranch(nn.Module):
    """ResNet trunk whose output cells are graph nodes.

    Args:
        in_channels: image channels (1 for the range image).
        blocks, width: the ResNet's basic blocks per stage and first-stage width ((3, 4, 6, 3), 64: ResNet34).
        pretrained: a torchvision-format ImageNet state dict file to load, or None.

    ``forward(image: (B, C_in, H, W)) -> (nodes (B, H' W', 8 width), (H', W'))``.
    """

    def __init__(self, in_channels: int, blocks: tuple[int, int, int, int], width: int, pretrained: str | None):
        super().__init__()
        self.resnet = ResNet(blocks, in_channels=in_channels, width=width)
        if pretrained is not None:
            load_imagenet_weights(self.resnet, pretrained)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        features = self.resnet(image)
        grid = (features.shape[2], features.shape[3])
        return features.flatten(2).transpose(1, 2), grid

"""ResNet (He et al., CVPR 2016) trunk for the projection branches: conv1 .. layer4, no pooling or classifier.

Written for this project in the layout of torchvision's ``resnet.py`` (a block class, a network class, small
builders) and with the same parameter names, so an ImageNet state dict saved by torchvision loads with
:func:`load_imagenet_weights`. ``in_channels`` defaults to 1 (the range image); the output stride is 32. The
CPU speed-ups the HypLiLoc network applies to it (trimmed kernels, channels-last layout) are in
:mod:`hypliloc.model.speedups`.

Shapes: ``x: (B, in_channels, H, W) -> (B, 8 * width, H', W')`` with ``(H', W') = output_size(H, W)``.
"""

from __future__ import annotations

import os

import torch
from torch import nn

__all__ = ["BasicBlock", "ResNet", "resnet18", "resnet34", "output_size", "load_imagenet_weights"]


def conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    """3x3 convolution with padding 1, no bias."""
    return nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a shortcut: ``y = ReLU(BN(conv(ReLU(BN(conv(x))))) + shortcut(x))``.

    The shortcut is the identity, or a strided 1x1 convolution + BN when the shape changes.

    Shapes: ``x: (B, in_ch, H, W) -> (B, out_ch, ceil(H / stride), ceil(W / stride))``.
    """

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv3x3(in_ch, out_ch, stride)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(out_ch, out_ch)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, kernel_size=1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + shortcut)


class ResNet(nn.Module):
    """A ResNet of basic blocks: stem (7x7/2 conv, BN, ReLU, 3x3/2 max-pool) and four stages.

    Args:
        blocks: basic blocks per stage, e.g. (3, 4, 6, 3) for ResNet34.
        in_channels: channels of the input image.
        width: channels of the first stage; the stages have width x (1, 2, 4, 8), strides (1, 2, 2, 2).
    """

    def __init__(self, blocks: tuple[int, int, int, int], in_channels: int = 1, width: int = 64):
        super().__init__()
        if len(blocks) != 4 or min(blocks) < 1:
            raise ValueError(f"ResNet needs four stages of at least one block, got blocks = {blocks}")
        if in_channels < 1 or width < 1:
            raise ValueError(f"ResNet needs in_channels >= 1 and width >= 1, got {in_channels}, {width}")
        self.in_channels = in_channels
        self.conv1 = nn.Conv2d(in_channels, width, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        stages, ch = [], width
        for i, n in enumerate(blocks):
            out = width * 2**i
            stride = 1 if i == 0 else 2
            stages.append(nn.Sequential(*(BasicBlock(ch if j == 0 else out, out, stride if j == 0 else 1)
                                          for j in range(n))))
            ch = out
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.out_channels = ch
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"ResNet expects (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def resnet18(in_channels: int = 1, width: int = 64) -> ResNet:
    """ResNet18 trunk: (2, 2, 2, 2) basic blocks."""
    return ResNet((2, 2, 2, 2), in_channels, width)


def resnet34(in_channels: int = 1, width: int = 64) -> ResNet:
    """ResNet34 trunk: (3, 4, 6, 3) basic blocks (about 21.3 M parameters at width 64, 3 input channels)."""
    return ResNet((3, 4, 6, 3), in_channels, width)


def output_size(height: int, width: int) -> tuple[int, int]:
    """Spatial size of the trunk's output for an ``height x width`` input (stride 32, rounding as the convs).

    Each of the five stride-2 steps (7x7 conv pad 3, 3x3 max-pool pad 1, three 3x3 convs pad 1) maps
    ``s -> floor((s - 1) / 2) + 1``; e.g. 32 x 720 -> 1 x 23.
    """
    for _ in range(5):
        height, width = (height - 1) // 2 + 1, (width - 1) // 2 + 1
    return height, width


def load_imagenet_weights(model: ResNet, path: str | os.PathLike) -> None:
    """Load a torchvision-format ResNet state dict from a local file into ``model``, in place.

    The file is read with ``torch.load(..., weights_only=True)``. The classifier (``fc.*``) is ignored, as
    the trunk has none. With ``model.in_channels == 1`` the RGB filters of ``conv1`` are summed over the
    colour axis (a grey image through the RGB filters); any other channel count must match the file.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a state dict, or its keys or shapes do not match ``model``.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no ImageNet weights file at {os.fspath(path)!r}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise ValueError(f"{os.fspath(path)!r} does not hold a state dict (got {type(state).__name__})")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = model.state_dict()
    missing, unexpected = sorted(own.keys() - state.keys()), sorted(state.keys() - own.keys())
    if missing or unexpected:
        raise ValueError(
            f"weights in {os.fspath(path)!r} do not match the ResNet: missing {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}"
        )
    conv1 = state["conv1.weight"]
    if model.in_channels == 1 and conv1.dim() == 4 and conv1.shape[1] == 3:
        state["conv1.weight"] = conv1.sum(dim=1, keepdim=True)
    for key, value in state.items():
        if value.shape != own[key].shape:
            raise ValueError(
                f"weights in {os.fspath(path)!r}: {key} has shape {tuple(value.shape)}, "
                f"the model expects {tuple(own[key].shape)}"
            )
    model.load_state_dict(state)

"""ResNet (He et al., CVPR 2016) trunk for the projection branches: conv1 .. layer4, no pooling or classifier.

Written for this project in the layout of torchvision's ``resnet.py`` (a block class, a network class, small
builders) and with the same parameter names, so an ImageNet state dict saved by torchvision loads with
:func:`load_imagenet_weights`. ``in_channels`` defaults to 1 (the range image); the output stride is 32.

Shapes: ``x: (B, in_channels, H, W) -> (B, 8 * width, H', W')`` with ``(H', W') = output_size(H, W)``.
"""

from __future__ import annotations

import functools
import os

import torch
from torch import nn

__all__ = [
    "TrimmedConv2d", "live_taps", "BasicBlock", "ResNet", "resnet18", "resnet34", "output_size",
    "load_imagenet_weights",
]


def live_taps(size: int, kernel: int, stride: int, padding: int, dilation: int) -> tuple[int, int, int] | None:
    """Along one axis of a zero-padded convolution, the kernel taps that ever touch the input.

    Output ``o`` reads, through tap ``r``, input position ``i = o s - p + r d``; tap ``r`` is live when some
    ``o in [0, out)`` gives ``0 <= i < size``, with ``out = floor((size + 2p - d (k - 1) - 1) / s) + 1``. Dropping
    the dead taps before the first live one and after the last and padding by ``p' = p - first d`` keeps every
    output's window on the same input positions.

    Returns:
        ``(first, stop, p')``: keep taps ``first .. stop - 1`` with symmetric padding ``p'``; or None when every
        tap is live, or when the trimmed convolution would not give the same ``out`` with symmetric padding.
        E.g. ``live_taps(1, 3, 1, 1, 1) == (1, 2, 0)``: on a 1-row input only the middle row of a 3-row kernel
        sees data.
    """
    out = (size + 2 * padding - dilation * (kernel - 1) - 1) // stride + 1
    if out < 1:
        return None
    live = []
    for r in range(kernel):
        shift = r * dilation - padding  # input position of output 0 through tap r
        lo = max(0, -(shift // stride))  # first o with o s + shift >= 0
        hi = min(out - 1, (size - 1 - shift) // stride)  # last o with o s + shift <= size - 1
        if lo <= hi:
            live.append(r)
    if not live or (live[0] == 0 and live[-1] == kernel - 1):
        return None
    first, stop = live[0], live[-1] + 1
    new_padding = padding - first * dilation
    if new_padding < 0 or (size + 2 * new_padding - dilation * (stop - first - 1) - 1) // stride + 1 != out:
        return None
    return first, stop, new_padding


_cached_live_taps = functools.lru_cache(maxsize=1024)(live_taps)


class TrimmedConv2d(nn.Conv2d):
    """``nn.Conv2d`` (zero padding) that leaves out the kernel rows and columns that only ever meet the padding.

    On an input of height 1 with padding 1, the top and bottom rows of a 3 x 3 kernel multiply padding zeros at
    every output, so the convolution equals the 1 x 3 convolution with the kernel's middle row and no vertical
    padding: the same outputs up to float rounding (the sums lose only zero terms), a third of the work. The
    taps are found per input size by :func:`live_taps` (height 1 or width 1 at stride 1, height 2 at stride 2,
    ...); inputs where every tap is live run the plain convolution.

    Parameters, state dict keys and initialisation are those of ``nn.Conv2d``. With autograd recording for the
    weight (training) the kernel is sliced on every call, so the gradient reaches the live taps and the dead ones
    get zero, as in the full convolution. Otherwise (inference) the trimmed kernel is kept as a contiguous copy,
    in the autocast dtype when autocast is on, and reused while the weight is unchanged (same storage, same
    version counter): slicing it anew would read the whole weight on every call.

    Shapes: as ``nn.Conv2d``, ``(B, C_in, H, W) -> (B, C_out, H', W')``.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._trimmed: tuple[tuple, torch.Tensor, torch.Tensor] | None = None  # (key, source weight, kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.padding_mode != "zeros" or isinstance(self.padding, str) or x.dim() < 3:
            return super().forward(x)
        taps = live_taps if torch.compiler.is_compiling() else _cached_live_taps  # dynamo traces no lru_cache
        rows = taps(x.shape[-2], self.kernel_size[0], self.stride[0], self.padding[0], self.dilation[0])
        cols = taps(x.shape[-1], self.kernel_size[1], self.stride[1], self.padding[1], self.dilation[1])
        if rows is None and cols is None:
            return super().forward(x)
        kh, kw = self.kernel_size
        r0, r1, ph = rows if rows is not None else (0, kh, self.padding[0])
        c0, c1, pw = cols if cols is not None else (0, kw, self.padding[1])
        weight = self._kernel(r0, r1, c0, c1)
        return nn.functional.conv2d(x, weight, self.bias, self.stride, (ph, pw), self.dilation, self.groups)

    def _kernel(self, r0: int, r1: int, c0: int, c1: int) -> torch.Tensor:
        """``weight[:, :, r0:r1, c0:c1]``: a view where autograd records it, else the cached contiguous copy."""
        w = self.weight
        if torch.compiler.is_compiling() or (torch.is_grad_enabled() and w.requires_grad) or torch.is_inference(w):
            return w[:, :, r0:r1, c0:c1]
        device = w.device.type
        dtype = w.dtype
        if w.dtype == torch.float32 and torch.is_autocast_enabled(device):
            dtype = torch.get_autocast_dtype(device)
        key = (r0, r1, c0, c1, dtype, w.data_ptr(), w._version, torch.is_inference_mode_enabled())
        if self._trimmed is None or self._trimmed[0] != key:
            # the source is held so that its storage, and so its address in the key, cannot be reused
            kernel = w.detach()[:, :, r0:r1, c0:c1].to(dtype).contiguous(memory_format=_memory_format(w))
            self._trimmed = (key, w.detach(), kernel)
        return self._trimmed[2]


def _memory_format(w: torch.Tensor) -> torch.memory_format:
    """channels_last for a channels-last weight (``model.to(memory_format=torch.channels_last)``), else contiguous."""
    if w.dim() == 4 and not w.is_contiguous() and w.is_contiguous(memory_format=torch.channels_last):
        return torch.channels_last
    return torch.contiguous_format


def _conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> TrimmedConv2d:
    return TrimmedConv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a shortcut: ``y = ReLU(BN(conv(ReLU(BN(conv(x))))) + shortcut(x))``.

    The shortcut is the identity, or a strided 1x1 convolution + BN when the shape changes.

    Shapes: ``x: (B, in_ch, H, W) -> (B, out_ch, ceil(H / stride), ceil(W / stride))``.
    """

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = _conv3x3(in_ch, out_ch, stride)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(out_ch, out_ch)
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
        x = self.relu(self.bn1(self.conv1(x)))
        if x.device.type == "cpu" and not (torch.is_grad_enabled() and x.requires_grad) and x.is_contiguous():
            # ATen's CPU max-pool vectorises over channels only in channels-last layout: there it is about 5x
            # faster on these maps, layout changes included (slower in training, so not there); max is exact
            x = self.maxpool(x.contiguous(memory_format=torch.channels_last)).contiguous()
        else:
            x = self.maxpool(x)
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

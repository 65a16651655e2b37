"""Speed-ups of the HypLiLoc network that compute the same function, each applied when asked, in place.

* :func:`use_fast_kernels` (``HypLiLoc.use_fast_kernels()``), for training and inference: :func:`trim_kernels`
  replaces every 3x3 convolution of a :class:`hypliloc.model.resnet.BasicBlock` by a :class:`TrimmedConv2d` (kernel
  taps that only meet the zero padding left out), and :func:`channels_last_trunks` makes every
  :class:`hypliloc.model.resnet.ResNet` compute in channels-last layout (its stem becomes a
  :class:`ChannelsLastConv2d`, its weights are made channels-last). The new modules
  hold the old ones' parameters: the parameters, state dict keys and values stay, so a checkpoint loads either
  way and the outputs agree up to float rounding (the trimmed sums lose only zero terms; the channels-last kernels
  sum in another order). ``hypliloc train`` builds its network with them
  (:func:`hypliloc.train.build_model_from_config`), and so do ``hypliloc evaluate``
  (:func:`hypliloc.evaluate.model_from_checkpoint`) and ``hypliloc bench``.
* :func:`fold_batch_norms`, for inference in eval mode: the batch norms of every
  :class:`hypliloc.model.pointnet2.SharedMLP` folded into their linear maps, once
  (:meth:`~hypliloc.model.pointnet2.SharedMLP.fold_batch_norm`); :func:`hypliloc.evaluate.predict` folds the
  model it runs (the training loop's validation too).
* :func:`freeze`, for inference with weights that no optimiser changes: every :class:`TrimmedConv2d` caches its
  trimmed kernel.
* :func:`fuse_for_inference` (``HypLiLoc.fuse_for_inference()``): all of them, in eval mode (``hypliloc
  evaluate``, ``hypliloc bench``).

``model.train()`` undoes the folding and the caching (the fast kernels stay: they are the training's too). A
network built by :class:`hypliloc.model.HypLiLoc` or :func:`hypliloc.model.build_model` is the plain one, of
plain ``nn.Conv2d`` and ``ResNet`` modules, until one of these is called.
"""

from __future__ import annotations

import functools

import torch
from torch import nn

from hypliloc.model.pointnet2 import SharedMLP
from hypliloc.model.resnet import BasicBlock, ResNet

__all__ = [
    "live_taps", "TrimmedConv2d", "ChannelsLastConv2d", "trim_kernels", "channels_last_trunks", "use_fast_kernels",
    "fold_batch_norms", "freeze", "fuse_for_inference",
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

    Parameters, state dict keys and initialisation are those of ``nn.Conv2d``. The kernel is sliced on every call,
    so the gradient reaches the live taps and the dead ones get zero, as in the full convolution. A layer frozen
    by :func:`freeze` (evaluation and benchmarks of fixed weights) instead keeps the trimmed kernel as a
    contiguous copy, in the autocast dtype when autocast is on, when no autograd records the weight, and reuses it
    while the weight keeps its storage and version counter: that saves reading the whole weight on every call
    and, under autocast, casting it. Only frozen layers cache because the version
    counter does not see every update: torch's fused optimisers (``Adam(fused=True)``, ``SGD(fused=True)``, the
    training loop's) change the parameters in place without bumping it, so a cached copy would outlive the step
    (validation during training would run stale kernels). ``train()`` unfreezes the layer and drops the copy.

    Shapes: as ``nn.Conv2d``, ``(B, C_in, H, W) -> (B, C_out, H', W')``.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._frozen = False  # set by freeze(): the trimmed kernel may be cached
        self._trimmed: tuple[tuple, torch.Tensor, torch.Tensor] | None = None  # (key, source weight, kernel)

    def train(self, mode: bool = True) -> "TrimmedConv2d":
        if mode:  # weights about to change, possibly unseen by the version counter: no cached kernel
            self._frozen = False
            self._trimmed = None
        return super().train(mode)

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
        """``weight[:, :, r0:r1, c0:c1]``: a view, or in a frozen layer outside autograd the cached contiguous copy."""
        w = self.weight
        if (not self._frozen or torch.compiler.is_compiling() or (torch.is_grad_enabled() and w.requires_grad)
                or torch.is_inference(w)):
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


class ChannelsLastConv2d(nn.Conv2d):
    """``nn.Conv2d`` that first makes a 4-D input channels-last: as the stem of a :class:`hypliloc.model.resnet.ResNet`
    whose weights are channels-last (:func:`use_fast_kernels` converts them), it makes the whole trunk compute in
    that layout (each layer's output keeps its input's), so the convolutions, batch norms and the stem's max-pool
    run oneDNN's and ATen's channels-last CPU kernels, which vectorise over channels: ATen's CPU max-pool does so
    only in this layout, and the stem's single-channel 7x7 convolution's backward is several times faster in it.
    The trunk's output is a channels-last tensor of the plain trunk's shape and values (up to float rounding).

    Measured with ``examples/hypliloc/studies/train_speed.py`` (docs/hypliloc.md, "Where the training step's time goes").

    Shapes: as ``nn.Conv2d``, ``(B, C_in, H, W) -> (B, C_out, H', W')``.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 4:
            x = x.contiguous(memory_format=torch.channels_last)
        return super().forward(x)


def _holding(cls: type[nn.Conv2d], conv: nn.Conv2d) -> nn.Conv2d:
    """A ``cls`` of ``conv``'s settings holding ``conv``'s own parameters (the same tensors: an optimiser built on
    them keeps them) and mode; it is made on the meta device, so no random number is drawn and no memory taken for
    weights that are replaced at once."""
    new = cls(conv.in_channels, conv.out_channels, conv.kernel_size, stride=conv.stride, padding=conv.padding,
              dilation=conv.dilation, groups=conv.groups, bias=conv.bias is not None, padding_mode=conv.padding_mode,
              device="meta")
    new.weight = conv.weight
    new.bias = conv.bias
    return new.train(conv.training)


def trim_kernels(model: nn.Module) -> nn.Module:
    """Replace, in place, the 3x3 convolutions of every ``BasicBlock`` of ``model`` by :class:`TrimmedConv2d`
    holding their parameters (the same tensor objects). Calling it again changes nothing; hooks registered on a
    replaced convolution stay with the old module. Returns ``model``."""
    for module in list(model.modules()):
        if isinstance(module, BasicBlock):
            for name in ("conv1", "conv2"):
                if type(getattr(module, name)) is nn.Conv2d:
                    setattr(module, name, _holding(TrimmedConv2d, getattr(module, name)))
    return model


def channels_last_trunks(model: nn.Module) -> nn.Module:
    """Make every ``ResNet`` of ``model`` compute in channels-last layout, in place: its stem replaced by a
    :class:`ChannelsLastConv2d` holding its parameters, its weights made channels-last (the same tensor objects and
    values, other strides). Calling it again changes nothing. Returns ``model``."""
    for module in list(model.modules()):
        if isinstance(module, ResNet):
            if type(module.conv1) is nn.Conv2d:
                module.conv1 = _holding(ChannelsLastConv2d, module.conv1)
            module.to(memory_format=torch.channels_last)
    return model


def use_fast_kernels(model: nn.Module) -> nn.Module:
    """:func:`trim_kernels` and :func:`channels_last_trunks`: the same parameters and state dict, the function of
    the plain network up to float rounding. Returns ``model``."""
    return channels_last_trunks(trim_kernels(model))


def fold_batch_norms(model: nn.Module) -> nn.Module:
    """Fold, once, the batch norms of every :class:`hypliloc.model.pointnet2.SharedMLP` of ``model`` into their
    linear maps (:meth:`~hypliloc.model.pointnet2.SharedMLP.fold_batch_norm`; those folded already stay as they
    are). ``model.train()`` undoes it. Returns ``model``.

    Raises:
        RuntimeError: a SharedMLP of ``model`` is in training mode (call ``model.eval()`` first).
    """
    for module in model.modules():
        if isinstance(module, SharedMLP):
            module.fold_batch_norm()
    return model


def freeze(model: nn.Module) -> nn.Module:
    """Let every :class:`TrimmedConv2d` of ``model`` cache its trimmed kernel (see there): for inference with
    weights that no optimiser changes (``hypliloc evaluate``, ``hypliloc bench``). ``model.train()`` undoes it.
    Returns ``model``."""
    for module in model.modules():
        if isinstance(module, TrimmedConv2d):
            module._frozen = True
    return model


def fuse_for_inference(model: nn.Module) -> nn.Module:
    """``model`` set up for inference with fixed weights, in place: eval mode, :func:`use_fast_kernels`,
    :func:`fold_batch_norms`, :func:`freeze`. It computes the function of the plain network in eval mode (up to
    float rounding), under ``torch.no_grad()`` or ``torch.inference_mode()`` (a folded batch norm carries no
    gradient: a forward that autograd records is refused). ``model.train()`` undoes the folding and the caching and
    leaves the fast kernels, so the network trains as ``hypliloc train`` trains it; loading a state dict drops the
    folded batch norms (the cached kernels follow the weights by themselves). Returns ``model``."""
    model.eval()
    use_fast_kernels(model)
    fold_batch_norms(model)
    return freeze(model)

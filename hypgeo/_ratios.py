"""Float64 per-row ratios that stay finite and exact where the plain formula is 0/0 or rounds: ``tanh(t)/t``,
``asinh(t)/t`` (``|t|`` floored at :data:`hypgeo._limits.TINY`: both are flat at 0 to float64 precision, so the
floor changes no value and gives the right, zero, derivative there) and the cap ``min(1, (m/n)^p)``."""

from __future__ import annotations

import torch
from torch import Tensor

from hypgeo._limits import TINY

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported


def asinh_ratio(t: Tensor) -> Tensor:
    """``asinh(t)/t`` (even, 1 at 0) in the dtype of ``t``, exact and NaN-free at ``t = 0``."""
    a = torch.clamp_min(t.abs(), TINY)
    return torch.asinh(a) / a


def tanh_ratio(t: Tensor) -> Tensor:
    """``tanh(t)/t`` (even, 1 at 0) in the dtype of ``t``, exact and NaN-free at ``t = 0`` and at large ``|t|``."""
    a = torch.clamp_min(t.abs(), TINY)
    return torch.tanh(a) / a


def capped_ratio(m: float | Tensor, n: Tensor, power: float = 0.5) -> Tensor:
    """``(m / n)**power`` where ``n > m``, exactly 1 elsewhere (float64 per-row factors that cap a norm at ``m``).

    Written with ``where`` rather than ``m / max(n, m)``: torch evaluates ``number / tensor`` as a reciprocal
    times the number, so ``m / m`` can come out one ulp below 1, which moved points that were already inside (the
    cause of ``project`` not being idempotent and of ``a (+) 0 != a``). The unselected branch is finite, so its
    (masked) gradient is 0, not NaN."""
    ratio = m / torch.clamp_min(n, m)
    if power != 1.0:
        ratio = ratio.pow(power)
    return torch.where(n > m, ratio, 1.0)

"""The argument and input checks of every ``hypgeo.nn`` layer, in one place.

Constructor arguments: :func:`positive_int` (widths, heads, depths), :func:`positive_number` (radii, eps,
momentum; optionally capped or None), :func:`flag` (switches that must be a real bool), :func:`one_of` (a name from
a fixed vocabulary) and :func:`head_width` (``heads`` dividing ``dim``). The curvature ``c`` of a layer is checked
by the public :func:`hypgeo.nn.maps.check_curvature`, which defers to hypgeo's one curvature rule.
Each raises ``ValueError`` naming the argument and the bad value.

Inputs of ``forward``: :func:`check_nodes` (node sets ``(B, N, C)`` with an optional ``(B, N)`` mask),
:func:`check_width` (points ``(..., D)``), :func:`check_lorentz_width` (hyperboloid points ``(..., D + 1)``)
and :func:`check_rows_mask` (a mask over the rows of ``(..., D)`` points). :func:`zero_padded_rows` sets the rows of
padded nodes to zero (the origin of the ball).
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import torch
from torch import Tensor

from hypgeo._numerics import same_size

__all__: list[str] = []


def positive_int(name: str, value: Any) -> int:
    """``value`` after checking it is an int > 0 (a bool is not an int here)."""
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def positive_number(name: str, value: Any, *, at_most: float | None = None, none_ok: bool = False) -> float | None:
    """``value`` as a float after checking it is a finite number > 0 (and <= ``at_most`` if given); None passes
    through when ``none_ok``."""
    if value is None and none_ok:
        return None
    number = not isinstance(value, bool) and isinstance(value, (int, float))
    if not (number and math.isfinite(value) and value > 0 and (at_most is None or value <= at_most)):
        wanted = "a finite number > 0" if at_most is None else f"a number in (0, {at_most}]"
        raise ValueError(f"{name} must be {wanted}{' or None' if none_ok else ''}, got {value!r}")
    return float(value)


def flag(name: str, value: Any) -> bool:
    """``value`` after checking it is True or False (an int or a string would silently read as a bool)."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return value


def axis(name: str, value: Any) -> int:
    """``value`` after checking it is an int (a tensor axis, negative counting from the end; not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int (a tensor axis), got {value!r}")
    return value


def one_of(name: str, value: Any, choices: Iterable[Any], what: str, *, expected: str = "") -> Any:
    """``value`` after checking it is one of ``choices``; ``what`` names the vocabulary in the message, and
    ``expected`` (e.g. ``"an AttentionStyle or "``) what else the argument accepts."""
    choices = list(choices)
    if not any(type(value) is type(choice) and value == choice for choice in choices):
        raise ValueError(f"{name}: unknown {what} {value!r}; expected {expected}one of {choices}")
    return value


def head_width(dim: Any, heads: Any) -> int:
    """Check ``dim`` and ``heads`` (positive ints, ``heads`` dividing ``dim``) and return ``dim // heads``."""
    positive_int("dim", dim)
    positive_int("heads", heads)
    if dim % heads != 0:
        raise ValueError(f"heads={heads} does not divide dim={dim}")
    return dim // heads


def check_nodes(x: Tensor, dim: int, mask: Tensor | None) -> None:
    """Check that ``x`` is a ``(B, N, dim)`` node set and ``mask`` None or a matching ``(B, N)`` bool tensor."""
    if x.dim() != 3 or not same_size(x.shape[-1], dim):
        raise ValueError(f"expected nodes of shape (B, N, {dim}), got {tuple(x.shape)}")
    if mask is not None:
        if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor, got {_kind(mask)}")
        if mask.dim() != 2 or not all(same_size(a, b) for a, b in zip(mask.shape, x.shape[:2])):
            raise ValueError(f"mask shape {tuple(mask.shape)} does not match nodes {tuple(x.shape[:2])}")


def check_width(x: Tensor, width: int) -> None:
    """Check that ``x`` holds ball points of shape ``(..., width)``."""
    if x.dim() == 0 or not same_size(x.shape[-1], width):
        raise ValueError(f"expected ball points of shape (..., {width}), got {tuple(x.shape)}")


def check_lorentz_width(x: Tensor, width: int) -> None:
    """Check that ``x`` holds hyperboloid points of space width ``width``: shape ``(..., width + 1)``, the time
    coordinate first."""
    if x.dim() == 0 or not same_size(x.shape[-1], width + 1):
        raise ValueError(f"expected Lorentz points of shape (..., {width} + 1) (time coordinate first), got "
                         f"{tuple(x.shape)}")


def check_rows_mask(x: Tensor, mask: Tensor | None) -> None:
    """Check that ``mask`` is None or a bool tensor of the shape ``x.shape[:-1]`` (one entry per row of ``x``)."""
    if mask is None:
        return
    if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
        raise ValueError(f"mask must be a bool tensor, got {_kind(mask)}")
    if mask.dim() != x.dim() - 1 or not all(same_size(a, b) for a, b in zip(mask.shape, x.shape[:-1])):
        raise ValueError(f"mask shape {tuple(mask.shape)} does not match the points' rows {tuple(x.shape[:-1])}")


def zero_padded_rows(y: Tensor, mask: Tensor | None) -> Tensor:
    """``y: (..., D)`` with the rows where ``mask: (...)`` (bool, True for real rows) is False set to zero: the
    origin of the ball for ball points. ``mask=None``: ``y`` itself."""
    return y if mask is None else y * mask.unsqueeze(-1).to(y.dtype)


def _kind(value: Any) -> str:
    """How a mask that is not a bool tensor is named in a message: its dtype, or its type."""
    return f"dtype {value.dtype}" if isinstance(value, Tensor) else type(value).__name__

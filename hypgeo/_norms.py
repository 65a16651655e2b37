"""Safe float64 norms: squared norms, norms and inner products of ``(..., D)`` tensors accumulated in float64 as
``(..., 1)`` per-row scalars, with backwards that stay in the input dtype.

Big tensors ``(..., D)`` are touched only in their own dtype; per-row scalars -- squared norms, inner products, the
gap ``1 - c|x|^2`` and every transcendental function -- are computed in float64, with reductions accumulated in
float64 straight from the input (``torch.linalg.vector_norm(..., dtype=float64)``; a product of two float32 numbers
is exact in float64). The gap of a float32 point is then exact up to float64 rounding, which is where the accuracy
near the boundary comes from. In eager code on CPU the norms are taken in cache-sized chunks
(:func:`eager_norm64`); where :func:`hypgeo._tracing.plain_autograd` holds, in plain differentiable ops.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hypgeo._limits import SMALL_NORM64, TINY64, largest
from hypgeo._tracing import plain_autograd

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported


class _Norm64(torch.autograd.Function):
    """Euclidean norm accumulated in float64, with a backward that stays in the input dtype.

    Autograd's own backward of ``vector_norm(..., dtype=float64)`` upcasts the whole ``(..., D)`` tensor; this
    one forms ``x * (g / |x|)`` with the per-row factor cast down first (0 where ``|x| = 0``: a subgradient; rows
    of a tiny norm, whose factor leaves the dtype's range, as :func:`norm_grad` says). The
    backward is written in differentiable ops, so second derivatives work (``create_graph=True``).
    """

    @staticmethod
    def forward(x: Tensor, dim: int) -> Tensor:
        return eager_norm64(x, dim)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        x, dim = inputs
        ctx.dim = dim
        ctx.save_for_backward(x, output)

    @staticmethod
    def backward(ctx, g: Tensor):
        x, n = ctx.saved_tensors
        v, f = norm_grad(x, g, n, ctx.dim)
        return v * f, None


def norm_grad_coef(g: Tensor, n: Tensor, dtype: torch.dtype) -> Tensor:
    """Per-row factor ``g / |x|`` of the norm's gradient ``g x / |x|``, cast to ``dtype``: 0 where ``|x| = 0``
    (where it multiplies ``x = 0``: the subgradient 0, whose own derivative is then 0 too, not NaN), capped at the
    dtype's largest float (the rows where that cap, or a float64 norm below float64's smallest normal number,
    matters are those :func:`norm_grad` rewrites)."""
    big = largest(dtype)
    pos = n > 0
    coef = torch.where(pos, g / torch.where(pos, n, 1.0), 0.0)
    return coef.clamp(-big, big).to(dtype)


def norm_grad(x: Tensor, g: Tensor, n: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    r"""The gradient ``g x / |x|`` of a norm ``n = |x|`` (float64 ``(..., 1)``, as :func:`eager_norm64` gives it)
    for the per-row upstream gradient ``g`` (float64 ``(..., 1)``), as a pair ``(v, f)`` whose product ``v * f``
    (``f`` in the dtype of ``x``) is it: ``(x, norm_grad_coef(g, n))`` for every row whose factor ``g / |x|`` is
    a finite number of the dtype; 0 at ``x = 0`` (a subgradient).

    Rows of a tiny norm (subnormal coordinates: a float32 row of norm ``1e-40`` has ``g/|x| = 2e40`` for
    ``g = 2``, beyond float32's range, and the old cap gave the gradient ``1e-40 * 3.4e38 = 0.034``; a float64 row
    below ``2.2e-308`` has a norm that is itself a subnormal of a few bits) get ``v`` = their direction
    ``x / |x|``, computed in float64 from ``x / max|x_i|`` (a division of two representable numbers: no
    overflow, no underflow, correctly rounded), and ``f = g``. The test is one per-row comparison; only where it
    finds such a row (a host read on the ``(..., 1)`` factors) is ``x`` copied and those rows rewritten.
    """
    dtype = x.dtype
    big = largest(dtype)
    pos = n > 0
    q = torch.where(pos, g / torch.where(pos, n, 1.0), 0.0)
    tiny_rows = q.abs() > big
    if dtype == torch.float64:
        tiny_rows = tiny_rows | (pos & (n < TINY64) & (g != 0))
    coef = q.clamp(-big, big).to(dtype)
    if x.is_meta or not bool(tiny_rows.any()):
        return x, coef
    if x.dim() == 0:
        return torch.sign(x), g.clamp(-big, big).to(dtype).reshape(g.shape)
    shape = torch.broadcast_shapes(x.shape, n.shape)
    row_shape = shape[: dim % len(shape)] + (1,) + shape[dim % len(shape) + 1 :]
    rows = torch.broadcast_to(tiny_rows, row_shape).movedim(dim, -1)[..., 0]
    v = torch.broadcast_to(x, shape).clone()
    sub = v.movedim(dim, -1)[rows].to(torch.float64)
    sub = sub / sub.abs().amax(dim=-1, keepdim=True)
    v.movedim(dim, -1)[rows] = (sub / torch.linalg.vector_norm(sub, dim=-1, keepdim=True)).to(dtype)
    return v, torch.where(tiny_rows, g.clamp(-big, big), q.clamp(-big, big)).to(dtype)


#: Elements per chunk of the eager float64 norm: each float64 temporary stays in cache, and a chunk is below
#: ATen's parallel grain size, so no thread synchronisation per chunk (it costs more than it saves under load).
_CHUNK_ELEMENTS = 1 << 15


def eager_norm64(x: Tensor, dim: int) -> Tensor:
    """``vector_norm(x, dtype=float64)`` over ``dim``, in row chunks for a contiguous CPU tensor reduced over its
    last axis. Unchunked, the CPU reduction upcasts the whole tensor into a fresh float64 buffer, which costs about
    three times as much (memory traffic and page faults) as the chunked loop. On other devices (a GPU fuses the
    upcast into the reduction) and for small tensors: one call."""
    n = _eager_norm64(x, dim)
    if x.dtype == torch.float64 and not x.is_meta:
        small = n < SMALL_NORM64  # includes 0: a row of subnormal float64 numbers has float64 squares 0
        if bool(small.any()):
            n = _small_rows_norm(x, n, small, dim)
    return n


def _small_rows_norm(x: Tensor, n: Tensor, small: Tensor, dim: int) -> Tensor:
    """``n`` with the rows ``small`` (float64 rows whose squares underflow) recomputed as
    ``m |x / m|``, ``m = max|x_i|`` (the row scaled to a maximum of 1, so its squares are normal)."""
    if x.dim() == 0:
        return x.abs().to(torch.float64).reshape(n.shape)
    rows = small.movedim(dim, -1)[..., 0]
    sub = x.movedim(dim, -1)[rows]
    m = sub.abs().amax(dim=-1, keepdim=True)
    fixed = torch.where(m > 0, m * torch.linalg.vector_norm(sub / torch.where(m > 0, m, 1.0), dim=-1, keepdim=True), 0.0)
    n = n.clone()
    n.movedim(dim, -1)[rows] = fixed
    return n


def _eager_norm64(x: Tensor, dim: int) -> Tensor:
    """:func:`eager_norm64` without the rescaled recomputation of tiny float64 rows."""
    d = x.shape[dim] if x.dim() else 1
    if (
        x.device.type != "cpu"
        or x.dim() == 0
        or dim % x.dim() != x.dim() - 1
        or not x.is_contiguous()
        or x.numel() <= 2 * _CHUNK_ELEMENTS
    ):
        return torch.linalg.vector_norm(x, dim=dim, keepdim=True, dtype=torch.float64)
    flat = x.reshape(-1, d)
    out = torch.empty(flat.shape[0], 1, dtype=torch.float64, device=x.device)
    step = max(1, _CHUNK_ELEMENTS // max(d, 1))
    for i in range(0, flat.shape[0], step):
        torch.linalg.vector_norm(flat[i : i + step], dim=-1, keepdim=True, dtype=torch.float64, out=out[i : i + step])
    return out.reshape(x.shape[:-1] + (1,))


def plain_norm64(x: Tensor, dim: int) -> Tensor:
    """The float64 norm over ``dim`` in plain differentiable ops, ``(..., 1)``: ``sqrt`` of the float64 sum of
    squares, 0 at 0 with first and second derivatives 0 there (``vector_norm``'s own second derivative at 0 is
    NaN). The form :func:`plain_autograd` programs and the reference formulas use."""
    sq = torch.sum(x.to(torch.float64).square(), dim=dim, keepdim=True)
    pos = sq > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, 1.0)), 0.0)


def norm64(x: Tensor, dim: int) -> Tensor:
    """Euclidean norm over ``dim`` accumulated in float64: ``x: (..., D) -> (..., 1)`` float64.
    Its gradient at 0 is 0 (a subgradient), not NaN."""
    if plain_autograd(x):
        return plain_norm64(x, dim)
    return _Norm64.apply(x, dim)


class _SqNorm64(torch.autograd.Function):
    """Squared Euclidean norm accumulated in float64 (the square of :func:`eager_norm64`), with the backward
    ``2 g x`` formed in the input dtype (per-row factor cast down first, capped at the dtype's largest float);
    smooth everywhere, so its second derivative ``2 g I`` holds at ``x = 0`` too."""

    @staticmethod
    def forward(x: Tensor, dim: int) -> Tensor:
        return eager_norm64(x, dim).square()

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(inputs[0])

    @staticmethod
    def backward(ctx, g: Tensor):
        (x,) = ctx.saved_tensors
        big = largest(x.dtype)
        return x * (2.0 * g).clamp(-big, big).to(x.dtype), None


def sq_norm64(x: Tensor, dim: int) -> Tensor:
    """Squared Euclidean norm over ``dim`` in float64, ``(..., 1)``."""
    if plain_autograd(x):
        return torch.sum(x.to(torch.float64).square(), dim=dim, keepdim=True)
    return _SqNorm64.apply(x, dim)


def dot64(x: Tensor, y: Tensor, dim: int) -> Tensor:
    """Inner product over ``dim`` summed in float64 (products rounded in the input dtype), ``(..., 1)``."""
    return torch.sum(x * y, dim=dim, keepdim=True, dtype=torch.float64)

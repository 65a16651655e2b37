"""Checks of hypgeo's inputs: the curvature (:func:`as_curvature`, its float64 form :class:`Float64Curvature`),
the ``(..., D)`` inputs of an op (:func:`check_vectors`, :func:`same_size`) and the dtype of its result
(:func:`result_dtype`). A bad input gets a ValueError (TypeError for a non-tensor) naming the value.

The rest of hypgeo's numerics lives by job: constants and dtype limits in :mod:`hypgeo._limits`, the safe ratios
in :mod:`hypgeo._ratios`, the float64 norms in :mod:`hypgeo._norms`, the boundary (gap, clamp) in
:mod:`hypgeo._boundary`, the choice between the fast and the reference form in :mod:`hypgeo._tracing`
(``docs/numerics.md`` describes the strategy).
"""

from __future__ import annotations

import math
import numbers
import warnings

import torch
from torch import Tensor

from hypgeo._tracing import plain_autograd

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported


class Float64Curvature:
    """A validated curvature magnitude ``c > 0`` and its square root in float64, for the per-row scalar arithmetic
    (what :func:`as_curvature` returns; the layers hold theirs in the module ``hypgeo.nn.Curvature``).

    ``c`` and ``sqrt_c`` are Python floats when the user gave a number, float64 tensors (differentiable, shaped
    as given, to broadcast against ``(..., 1)``) when the user gave a tensor.
    """

    __slots__ = ("c", "sqrt_c")

    def __init__(self, c: float | Tensor, sqrt_c: float | Tensor) -> None:
        self.c = c
        self.sqrt_c = sqrt_c

    @staticmethod
    def of(c64: float | Tensor) -> "Float64Curvature":
        """From an already validated float64 ``c`` (a float or a float64 tensor)."""
        return Float64Curvature(c64, torch.sqrt(c64) if isinstance(c64, Tensor) else math.sqrt(c64))


def _is_number(c) -> bool:
    """A real Python or numpy number (``float``, ``int``, ``np.float32``, ...), not a bool."""
    return not isinstance(c, bool) and (isinstance(c, (int, float)) or isinstance(c, numbers.Real))


def as_curvature(
    c: float | Tensor, *points: Tensor, dim: int = -1, unit_axes: tuple[int, ...] | None = None
) -> Float64Curvature:
    """Validate ``c`` (and its shape against ``points``) and return its float64 form.

    A number (Python or numpy, any float or int type) must convert to a finite float > 0, else ValueError naming
    it (an int too large for a float, ``10**400``, included). A
    tensor must be floating-point, and with ``points`` given it must broadcast against each point tensor with
    size 1 on the axes ``unit_axes`` of the points (default ``(dim,)``: one curvature per row, ``(..., 1)``), else
    ValueError naming both shapes. Its values are checked where that costs no device synchronisation: on CPU a
    value that is not finite or <= 0 raises ValueError naming it; on another device the check is queued with
    ``torch._assert_async`` (a failure surfaces as a device-side assertion error at the next synchronisation).
    Where :func:`plain_autograd` holds (compiled, exported, traced or transformed programs) and on the meta device a
    tensor's values are not checked: an invalid tensor ``c`` there gives NaN results. A Python float under
    ``torch.compile(dynamic=True)`` is symbolic and checked with ``torch._check``.
    """
    if isinstance(c, Tensor):
        if not c.is_floating_point():
            raise ValueError(f"curvature c must be a floating-point tensor, got dtype {c.dtype}")
        for p in points:
            _check_c_shape(c, p, (dim,) if unit_axes is None else unit_axes)
        if not plain_autograd(c) and not c.is_meta:
            cd = c.detach()
            ok = torch.isfinite(cd) & (cd > 0)
            if _host_reads_are_free(cd):
                if not bool(ok.all()):
                    bad = cd[~ok].flatten()[:4].tolist()
                    raise ValueError(f"curvature c must be finite and > 0 (ball of curvature -c); got values {bad}")
            else:
                torch._assert_async(ok.all(), "hypgeo: curvature c must be finite and > 0")
        c64 = c.to(torch.float64)
        return Float64Curvature(c64, torch.sqrt(c64))
    if not _is_number(c):
        raise ValueError(f"curvature c must be a positive float or a tensor, got {c!r}")
    c = _finite_float(c)
    if torch.compiler.is_compiling():
        # under dynamic=True a float argument is symbolic: math.isfinite would break the graph
        # (1/c > 0 rejects inf and NaN; a comparison with inf itself would specialise c to its value)
        torch._check(c > 0.0, lambda: "curvature c must be finite and > 0 (ball of curvature -c)")
        torch._check(1.0 / c > 0.0, lambda: "curvature c must be finite and > 0 (ball of curvature -c)")
    elif not (math.isfinite(c) and c > 0.0):
        raise ValueError(f"curvature c must be finite and > 0 (ball of curvature -c); got c={c!r}")
    return Float64Curvature(c, math.sqrt(c))


def _finite_float(c) -> float:
    """``float(c)`` of a real number; ValueError naming ``c`` where that conversion fails (an int beyond
    float64's range, ``10**400``, raises OverflowError in ``float``; a numpy ``longdouble`` beyond it converts to
    ``inf``, which the caller's finiteness check refuses)."""
    try:
        return float(c)
    except (OverflowError, ValueError, TypeError):
        r = repr(c)
        if len(r) > 40:
            r = f"{r[:12]}...{r[-6:]} ({len(r)} characters)"
        raise ValueError(
            f"curvature c must be finite and > 0 (ball of curvature -c); got c={r}, which does not convert to a "
            "finite float"
        ) from None


def _host_reads_are_free(t: Tensor) -> bool:
    """Whether reading values of ``t`` on the host costs no device synchronisation (a CPU tensor)."""
    return t.device.type == "cpu"


def _check_c_shape(c: Tensor, points: Tensor, axes: tuple[int, ...]) -> None:
    """Raise ValueError unless the tensor ``c`` broadcasts against ``points`` with size 1 on ``axes`` (of
    ``points``): e.g. ``(..., 1)`` against ``(..., D)`` points for ``axes = (-1,)``."""
    nd = points.dim()
    unit = {nd - ax % nd for ax in axes}  # the axes, counted from the right (1 = last)
    ok = True
    for k in range(1, min(c.dim(), nd) + 1):
        a, b = c.shape[-k], points.shape[-k]
        if a != 1 and (k in unit or (a != b and b != 1)):
            ok = False
    if not ok:
        want = "(..., " + ", ".join("1" for _ in axes) + ")"
        raise ValueError(
            f"curvature c of shape {tuple(c.shape)} does not broadcast as {want} against points of shape "
            f"{tuple(points.shape)} (size 1 on axis {', '.join(str(a) for a in axes)}): give one curvature per "
            "row, e.g. c.unsqueeze(-1)"
        )


def check_vectors(dim: int, **tensors: Tensor) -> None:
    """Check the ``(..., D)`` inputs of an op: each a floating-point tensor with an axis ``dim``, all of the same
    size ``D`` along it (they broadcast otherwise). TypeError for a non-tensor, ValueError (naming the input and
    the value) for an integer or bool tensor, an out-of-range ``dim`` or differing sizes."""
    if isinstance(dim, bool) or not isinstance(dim, int):
        raise ValueError(f"dim must be an int, got {dim!r}")
    first = None
    for name, t in tensors.items():
        if not isinstance(t, Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if not t.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got dtype {t.dtype}; convert it, e.g. {name}.float()")
        if not -t.dim() <= dim < max(t.dim(), 1) or t.dim() == 0:
            raise ValueError(f"dim={dim} is out of range for {name} of shape {tuple(t.shape)}")
        if first is None:
            first = t.shape[dim]
        elif not same_size(t.shape[dim], first):
            shapes = ", ".join(f"{n}: {tuple(u.shape)}" for n, u in tensors.items())
            raise ValueError(f"vector dimension (dim={dim}) differs between inputs: {shapes}")


def same_size(a, b) -> bool:
    """``a == b`` for two sizes; under ``torch.jit.trace`` sizes are tensors, and the comparison (which only
    guards against bad input) is made without the tracer's warning about a Python bool."""
    if torch.jit.is_tracing():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            return bool(a == b)
    return a == b


def result_dtype(*tensors: Tensor) -> torch.dtype:
    """The dtype of an op's result: torch's type promotion of its tensor inputs (``torch.result_type``)."""
    dtype = tensors[0].dtype
    for t in tensors[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    return dtype

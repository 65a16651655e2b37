"""Numerical building blocks of hypgeo: the only home of eps constants and dtype limits.

Strategy (see ``docs/numerics.md``):

* Big tensors ``(..., D)`` are touched only in their own dtype. Per-row scalars ``(..., 1)`` -- squared norms,
  inner products, the *gap* ``1 - c|x|^2`` and every transcendental function -- are computed in float64, with
  reductions accumulated in float64 straight from the input (``torch.linalg.vector_norm(..., dtype=float64)``;
  a product of two float32 numbers is exact in float64). The gap of a float32 point is then exact up to float64
  rounding, which is where the accuracy near the boundary comes from.
* The default boundary of the ball of curvature ``-c`` is ``sqrt(c)|x| <= 1 - eps(dtype)``: two float steps
  below the sphere, the largest radius a point can keep after componentwise rounding. It allows a hyperbolic
  distance from the origin of ``ln(2/eps - 1)/sqrt(c)``: 16.6 in float32, 36.7 in float64.
  In float64 the stored point's own rounding moves its gap by a few ulps, so a point put on the boundary
  measures 35.8-37 from the origin (36.3 at c = 1); float32 points are resolved exactly.
* Inputs on or outside the sphere never produce NaN or Inf: the gap is floored at ``eps(dtype)/2`` (a point just
  beyond the last float below the sphere), so such points behave like points at distance ``ln(8/eps)/sqrt(c)``.
* Ratios such as ``tanh(t)/t`` and ``asinh(t)/t`` are evaluated with ``|t|`` floored at :data:`TINY`; both are
  flat at 0 to float64 precision, so the floor changes no value and gives the right (zero) derivative there.
* Speed: in eager mode the hot ops run as the autograd Functions of :mod:`hypgeo._rowwise` (float64 norms in
  cache-sized chunks on CPU, results formed in one buffer, a backward that writes each input's gradient into one
  buffer). Wherever a program is traced or transformed (:func:`plain_autograd`: ``torch.compile``,
  ``torch.export``, ``torch.jit.trace``, the ``torch.func`` transforms, inputs with forward-mode tangents; decided
  from the calling thread's own state) the same per-row
  formulas run as plain differentiable torch ops without reading tensor values on the host.
"""

from __future__ import annotations

import math
import numbers
import warnings

import torch
import torch.autograd.forward_ad as _forward_ad
from torch import Tensor

__all__ = [
    "TINY",
    "plain_autograd",
    "Float64Curvature",
    "as_curvature",
    "boundary_margin",
    "gap_floor",
    "min_gap",
    "max_norm",
    "max_radius",
    "radius_to_norm",
    "norm64",
    "eager_norm64",
    "plain_norm64",
    "norm_grad_coef",
    "sq_norm64",
    "dot64",
    "gap",
    "boundary_scale",
    "capped_ratio",
    "asinh_ratio",
    "tanh_ratio",
    "check_vectors",
    "same_size",
    "result_dtype",
    "clamp_inside_",
]

#: Floor for the absolute argument of the float64 ratios ``asinh(t)/t`` and ``tanh(t)/t``. Both equal 1 to
#: float64 precision for ``|t| < 1e-8``, so any floor far below that is exact; 1e-150 keeps its square normal.
TINY = 1e-150



def boundary_margin(dtype: torch.dtype) -> float:
    """Default distance of the boundary from the unit sphere, in the rescaled norm ``sqrt(c)|x|``.

    ``eps(dtype)`` (the float spacing above 1) is two float steps below 1: 2**-23 in float32, 2**-52 in float64.
    """
    return float(torch.finfo(dtype).eps)


def min_gap(dtype: torch.dtype) -> float:
    """The gap ``1 - c|x|^2`` of a point on the default boundary: ``1 - (1 - eps)^2``."""
    eps = boundary_margin(dtype)
    return eps * (2.0 - eps)


def gap_floor(dtype: torch.dtype) -> float:
    """Floor applied to the gap ``1 - c|x|^2`` of inputs, so points on or outside the sphere stay finite:
    ``eps(dtype) / 2`` (see the module docstring)."""
    return 0.5 * boundary_margin(dtype)


def max_norm(c: float | Tensor, dtype: torch.dtype) -> float | Tensor:
    """Default maximum Euclidean norm of a point of the ball of curvature ``-c`` in ``dtype``:
    ``(1 - eps(dtype)) / sqrt(c)``. ``c``: a positive float or a tensor (returned as a tensor)."""
    m = 1.0 - boundary_margin(dtype)
    if isinstance(c, Tensor):
        return m / torch.sqrt(c)
    return m / math.sqrt(c)


def max_radius(c: float | Tensor, dtype: torch.dtype) -> float | Tensor:
    """Hyperbolic distance from the origin of a point on the default boundary:
    ``(2/sqrt c) artanh(1 - eps) = ln((2 - eps)/eps) / sqrt(c)``; 16.64 (float32), 36.74 (float64) at c = 1."""
    eps = boundary_margin(dtype)
    r = math.log((2.0 - eps) / eps)
    if isinstance(c, Tensor):
        return r / torch.sqrt(c)
    return r / math.sqrt(c)


def radius_to_norm(radius: float | Tensor, c: float | Tensor) -> float | Tensor:
    """Euclidean norm of a point at hyperbolic distance ``radius`` from the origin: ``tanh(sqrt(c) r / 2)/sqrt(c)``."""
    if isinstance(radius, Tensor) or isinstance(c, Tensor):
        c_t = torch.as_tensor(c, dtype=torch.float64)
        sc = torch.sqrt(c_t)
        return torch.tanh(sc * torch.as_tensor(radius, dtype=torch.float64) / 2) / sc
    sc = math.sqrt(c)
    return math.tanh(sc * radius / 2) / sc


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


def plain_autograd(*tensors) -> bool:
    """Whether the ops must run as plain differentiable torch ops, without hand-written autograd Functions and
    without reading tensor values on the host (no data-dependent branches).

    True under ``torch.compile`` and ``torch.export`` (Dynamo or non-strict tracing), ``torch.jit.trace``, any
    ``torch.func`` transform (``vmap``, ``grad``, ``jacrev``, ``jacfwd``, ``jvp``, ...; their custom-Function
    rules are not needed then) and for ``tensors`` that carry a forward-mode tangent (made with
    ``torch.autograd.forward_ad.make_dual`` inside a ``dual_level``). Plain eager code gets False and the fast path.

    The answer depends only on the calling thread's own state and on ``tensors`` (the inputs of the call site):
    another thread inside a ``dual_level`` or a ``torch.compile`` session does not move this thread's ops to the
    reference form (torch keeps the forward-AD level and the compile flag process-wide; see
    :func:`_traced_on_this_thread` and :func:`_any_dual`).
    """
    return (
        torch.compiler.is_dynamo_compiling()  # Dynamo folds it to True in traced code; False in eager code
        or (torch.compiler.is_compiling() and _traced_on_this_thread())
        or torch.jit.is_tracing()
        or torch._C._functorch.peek_interpreter_stack() is not None  # thread-local (functorch's TLS)
        or (_forward_ad._current_level >= 0 and _any_dual(tensors))
    )


def _traced_on_this_thread() -> bool:
    """Whether this thread is tracing (a non-strict ``torch.export``, AOTAutograd under ``torch.compile``): torch's
    ``is_compiling`` flag is one process-wide global, held True by whichever thread compiles, so it is confirmed by
    state torch keeps per thread: a tracing context or a fake / proxy tensor mode."""
    from torch._guards import TracingContext

    return (
        TracingContext.try_get() is not None
        or torch._C._get_dispatch_mode(torch._C._TorchDispatchModeKey.FAKE) is not None
        or torch._C._get_dispatch_mode(torch._C._TorchDispatchModeKey.PROXY) is not None
    )


def _any_dual(tensors) -> bool:
    """Whether one of ``tensors`` (others ignored) carries a forward-mode tangent at the current level. The level
    is process-wide in torch, the tangent belongs to the tensor: a thread whose tensors have none keeps the fast
    form while another thread is inside ``dual_level()``."""
    for t in tensors:
        if isinstance(t, Tensor) and _forward_ad.unpack_dual(t).tangent is not None:
            return True
    return False


def _is_number(c) -> bool:
    """A real Python or numpy number (``float``, ``int``, ``np.float32``, ...), not a bool."""
    return not isinstance(c, bool) and (isinstance(c, (int, float)) or isinstance(c, numbers.Real))


def as_curvature(
    c: float | Tensor, *points: Tensor, dim: int = -1, unit_axes: tuple[int, ...] | None = None
) -> Float64Curvature:
    """Validate ``c`` (and its shape against ``points``) and return its float64 form.

    A number (Python or numpy, any float or int type) must be finite and > 0, else ValueError naming it. A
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
    c = float(c)
    if torch.compiler.is_compiling():
        # under dynamic=True a float argument is symbolic: math.isfinite would break the graph
        # (1/c > 0 rejects inf and NaN; a comparison with inf itself would specialise c to its value)
        torch._check(c > 0.0, lambda: "curvature c must be finite and > 0 (ball of curvature -c)")
        torch._check(1.0 / c > 0.0, lambda: "curvature c must be finite and > 0 (ball of curvature -c)")
    elif not (math.isfinite(c) and c > 0.0):
        raise ValueError(f"curvature c must be finite and > 0 (ball of curvature -c); got c={c!r}")
    return Float64Curvature(c, math.sqrt(c))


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


class _Norm64(torch.autograd.Function):
    """Euclidean norm accumulated in float64, with a backward that stays in the input dtype.

    Autograd's own backward of ``vector_norm(..., dtype=float64)`` upcasts the whole ``(..., D)`` tensor; this
    one forms ``x * (g / |x|)`` with the per-row factor cast down first (0 where ``|x| = 0``: a subgradient;
    capped at the dtype's largest float, which only matters for norms below its smallest normal number). The
    backward is written in differentiable ops, so second derivatives work (``create_graph=True``).
    """

    @staticmethod
    def forward(x: Tensor, dim: int) -> Tensor:
        return eager_norm64(x, dim)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        x, _ = inputs
        ctx.save_for_backward(x, output)

    @staticmethod
    def backward(ctx, g: Tensor):
        x, n = ctx.saved_tensors
        return x * norm_grad_coef(g, n, x.dtype), None


def norm_grad_coef(g: Tensor, n: Tensor, dtype: torch.dtype) -> Tensor:
    """Per-row factor ``g / |x|`` of the norm's gradient ``g x / |x|``, cast to ``dtype``: 0 where ``|x| = 0``
    (where it multiplies ``x = 0``: the subgradient 0, whose own derivative is then 0 too, not NaN), capped at the
    dtype's largest float for norms below its smallest normal number."""
    big = torch.finfo(dtype).max
    pos = n > 0
    coef = torch.where(pos, g / torch.where(pos, n, 1.0), 0.0)
    return coef.clamp(-big, big).to(dtype)


#: Elements per chunk of the eager float64 norm: each float64 temporary stays in cache, and a chunk is below
#: ATen's parallel grain size, so no thread synchronisation per chunk (it costs more than it saves under load).
_CHUNK_ELEMENTS = 1 << 15


def eager_norm64(x: Tensor, dim: int) -> Tensor:
    """``vector_norm(x, dtype=float64)`` over ``dim``, in row chunks for a contiguous CPU tensor reduced over its
    last axis. Unchunked, the CPU reduction upcasts the whole tensor into a fresh float64 buffer, which costs about
    three times as much (memory traffic and page faults) as the chunked loop. On other devices (a GPU fuses the
    upcast into the reduction) and for small tensors: one call."""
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
        big = torch.finfo(x.dtype).max
        return x * (2.0 * g).clamp(-big, big).to(x.dtype), None


def sq_norm64(x: Tensor, dim: int) -> Tensor:
    """Squared Euclidean norm over ``dim`` in float64, ``(..., 1)``."""
    if plain_autograd(x):
        return torch.sum(x.to(torch.float64).square(), dim=dim, keepdim=True)
    return _SqNorm64.apply(x, dim)


def dot64(x: Tensor, y: Tensor, dim: int) -> Tensor:
    """Inner product over ``dim`` summed in float64 (products rounded in the input dtype), ``(..., 1)``."""
    return torch.sum(x * y, dim=dim, keepdim=True, dtype=torch.float64)


def gap(sq_norm: Tensor, cv: Float64Curvature, dtype: torch.dtype) -> Tensor:
    """The gap ``1 - c|x|^2`` (float64) from a float64 squared norm, floored at :func:`gap_floor` so that points
    on or outside the sphere give finite results. ``2 / gap`` is the conformal factor ``lambda_x``."""
    return torch.clamp_min(1.0 - cv.c * sq_norm, gap_floor(dtype))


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


def boundary_scale(g: Tensor, dtype: torch.dtype) -> Tensor:
    """Factor ``<= 1`` that moves a point of gap ``g = 1 - c|y|^2`` (float64) back onto the default boundary
    when it lies beyond it: ``sqrt((1 - min_gap) / max(1 - g, 1 - min_gap))``; exactly 1 inside."""
    inner = 1.0 - min_gap(dtype)
    return capped_ratio(inner, 1.0 - g)


def result_dtype(*tensors: Tensor) -> torch.dtype:
    """The dtype of an op's result: torch's type promotion of its tensor inputs (``torch.result_type``)."""
    dtype = tensors[0].dtype
    for t in tensors[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    return dtype


#: Extra factor of the single pass of :func:`clamp_inside_` (traced and transformed programs), so that one pass
#: suffices: rounding the factor and then each coordinate of ``y f`` to the dtype can lengthen a row by at most
#: ``(1 + eps/2)^2 < 1/(1 - 1.5 eps)``, and the float64 norm that found the row beyond ``m`` is itself off by a few
#: float64 ulps; ``1 - 2 eps - 16 eps_64`` covers both. (``m / n`` alone rounds to 1 for a row a fraction of an ulp
#: beyond ``m`` and left it there.)
_ONE_PASS_SHRINK = {
    dt: 1.0 - 2.0 * float(torch.finfo(dt).eps) - 16.0 * float(torch.finfo(torch.float64).eps)
    for dt in (torch.float16, torch.bfloat16, torch.float32, torch.float64)
}

#: Passes of :func:`clamp_inside_` before it gives up (pass ``i > 0`` shrinks the offending rows by at least
#: ``1 - 2^(i-2) eps``; one to three passes suffice, see its docstring).
_INSIDE_PASSES = 10


def clamp_inside_(y: Tensor, sqrt_c: float | Tensor, m: float | Tensor, dim: int = -1) -> Tensor:
    r"""The last step of every op that returns a point: rows of ``y`` whose *rounded* coordinates have
    ``sqrt(c)|y| > m`` (measured in float64, exactly as :func:`hypgeo.poincare.project` measures) are scaled
    radially back to at most ``m``; every other row is left bit for bit. In place (the result is ``y``), except
    when ``y`` requires grad: then a new tensor with the corrected values, whose gradient is that of multiplying
    each corrected row by its (constant) factor.

    Why it is needed: the per-row factors of the ops are computed so that the exact result lies inside the
    boundary, but forming ``a x + b y`` in the input dtype rounds each coordinate, and where the two terms nearly
    cancel the rounded point can land a few float steps beyond ``m``. A row beyond ``m`` is multiplied by
    ``m / |y|``, then re-measured and, while still beyond ``m`` (the factor may round to 1, and the float64 norm
    itself rounds by a few ulps in float64), by ``min(m / |y|, 1 - eps/2)``, ``min(m / |y|, 1 - eps)``, ...: one
    to three passes in practice, so a corrected point loses at most a few float steps of range (near the float32
    boundary one float step of a coordinate is already 0.3 units of hyperbolic radius). Only the offending rows
    are gathered and re-measured, so the common case costs one float64 norm pass. ``y`` must be a fresh buffer
    owned by the caller. Where :func:`plain_autograd` holds (and on the meta device) a single pass is written out of
    place, without the data-dependent test.
    """
    eps = boundary_margin(y.dtype)
    if plain_autograd(y, sqrt_c, m) or y.is_meta:  # one pass, no data-dependent test
        with torch.no_grad():
            n = sqrt_c * torch.linalg.vector_norm(y.detach(), dim=dim, keepdim=True, dtype=torch.float64)
            f = torch.where(n > m, (m / torch.clamp_min(n, TINY)) * _ONE_PASS_SHRINK[y.dtype], 1.0).to(y.dtype)
        return y * f if not y.is_meta else y.mul_(f)
    with torch.no_grad():
        n = sqrt_c * eager_norm64(y.detach(), dim)
        bad = n > m
        if not bool(bad.any()):
            return y
        # only the offending rows from here on (a gather, a few passes over them, a scatter)
        rows = bad.expand(n.shape).movedim(dim, -1)[..., 0] if n.dim() else bad
        yl = y.detach().movedim(dim, -1)
        sub = yl[rows]
        sc = torch.broadcast_to(torch.as_tensor(sqrt_c, dtype=torch.float64, device=y.device), n.shape)
        sc = sc.movedim(dim, -1)[..., 0][rows].unsqueeze(-1)
        mm = torch.broadcast_to(torch.as_tensor(m, dtype=torch.float64, device=y.device), n.shape)
        mm = mm.movedim(dim, -1)[..., 0][rows].unsqueeze(-1)
        for i in range(_INSIDE_PASSES):
            nn_ = sc * torch.linalg.vector_norm(sub, dim=-1, keepdim=True, dtype=torch.float64)
            still = nn_ > mm
            if not bool(still.any()):
                break
            ratio = mm / torch.clamp_min(nn_, TINY)
            if i > 0:  # m/n rounded to 1 in the dtype: force a step, 1 - eps/2, 1 - eps, ... (representable)
                ratio = torch.clamp_max(ratio, 1.0 - eps * 2.0 ** (i - 2))
            sub = sub * torch.where(still, ratio, 1.0).to(y.dtype)
        else:
            raise RuntimeError(f"clamp_inside_: a point of norm {nn_.max().item()!r} could not be moved inside m={m!r}")
    if y.requires_grad:
        # values: exactly the corrected rows; gradient: that of multiplying each row by its (constant) factor
        with torch.no_grad():
            f = torch.ones(n.shape, dtype=y.dtype, device=y.device)
            scale = torch.linalg.vector_norm(sub, dim=-1, keepdim=True, dtype=torch.float64) / torch.clamp_min(
                torch.linalg.vector_norm(yl[rows], dim=-1, keepdim=True, dtype=torch.float64), TINY
            )
            f.movedim(dim, -1)[rows] = scale.to(y.dtype)
            vals = y.detach().clone()
            vals.movedim(dim, -1)[rows] = sub
        z = y * f
        return vals + (z - z.detach())  # z - z.detach() is exactly 0: the values stay vals
    y.movedim(dim, -1)[rows] = sub
    return y


def asinh_ratio(t: Tensor) -> Tensor:
    """``asinh(t)/t`` (even, 1 at 0) in the dtype of ``t``, exact and NaN-free at ``t = 0``."""
    a = torch.clamp_min(t.abs(), TINY)
    return torch.asinh(a) / a


def tanh_ratio(t: Tensor) -> Tensor:
    """``tanh(t)/t`` (even, 1 at 0) in the dtype of ``t``, exact and NaN-free at ``t = 0`` and at large ``|t|``."""
    a = torch.clamp_min(t.abs(), TINY)
    return torch.tanh(a) / a

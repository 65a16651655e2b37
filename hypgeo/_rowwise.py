r"""The row-wise autograd engine of :mod:`hypgeo.poincare`: big tensors combined by per-row float64 factors.

Most ops of the ball have the shape

.. math:: \mathrm{out} = \sum_t a_t\, L_{r_t}, \qquad a = f(|L_0|, \dots, |L_{J-1}|, \text{params}),
          \qquad L_j = \sum_k C_{jk} X_k,

where the ``X_k: (..., D)`` are the inputs, the ``L_j`` fixed signed sums of them (``x``, ``y``, ``x + y``, ...),
``f`` float64 arithmetic on ``(..., 1)`` per-row scalars (the op's formula) and ``r_t`` the vectors the factors
multiply; or a per-row result ``f(...)`` itself (distances). A :class:`RowOp` names these coefficients per op.
The exponential map has one extra step, ``s = x + phi v`` with a per-row ``phi`` (:class:`ShiftedRowOp`).

Each op is available in two forms with the same maths:

* the fast eager form (:func:`rowwise`, :func:`shifted_rowwise`): hand-written autograd Functions that take
  float64 norms in cache-sized chunks, form the result in one buffer and, in the backward, differentiate only the
  small per-row graph of ``f`` with autograd, then write each input's gradient into one buffer. Fresh
  ``(..., D)`` buffers (page faults) and passes over them are what cost time on CPU. The backward is first-order
  fast; when a differentiable backward is asked for (``create_graph=True``: double backward, Hessian-vector
  products, gradient penalties) it is the vector-Jacobian product of the reference form, built with autograd
  from the saved inputs, so higher derivatives are those of the formula;
* the reference form (:func:`rowwise_reference`, :func:`shifted_rowwise_reference`): the same formula in plain
  differentiable torch ops. It is what runs wherever :func:`hypgeo._numerics.plain_autograd` holds
  (``torch.compile``, ``torch.export``, ``torch.jit.trace``, ``torch.func`` transforms, forward-mode AD), and the
  oracle the tests compare the fast form with.

With more than one intra-op thread, the fast form of an op on many rows runs block by block over the rows
(:func:`_row_blocks`), so that its per-row float64 ops are not ATen parallel regions; the results are those of the
one-piece evaluation bit for bit.

An op's ``finish(out, bigs, norms, params, dim)`` hook (identities set exactly, the result clamped inside the
ball) runs on the fresh result in both forms (with ``norms=None`` in the reference form, where it must work out of
place and without reading values); autograd differentiates the formula, not the hook.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import torch
from torch import Tensor

from hypgeo._numerics import eager_norm64, norm_grad_coef, plain_autograd, plain_norm64, result_dtype

__all__ = [
    "RowOp",
    "ShiftedRowOp",
    "reference_vjp",
    "rowwise",
    "rowwise_reference",
    "shifted_rowwise",
    "shifted_rowwise_reference",
]


@dataclasses.dataclass(frozen=True, eq=False)
class RowOp:
    """The coefficient table of a row-wise op ``out = sum_t a_t L[result[t]]``, ``a = rowfn([|L_j|], *params)``.

    Attributes:
        rowfn: ``rowfn(norms, *params) -> list of float64 (..., 1) tensors``; ``norms`` in the order of
            ``vectors``.
        inputs: names of the ``(..., D)`` inputs, in call order.
        vectors: ``name -> {input name: coefficient in {-1, 1}}``: the vectors ``L_j`` whose float64 norms feed
            ``rowfn``, in that order (e.g. ``{"x": {"x": 1}, "s": {"x": 1, "y": 1}}`` for ``s = x + y``).
        result: names of the vectors the factors multiply, one per factor; ``None``: ``rowfn`` returns the per-row
            result itself (one ``(..., 1)`` tensor).
    """

    rowfn: Callable
    inputs: tuple[str, ...]
    vectors: dict[str, dict[str, int]]
    result: tuple[str, ...] | None
    #: ``combos[j][k]``: coefficient of input ``k`` in vector ``j`` (derived from ``vectors``).
    combos: tuple[tuple[int, ...], ...] = dataclasses.field(init=False)
    #: ``terms[t]``: index of the vector factor ``t`` multiplies (derived from ``result``).
    terms: tuple[int, ...] | None = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        names = list(self.vectors)
        for name, coefs in self.vectors.items():
            if not coefs or set(coefs) - set(self.inputs) or set(coefs.values()) - {-1, 1}:
                raise ValueError(f"RowOp: vector {name!r} = {coefs} must combine inputs {self.inputs} with +-1")
        combos = tuple(tuple(self.vectors[n].get(i, 0) for i in self.inputs) for n in names)
        terms = None if self.result is None else tuple(names.index(r) for r in self.result)
        object.__setattr__(self, "combos", combos)
        object.__setattr__(self, "terms", terms)


@dataclasses.dataclass(frozen=True, eq=False)
class ShiftedRowOp:
    """``out = a_0 s + a_1 x`` with ``s = x + phi v``: the shape of the exponential map ``x (+) (phi v)``.

    Attributes:
        shift: ``shift([|x|, |v|], *params) -> phi`` (float64 ``(..., 1)``).
        factors: ``factors([|x|, |v|, |s|], *params) -> [a_0, a_1]`` (float64 ``(..., 1)``).
    """

    shift: Callable
    factors: Callable


# ------------------------------------------------------------------------------------------- shared helpers
def _combine(bigs: tuple[Tensor, ...], coefs: tuple[int, ...]) -> Tensor:
    """``sum_k coefs[k] * bigs[k]`` for coefficients in {-1, 0, 1}, formed with as few passes as possible."""
    terms = [(k, a) for k, a in enumerate(coefs) if a != 0]
    (k0, a0), rest = terms[0], terms[1:]
    if not rest:
        return bigs[k0] if a0 == 1 else -bigs[k0]
    if len(rest) == 1 and a0 == 1:
        k1, a1 = rest[0]
        return torch.add(bigs[k0], bigs[k1], alpha=a1)
    if len(rest) == 1 and rest[0][1] == 1:
        return torch.sub(bigs[rest[0][0]], bigs[k0])
    out = a0 * bigs[k0]
    for k, a in rest:
        out = out + a * bigs[k]
    return out


def _rowdot(g: Tensor, v: Tensor, dim: int) -> Tensor:
    """Per-row inner product ``<g, v>`` over ``dim`` as float64 ``(..., 1)`` (it only feeds gradients).

    Accumulated in the input dtype, or in float32 for 16-bit inputs (:func:`_rowdot_dtype`: a float16 sum overflows
    65504 at once, e.g. 4096 terms of 3 x 7.8); rows whose products or sum leave that dtype's range (a float32
    ``4e6 x 1e32``) are summed again from float64 products (:func:`_rowdot64`), so a finite inner product is never
    Inf. A batched matmul reads both tensors once and allocates no ``(..., D)`` temporary."""
    acc = _rowdot_dtype(torch.promote_types(g.dtype, v.dtype))
    if g.shape == v.shape and g.dim() >= 1 and dim % g.dim() == g.dim() - 1:
        out = torch.matmul(g.to(acc).unsqueeze(-2), v.to(acc).unsqueeze(-1)).squeeze(-1)
    else:
        out = torch.sum(g.to(acc) * v.to(acc), dim=dim, keepdim=True)
    if acc == torch.float64:
        return out
    if out.device.type != "cpu":  # no host read off CPU: merge with the float64 sum
        return torch.where(torch.isfinite(out), out.to(torch.float64), _rowdot64(g, v, dim))
    if bool(torch.isfinite(out).all()):
        return out.to(torch.float64)
    return _rowdot64(g, v, dim)


def _rowdot64(g: Tensor, v: Tensor, dim: int) -> Tensor:
    """``<g, v>`` per row from float64 products (exact for float32 and 16-bit inputs), float64 ``(..., 1)``."""
    return torch.sum(g.to(torch.float64) * v.to(torch.float64), dim=dim, keepdim=True)


def _rowdot_dtype(dtype: torch.dtype) -> torch.dtype:
    """Accumulation dtype of the backward's per-row reductions: at least float32."""
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def _widened(dtype: torch.dtype) -> torch.dtype | None:
    """The dtype in which the first-order backward of 16-bit inputs forms its big tensors (float32), None for the
    others. An input's gradient ``g a + sum_j w_j L_j`` sums terms that cancel to a small result (mobius_add of
    float16 points at radius 1-8 lost every digit, gradients 0.0006 for 0.9996) or overflow 65504 on the way
    (NaN); in float32 both are gone, and the result is rounded to 16 bits once."""
    wide = _rowdot_dtype(dtype)
    return None if wide == dtype else wide


def _cast_grads(grads, inputs) -> list:
    """The big-tensor gradients of :func:`_widened` backward passes, cast to the dtypes of their inputs."""
    return [None if q is None else q.to(t.dtype) for q, t in zip(grads, inputs)]


def _accumulate(out: Tensor | None, v: Tensor, f: Tensor) -> Tensor:
    """``out + v * f`` in place when shapes allow (``out`` is a fresh buffer owned by the caller)."""
    if out is None:
        return v * f
    if torch.broadcast_shapes(out.shape, v.shape, f.shape) == out.shape:
        return out.addcmul_(v, f)
    return out + v * f


def _sum_terms(
    terms: list[tuple[Tensor, Tensor | None]], shape: torch.Size, dtype, device, out: Tensor | None = None
) -> Tensor:
    """``sum v * f`` over ``terms`` (``f`` None: ``v`` itself), reduced to ``shape`` by summing broadcast dimensions.

    An input that was broadcast inside an op gets terms of two kinds: big ones in the op's broadcast shape, and ones
    already reduced to the input's own rows (the gradient through its own norm, which autograd summed over the
    broadcast copies). Each term is summed to ``shape`` once, so a reduced term is never counted once per copy;
    terms of one shape share one buffer (the first fresh product or the first ``f is None`` term, which the caller
    hands over). ``out``: a buffer of ``shape`` to write the sum into when every term has that shape (a row block
    of the whole gradient, :func:`_row_blocks`); the first ``f is None`` term may be ``out`` itself.
    """
    if out is not None:
        if not terms:
            return out.zero_()
        for i, (v, f) in enumerate(terms):
            if f is None:
                if v is not out:
                    out.copy_(v)
            elif i == 0:
                torch.mul(v, f, out=out)
            else:
                out.addcmul_(v, f)
        return out
    groups: dict[torch.Size, Tensor] = {}
    for v, f in terms:
        key = v.shape if f is None else torch.broadcast_shapes(v.shape, f.shape)
        if key not in groups:
            groups[key] = v if f is None else v * f
        elif f is None:
            groups[key] = groups[key].add_(v)
        else:
            groups[key] = _accumulate(groups[key], v, f)
    total = None
    for buf in groups.values():
        buf = buf.sum_to_size(shape)
        total = buf if total is None else total + buf
    return torch.zeros(shape, dtype=dtype, device=device) if total is None else total


def _lincomb(vs: list[Tensor], fs: list[Tensor], out: Tensor | None = None) -> Tensor:
    """``sum_t fs[t] * vs[t]`` with per-row factors already in the dtype of ``vs``, in one fresh buffer (or in
    ``out``, of the result's shape)."""
    if out is not None:
        torch.mul(vs[0], fs[0], out=out)
        for v, f in zip(vs[1:], fs[1:]):
            out.addcmul_(v, f)
        return out
    acc = None
    for v, f in zip(vs, fs):
        acc = _accumulate(acc, v, f)
    return acc


#: Rows per block of the per-row float64 sections (see :func:`_row_blocks`): ATen runs an elementwise op as a
#: parallel region once it has more than 32,768 elements (``at::internal::GRAIN_SIZE``), so per-row ops on a block
#: run on the calling thread.
_ROW_BLOCK = 1 << 15


def _row_blocks(bigs: tuple[Tensor, ...], params: tuple, dim: int) -> list[slice] | None:
    """Row slices for evaluating an op block by block, or None to evaluate it in one piece.

    With more than one intra-op thread, every op on a ``(N, 1)`` float64 tensor of more than 32,768 rows is an ATen
    parallel region, and a fast op has 50-200 of them (the per-row formula, its recorded backward, the final
    checks). Each region waits for all threads; on a loaded machine a descheduled thread makes each wait
    milliseconds or more (``benchmarks/row_blocks.py`` times blocks against one piece). Blocks of
    :data:`_ROW_BLOCK` rows run each per-row op on the calling thread, without touching the process's thread
    count, while the ``(rows, D)`` work of a block stays parallel.

    Blocks are used for CPU tensors of one shape (no broadcasting between inputs), contiguous, reduced over their
    last axis, with more than one block of rows, tensor params of one element, and more than one intra-op
    thread (with one there is no parallel region to avoid). Slices index the rows of ``t.view(-1, D)``.
    """
    x = bigs[0]
    if _intra_op_threads() < 2 or x.device.type != "cpu" or x.dim() < 2 or dim % x.dim() != x.dim() - 1:
        return None
    if _rowdot_dtype(x.dtype) != x.dtype:  # 16-bit: the backward widens its big sums (:func:`_widened`), one piece
        return None
    if any(b.shape != x.shape or not b.is_contiguous() for b in bigs):
        return None
    if any(isinstance(p, Tensor) and (p.numel() != 1 or p.dim() > x.dim()) for p in params):
        return None
    rows = x.numel() // max(x.shape[-1], 1)
    if rows <= _ROW_BLOCK or x.shape[-1] == 0:
        return None
    return [slice(i, min(i + _ROW_BLOCK, rows)) for i in range(0, rows, _ROW_BLOCK)]


def _intra_op_threads() -> int:
    """torch's intra-op thread count (read, never set)."""
    return torch.get_num_threads()


def _finish_block(finish, out: Tensor, bigs: tuple, norms: list, params: tuple, dim: int) -> None:
    """Run an op's ``finish`` hook on a row block ``out`` of the result, keeping its values in ``out``."""
    res = finish(out, bigs, norms, params, dim)
    if res is not out:
        out.copy_(res)


def _record(fn, ns: list[Tensor], params: tuple) -> tuple[list[Tensor], list, object]:
    """Evaluate the per-row ``fn(ns, *params)`` recording its graph: returns the leaves (``ns`` and tensor
    params, now requiring grad), the params as passed to ``fn``, and ``fn``'s result."""
    with torch.enable_grad():
        for n in ns:
            n.requires_grad_(True)
        params_ = tuple(p.detach().requires_grad_(True) if isinstance(p, Tensor) else p for p in params)
        return [p for p in params_ if isinstance(p, Tensor)], params_, fn(ns, *params_)


def _param_grads(is_tensor: list[bool], grads: list) -> list:
    """Gradients for ``params`` in order: the next of ``grads`` for a tensor param, None for a float."""
    it = iter(grads)
    return [next(it) if t else None for t in is_tensor]


def reference_vjp(fn: Callable, args: tuple, needs: tuple[bool, ...], g: Tensor) -> list:
    """The vector-Jacobian product ``g^T d fn(*args)`` for the arguments with ``needs[i]``, built with autograd so
    that it is itself differentiable (the backward under ``create_graph=True``). Every tensor argument enters
    through its own view, so an input passed twice (``mobius_add(x, x)``) gets each slot's part once."""
    with torch.enable_grad():
        alias = [a.view_as(a) if isinstance(a, Tensor) else a for a in args]
        out = fn(*alias)
    wrt = [a for a, need in zip(alias, needs) if need]
    grads = iter(torch.autograd.grad(out, wrt, g, create_graph=True, allow_unused=True))
    return [next(grads) if need else None for need in needs]


# ----------------------------------------------------------------------------------------- RowOp: two forms
def rowwise_reference(op: RowOp, bigs: tuple[Tensor, ...], params: tuple = (), dim: int = -1, finish=None) -> Tensor:
    """The reference form of a row-wise op: ``op``'s formula in plain differentiable torch ops (float64 norms
    and factors, ``(..., D)`` tensors in the promoted dtype of ``bigs``), then ``finish`` with ``norms=None``."""
    dtype = result_dtype(*bigs)
    bigs = tuple(b.to(dtype) for b in bigs)
    ls = [_combine(bigs, co) for co in op.combos]
    vals = op.rowfn([plain_norm64(v, dim) for v in ls], *params)
    if op.terms is None:
        return vals[0]
    out = sum(ls[t] * v.to(dtype) for t, v in zip(op.terms, vals))
    return out if finish is None else finish(out, bigs, None, params, dim)


def rowwise(op: RowOp, bigs: tuple[Tensor, ...], params: tuple = (), dim: int = -1, finish=None) -> Tensor:
    """Evaluate the row-wise op ``op`` on the ``(..., D)`` inputs ``bigs`` (promoted to a common dtype).

    ``params``: floats or tensors (differentiable) passed to ``op.rowfn`` after the norms, e.g. the float64
    curvature. Returns ``(..., D)`` in the promoted dtype, or the float64 per-row result ``(..., 1)`` when
    ``op.result`` is None.

    ``finish(out, bigs, norms, params, dim) -> out``, if given, is the op's last step on the fresh result (e.g.
    :func:`hypgeo._numerics.clamp_inside_` for an op returning points, or rows set exactly where the formula
    rounds an identity). It runs outside autograd: the backward is that of the formula. In the reference form it
    is called with ``norms=None`` and must then work out of place, without reading values.

    Plain eager calls take the fast Function (:class:`_RowWise`); traced and transformed programs
    (:func:`hypgeo._numerics.plain_autograd`) take :func:`rowwise_reference`.
    """
    dtype = result_dtype(*bigs)
    bigs = tuple(b.to(dtype) for b in bigs)
    if plain_autograd(*bigs, *params):
        return rowwise_reference(op, bigs, params, dim, finish)
    return _RowWise.apply(op, dim, finish, len(bigs), *bigs, *params)


class _RowWise(torch.autograd.Function):
    """The fast eager form of :func:`rowwise`. The forward records the small per-row graph of ``op.rowfn`` (shape
    ``(..., 1)``); the first-order backward differentiates it with autograd, then forms each input's gradient as
    ``g * (...) + sum_j w_j L_j`` in one buffer, so each big tensor is read a minimal number of times and few big
    buffers are allocated. Under ``create_graph=True`` the backward is the reference form's vector-Jacobian
    product instead (:func:`reference_vjp`), which autograd can differentiate again.
    """

    @staticmethod
    def forward(ctx, op, dim, finish, k, *args):
        bigs, params = args[:k], args[k:]
        ls = [_combine(bigs, co) for co in op.combos]
        ctx.op, ctx.dim, ctx.k = op, dim, k
        ctx.shapes = [b.shape for b in bigs]
        ctx.param_is_tensor = [isinstance(p, Tensor) for p in params]
        ctx.floats = [None if isinstance(p, Tensor) else p for p in params]
        ctx.save_for_backward(*bigs, *(p for p in params if isinstance(p, Tensor)), *ls)
        record = any(ctx.needs_input_grad)
        ctx.blocks = _row_blocks(bigs, params, dim)
        if ctx.blocks is None:
            out, ctx.graph = _rowwise_forward(op, bigs, ls, params, dim, finish, record)
            return out
        d = bigs[0].shape[-1]
        bigs2, ls2 = [b.view(-1, d) for b in bigs], [v.view(-1, d) for v in ls]
        row_shape = bigs[0].shape[:-1] + (1,)
        out = torch.empty(
            row_shape if op.terms is None else bigs[0].shape,
            dtype=torch.float64 if op.terms is None else bigs[0].dtype,
            device=bigs[0].device,
        )
        out2 = out.view(-1, out.shape[-1])
        graphs = []
        for sl in ctx.blocks:
            _, graph = _rowwise_forward(
                op, tuple(b[sl] for b in bigs2), [v[sl] for v in ls2], params, -1, finish, record, out2[sl]
            )
            graphs.append(graph)
        ctx.graph = graphs
        return out

    @staticmethod
    def backward(ctx, g):
        k, op, dim = ctx.k, ctx.op, ctx.dim
        saved = ctx.saved_tensors
        n_tensor_params = sum(ctx.param_is_tensor)
        bigs, tparams, ls = saved[:k], saved[k : k + n_tensor_params], saved[k + n_tensor_params :]
        if torch.is_grad_enabled():  # create_graph=True: a backward autograd can differentiate again
            it = iter(tparams)
            params = tuple(next(it) if t else f for t, f in zip(ctx.param_is_tensor, ctx.floats))
            grads = reference_vjp(
                lambda *a: rowwise_reference(op, a[:k], a[k:], dim), (*bigs, *params), ctx.needs_input_grad[4:], g
            )
            return (None, None, None, None, *grads)
        if ctx.blocks is None:
            wide = _widened(ls[0].dtype)
            if wide is not None:  # 16-bit inputs: the big sums of the backward in float32, cast back once
                grads = _rowwise_backward(ctx, ctx.graph, g.to(wide), [v.to(wide) for v in ls], ctx.shapes, dim)
                return (None, None, None, None, *_cast_grads(grads[:k], bigs), *grads[k:])
            return (None, None, None, None, *_rowwise_backward(ctx, ctx.graph, g, ls, ctx.shapes, dim))
        d = bigs[0].shape[-1]
        g2, ls2 = g.reshape(-1, g.shape[-1]), [v.view(-1, d) for v in ls]
        outs = [torch.empty_like(b) if need else None for b, need in zip(bigs, ctx.needs_input_grad[4:])]
        outs2 = [None if o is None else o.view(-1, d) for o in outs]
        total = None
        for sl, graph in zip(ctx.blocks, ctx.graph):
            n = sl.stop - sl.start
            grads = _rowwise_backward(
                ctx, graph, g2[sl], [v[sl] for v in ls2], [(n, d)] * k, -1, [None if o is None else o[sl] for o in outs2]
            )
            pgrads = grads[k:]
            total = pgrads if total is None else [a if b is None else (b if a is None else a + b) for a, b in zip(total, pgrads)]
        return (None, None, None, None, *outs, *total)


def _rowwise_forward(op, bigs, ls, params, dim, finish, record: bool, out: Tensor | None = None):
    """The forward of :class:`_RowWise` on whole tensors, or on one row block with the result written into
    ``out`` (:func:`_row_blocks`). Returns the result (``out`` when given) and the per-row graph for the backward
    (None unless ``record``)."""
    dtype = bigs[0].dtype
    ns = [eager_norm64(v, dim) for v in ls]
    graph = None
    if record:
        leaves, _, vals = _record(op.rowfn, ns, params)
        graph = (ns, leaves, vals)
        vals = [v.detach() for v in vals]
    else:  # no backward will come: skip recording the per-row graph
        vals = op.rowfn(ns, *params)
    if op.terms is None:
        if out is None:
            return vals[0], graph
        out.copy_(vals[0])
        return out, graph
    res = _lincomb([ls[t] for t in op.terms], [v.to(dtype) for v in vals], out)
    if finish is None:
        return res, graph
    if out is None:
        return finish(res, bigs, ns, params, dim), graph
    _finish_block(finish, out, bigs, ns, params, dim)
    return out, graph


def _rowwise_backward(ctx, graph, g: Tensor, ls, shapes, dim: int, into: list | None = None) -> list:
    """First-order gradients of :class:`_RowWise` for its inputs and params (see the class docstring), from the
    per-row ``graph`` of the whole op or of one row block (then written into the blocks ``into`` of the input
    gradients; ``shapes``: the inputs' shapes as seen by ``graph``)."""
    ns, leaves, vals_g = graph
    op, k = ctx.op, ctx.k
    dtype, nl, combos, terms = ls[0].dtype, len(op.combos), op.combos, op.terms
    if terms is None:
        outs, gouts = [vals_g[0]], [g]
    else:
        outs = vals_g
        gouts = [_rowdot(g, ls[t], dim).sum_to_size(v.shape) for t, v in zip(terms, vals_g)]
    # retain_graph: the per-row graph is tiny, and a second backward (retain_graph=True upstream) reuses it
    grads = torch.autograd.grad(outs, ns + leaves, gouts, allow_unused=True, retain_graph=True)
    gns = grads[:nl]
    big_grads = []
    for kk in range(k):
        if not ctx.needs_input_grad[4 + kk]:
            big_grads.append(None)
            continue
        parts = []
        if terms is not None:
            cs = [v.detach() * combos[t][kk] for t, v in zip(terms, vals_g) if combos[t][kk] != 0]
            if cs:
                parts.append((g, sum(cs).to(dtype)))
        for j, co in enumerate(combos):
            if co[kk] != 0 and gns[j] is not None:
                parts.append((ls[j], norm_grad_coef(gns[j] * co[kk], ns[j].detach(), dtype)))
        big_grads.append(_sum_terms(parts, shapes[kk], dtype, g.device, None if into is None else into[kk]))
    return big_grads + _param_grads(ctx.param_is_tensor, grads[nl:])


# -------------------------------------------------------------------------------- ShiftedRowOp: two forms
def shifted_rowwise_reference(
    op: ShiftedRowOp, x: Tensor, v: Tensor, params: tuple = (), dim: int = -1, finish=None
) -> Tensor:
    """The reference form of :func:`shifted_rowwise` in plain differentiable torch ops."""
    dtype = torch.promote_types(x.dtype, v.dtype)
    x, v = x.to(dtype), v.to(dtype)
    nx, nv = plain_norm64(x, dim), plain_norm64(v, dim)
    s = x + v * op.shift([nx, nv], *params).to(dtype)
    a0, a1 = op.factors([nx, nv, plain_norm64(s, dim)], *params)
    out = s * a0.to(dtype) + x * a1.to(dtype)
    return out if finish is None else finish(out, (x, v), None, params, dim)


def shifted_rowwise(op: ShiftedRowOp, x: Tensor, v: Tensor, params: tuple = (), dim: int = -1, finish=None) -> Tensor:
    """Evaluate ``a_0 (x + phi v) + a_1 x`` (see :class:`ShiftedRowOp`): the fast Function in plain eager code,
    :func:`shifted_rowwise_reference` where :func:`hypgeo._numerics.plain_autograd` holds.

    ``finish(out, (x, v), [|x|, |v|, |s|], params, dim) -> out``: as in :func:`rowwise`.
    """
    dtype = torch.promote_types(x.dtype, v.dtype)
    x, v = x.to(dtype), v.to(dtype)
    if plain_autograd(x, v, *params):
        return shifted_rowwise_reference(op, x, v, params, dim, finish)
    return _ShiftedRowWise.apply(op, dim, finish, x, v, *params)


class _ShiftedRowWise(torch.autograd.Function):
    """The fast eager form of :func:`shifted_rowwise`; like :class:`_RowWise` it records the per-row graph and
    forms each gradient in one buffer, and under ``create_graph=True`` its backward is the reference form's
    vector-Jacobian product."""

    @staticmethod
    def forward(ctx, op, dim, finish, x, v, *params):
        record = any(ctx.needs_input_grad)
        ctx.op, ctx.param_is_tensor = op, [isinstance(p, Tensor) for p in params]
        ctx.floats = [None if isinstance(p, Tensor) else p for p in params]
        ctx.dim, ctx.shapes = dim, (x.shape, v.shape)
        ctx.blocks = _row_blocks((x, v), params, dim)
        if ctx.blocks is None:
            out, s, ctx.graph = _shifted_forward(op, x, v, params, dim, finish, record)
        else:
            d = x.shape[-1]
            out, s = torch.empty_like(x), torch.empty_like(x)
            x2, v2, out2, s2 = (t.view(-1, d) for t in (x, v, out, s))
            ctx.graph = [
                _shifted_forward(op, x2[sl], v2[sl], params, -1, finish, record, out2[sl], s2[sl])[2] for sl in ctx.blocks
            ]
        if record:
            ctx.save_for_backward(x, v, s, *(p for p in params if isinstance(p, Tensor)))
        return out

    @staticmethod
    def backward(ctx, g):
        x, v, s, *tparams = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph=True: a backward autograd can differentiate again
            it = iter(tparams)
            params = tuple(next(it) if t else f for t, f in zip(ctx.param_is_tensor, ctx.floats))
            op, dim = ctx.op, ctx.dim
            grads = reference_vjp(
                lambda x_, v_, *p: shifted_rowwise_reference(op, x_, v_, p, dim), (x, v, *params), ctx.needs_input_grad[3:], g
            )
            return (None, None, None, *grads)
        if ctx.blocks is None:
            wide = _widened(x.dtype)
            if wide is not None:  # 16-bit inputs: the big sums of the backward in float32, cast back once
                xw, vw, sw = x.to(wide), v.to(wide), s.to(wide)
                grads = _shifted_backward(ctx, ctx.graph, g.to(wide), xw, vw, sw, ctx.dim, ctx.shapes)
                return (None, None, None, *_cast_grads(grads[:2], (x, v)), *grads[2:])
            return (None, None, None, *_shifted_backward(ctx, ctx.graph, g, x, v, s, ctx.dim, ctx.shapes))
        d = x.shape[-1]
        need_x, need_v = ctx.needs_input_grad[3], ctx.needs_input_grad[4]
        gx, gv = (torch.empty_like(x) if need_x else None), (torch.empty_like(v) if need_v else None)
        g2, x2, v2, s2 = g.reshape(-1, d), x.view(-1, d), v.view(-1, d), s.view(-1, d)
        gx2, gv2 = (None if t is None else t.view(-1, d) for t in (gx, gv))
        total = None
        for sl, graph in zip(ctx.blocks, ctx.graph):
            into = (None if gx2 is None else gx2[sl], None if gv2 is None else gv2[sl])
            shape = (sl.stop - sl.start, d)
            pgrads = _shifted_backward(ctx, graph, g2[sl], x2[sl], v2[sl], s2[sl], -1, (shape, shape), into)[2:]
            total = pgrads if total is None else [a if b is None else (b if a is None else a + b) for a, b in zip(total, pgrads)]
        return (None, None, None, gx, gv, *total)


def _shifted_forward(op, x, v, params, dim, finish, record: bool, out: Tensor | None = None, s: Tensor | None = None):
    """The forward of :class:`_ShiftedRowWise` on whole tensors, or on one row block with the result and ``s``
    written into ``out`` and ``s`` (:func:`_row_blocks`). Returns the result, ``s`` and the per-row graph for the
    backward (None unless ``record``)."""
    dtype = x.dtype
    nx, nv = eager_norm64(x, dim), eager_norm64(v, dim)
    if record:
        leaves, params_, phi = _record(op.shift, [nx, nv], params)
    else:  # no backward will come: skip recording the per-row graph
        params_, phi = params, op.shift([nx, nv], *params)
    s = torch.addcmul(x, v, phi.detach().to(dtype), out=s)
    ns = eager_norm64(s, dim)
    graph = None
    if record:
        with torch.enable_grad():
            ns.requires_grad_(True)
            vals = op.factors([nx, nv, ns], *params_)
        graph = (nx, nv, ns, phi, leaves, vals)
    else:
        vals = op.factors([nx, nv, ns], *params_)
    res = _lincomb([s, x], [t.detach().to(dtype) for t in vals], out)
    if finish is not None:
        if out is None:
            res = finish(res, (x, v), [nx, nv, ns], params, dim)
        else:
            _finish_block(finish, out, (x, v), [nx, nv, ns], params, dim)
    return res, s, graph


def _shifted_backward(ctx, graph, g: Tensor, x: Tensor, v: Tensor, s: Tensor, dim: int, shapes, into=(None, None)) -> list:
    """First-order gradients of :class:`_ShiftedRowWise` for ``x``, ``v`` and its params, from the per-row
    ``graph`` of the whole op or of one row block (then written into the blocks ``into`` of the gradients of ``x``
    and ``v``; ``shapes``: the shapes of ``x`` and ``v`` as seen by ``graph``)."""
    nx, nv, ns, phi, leaves, vals = graph
    dtype = x.dtype
    gouts = [_rowdot(g, s, dim).sum_to_size(vals[0].shape), _rowdot(g, x, dim).sum_to_size(vals[1].shape)]
    g1 = torch.autograd.grad(vals, [nx, nv, ns] + leaves, gouts, allow_unused=True, retain_graph=True)
    a0, a1 = (t.detach().to(dtype) for t in vals)
    # gradient w.r.t. s as a big tensor; s = x + phi v passes it on to x, v and phi. It becomes the buffer of the
    # gradient of x at the end, so in a row block it is formed in that block from the start.
    gs = g * a0 if into[0] is None or into[0].shape != torch.broadcast_shapes(g.shape, a0.shape) else torch.mul(g, a0, out=into[0])
    if g1[2] is not None:
        gs = _accumulate(gs, s, norm_grad_coef(g1[2], ns.detach(), dtype))
    gphi = _rowdot(gs, v, dim)
    g2 = torch.autograd.grad([phi], [nx, nv] + leaves, [gphi.sum_to_size(phi.shape)], allow_unused=True, retain_graph=True)

    def add(p, q):
        return q if p is None else (p if q is None else p + q)

    gnx, gnv = add(g1[0], g2[0]), add(g1[1], g2[1])
    wv = None if gnv is None else norm_grad_coef(gnv, nv.detach(), dtype)
    wx = None if gnx is None else norm_grad_coef(gnx, nx.detach(), dtype)
    gleaves = [add(p, q) for p, q in zip(g1[3:], g2[2:])]
    gv = None
    if ctx.needs_input_grad[4]:
        gv = _sum_terms([(gs, phi.detach().to(dtype))] + ([] if wv is None else [(v, wv)]), shapes[1], dtype, g.device, into[1])
    gx = None
    if ctx.needs_input_grad[3]:
        # gs is not needed any more: it becomes the buffer of the big terms
        terms = [(gs, None), (g, a1)] + ([] if wx is None else [(x, wx)])
        gx = _sum_terms(terms, shapes[0], dtype, g.device, into[0])
    return [gx, gv, *_param_grads(ctx.param_is_tensor, gleaves)]

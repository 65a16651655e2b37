r"""The row-wise autograd engine of :mod:`hypgeo.poincare`: big tensors combined by per-row float64 factors.

Most ops of the ball have the shape

.. math:: \mathrm{out} = \sum_t a_t\, L_{r_t}, \qquad a = f(|L_0|, \dots, |L_{J-1}|, \text{params}),
          \qquad L_j = \sum_k C_{jk} X_k,

where the ``X_k: (..., D)`` are the inputs, the ``L_j`` fixed signed sums of them (``x``, ``y``, ``x + y``, ...),
``f`` float64 arithmetic on ``(..., 1)`` per-row scalars (the op's formula) and ``r_t`` the vectors the factors
multiply; or a per-row result ``f(...)`` itself (distances). An op is declared once, as a :class:`RowOp`: its
formula, inputs, named params, vectors, result and finishing rule, all by name; the engine reads the declaration
(the formula gets its norms as a dict by vector name and its params as keywords, a call passes inputs and params
by name) and derives the coefficient tables from it. The exponential map has one extra step, ``s = x + phi v``
with a per-row ``phi`` (:class:`ShiftedRowOp`).

Each op is available in two forms with the same maths:

* the fast eager form (:func:`rowwise`, :func:`shifted_rowwise`): hand-written autograd Functions that take
  float64 norms in cache-sized chunks, form the result in one buffer and, in the backward, differentiate only the
  small per-row graph of ``f`` with autograd, then write each input's gradient into one buffer. Fresh
  ``(..., D)`` buffers (page faults) and passes over them are what cost time on CPU. The backward is first-order
  fast; when a differentiable backward is asked for (``create_graph=True``: double backward, Hessian-vector
  products, gradient penalties) it is the vector-Jacobian product of the reference form, built with autograd
  from the saved inputs, so higher derivatives are those of the formula;
* the reference form (:func:`rowwise_reference`, :func:`shifted_rowwise_reference`): the same formula in plain
  differentiable torch ops. It is what runs wherever :func:`hypgeo._tracing.plain_autograd` holds
  (``torch.compile``, ``torch.export``, ``torch.jit.trace``, ``torch.func`` transforms, forward-mode AD), and the
  oracle the tests compare the fast form with.

With more than one intra-op thread, the fast form of an op on many rows runs block by block over the rows
(:func:`_row_blocks`), so that its per-row float64 ops are not ATen parallel regions; the results are those of the
one-piece evaluation bit for bit.

An op's finishing rule ``finish(out, xs, n, dim, *, <params>)`` (identities set exactly, the result clamped
inside the ball) runs on the fresh result in both forms (with ``n=None`` in the reference form, where it must work
out of place and without reading values); autograd differentiates the formula, not the rule.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
from typing import Callable, Iterator

import torch
from torch import Tensor

from hypgeo._norms import eager_norm64, norm_grad, plain_norm64
from hypgeo._numerics import result_dtype
from hypgeo._tracing import plain_autograd

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported


def _keywords(fn: Callable) -> tuple[str, ...]:
    """The keyword-only parameters of ``fn``: the op parameters it reads (by name)."""
    return tuple(
        n for n, p in inspect.signature(fn).parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY
    )


def _check_params(name: str, what: str, fn: Callable | None, params: tuple[str, ...], exact: bool) -> tuple[str, ...]:
    """The keyword-only parameters of ``fn`` (a formula or a finishing rule of the op ``name``), checked against
    the op's declared ``params``: equal for a formula, a subset for a finishing rule."""
    if fn is None:
        return ()
    kw = _keywords(fn)
    if (set(kw) != set(params)) if exact else not set(kw) <= set(params):
        raise ValueError(f"{name}: {what} {fn.__name__} takes the keywords {kw}, the op declares params {params}")
    return kw


@dataclasses.dataclass(frozen=True, eq=False)
class RowOp:
    """The declaration of a row-wise op ``out = sum_t a_t L[result[t]]``, ``a = formula(|L|, params)``: what the
    engine reads, by name.

    Attributes:
        name: the op's name (in error messages).
        formula: ``formula(n, *, <params>)``: ``n`` maps each name of ``vectors`` to its float64 norm
            ``(..., 1)``; the params come as keywords. Returns ``{vector name: factor}`` for the names of
            ``result`` (float64 ``(..., 1)``), or, when ``result`` is None, the per-row result itself.
        inputs: names of the ``(..., D)`` inputs, the keywords :func:`rowwise` takes them by.
        params: names of the op's parameters (floats, dtypes, tensors; a tensor is differentiable), the
            keywords :func:`rowwise` takes them by and ``formula`` receives.
        vectors: ``name -> {input name: coefficient in {-1, 1}}``: the vectors ``L_j`` whose float64 norms feed
            ``formula`` (e.g. ``{"x": {"x": 1}, "s": {"x": 1, "y": 1}}`` for ``s = x + y``).
        result: names of the vectors the factors multiply; ``None``: ``formula`` returns the per-row result.
        finish: the finishing rule ``finish(out, xs, n, dim, *, <some params>) -> out``, or None: the op's last
            step on the fresh result (identities set exactly, the result clamped inside the ball); ``xs`` maps
            the input names to the inputs, ``n`` the vector names to their norms (None in the reference form,
            where it must work out of place and without reading values). It runs outside autograd: the
            backward is that of the formula.
    """

    name: str
    formula: Callable
    inputs: tuple[str, ...]
    params: tuple[str, ...]
    vectors: dict[str, dict[str, int]]
    result: tuple[str, ...] | None
    finish: Callable | None = None
    #: ``combos[j][k]``: coefficient of input ``k`` in vector ``j`` (derived from ``vectors``).
    combos: tuple[tuple[int, ...], ...] = dataclasses.field(init=False)
    #: ``terms[t]``: index of the vector factor ``t`` multiplies (derived from ``result``).
    terms: tuple[int, ...] | None = dataclasses.field(init=False)
    #: the params ``finish`` reads (its keyword-only parameters).
    finish_params: tuple[str, ...] = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        names = list(self.vectors)
        for vname, coefs in self.vectors.items():
            if not coefs or set(coefs) - set(self.inputs) or set(coefs.values()) - {-1, 1}:
                raise ValueError(f"{self.name}: vector {vname!r} = {coefs} must combine inputs {self.inputs} with +-1")
        if self.result is not None and (set(self.result) - set(names) or len(set(self.result)) != len(self.result)):
            raise ValueError(f"{self.name}: result {self.result} must name distinct vectors of {tuple(names)}")
        _check_params(self.name, "formula", self.formula, self.params, exact=True)
        combos = tuple(tuple(self.vectors[n].get(i, 0) for i in self.inputs) for n in names)
        terms = None if self.result is None else tuple(names.index(r) for r in self.result)
        object.__setattr__(self, "combos", combos)
        object.__setattr__(self, "terms", terms)
        object.__setattr__(self, "finish_params", _check_params(self.name, "finish", self.finish, self.params, False))

    def factors(self, norms: list[Tensor], values: tuple) -> list[Tensor]:
        """``formula`` on the norms (in the order of ``vectors``) and param values (in the order of ``params``):
        the factors in the order of ``result`` (the per-row result alone when ``result`` is None)."""
        out = self.formula(dict(zip(self.vectors, norms)), **dict(zip(self.params, values)))
        return [out] if self.result is None else [out[r] for r in self.result]

    def finished(self, out: Tensor, bigs: tuple, norms: list | None, values: tuple, dim: int) -> Tensor:
        """``finish`` on the fresh result (``out`` unchanged without one), inputs and norms by name."""
        if self.finish is None:
            return out
        p = dict(zip(self.params, values))
        n = None if norms is None else dict(zip(self.vectors, norms))
        return self.finish(out, dict(zip(self.inputs, bigs)), n, dim, **{k: p[k] for k in self.finish_params})


@dataclasses.dataclass(frozen=True, eq=False)
class ShiftedRowOp:
    """The declaration of an op ``out = a_0 s + a_1 x`` with ``s = x + phi v``, the shape of the exponential map
    ``x (+) (phi v)``; its inputs are ``x`` and ``v``, its vectors ``x``, ``v`` and ``s``.

    Attributes:
        name: the op's name (in error messages).
        shift: ``shift(n, *, <params>) -> phi`` (float64 ``(..., 1)``), ``n`` holding the norms of ``x`` and ``v``.
        factors: ``factors(n, *, <params>) -> {"s": a_0, "x": a_1}`` (float64 ``(..., 1)``), ``n`` holding the
            norms of ``x``, ``v`` and ``s``.
        params: names of the op's parameters, the keywords :func:`shifted_rowwise` takes and ``shift``,
            ``factors`` receive.
        finish: the finishing rule, as in :class:`RowOp` (``n`` holding the norms of ``x``, ``v``, ``s``).
    """

    name: str
    shift: Callable
    factors: Callable
    params: tuple[str, ...]
    finish: Callable | None = None
    inputs: tuple[str, ...] = dataclasses.field(init=False, default=("x", "v"))
    finish_params: tuple[str, ...] = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        _check_params(self.name, "shift", self.shift, self.params, exact=True)
        _check_params(self.name, "factors", self.factors, self.params, exact=True)
        object.__setattr__(self, "finish_params", _check_params(self.name, "finish", self.finish, self.params, False))

    def phi(self, nx: Tensor, nv: Tensor, values: tuple) -> Tensor:
        """``shift`` on the norms of ``x`` and ``v`` and the param values (in the order of ``params``)."""
        return self.shift({"x": nx, "v": nv}, **dict(zip(self.params, values)))

    def coefs(self, nx: Tensor, nv: Tensor, ns: Tensor, values: tuple) -> list[Tensor]:
        """``[a_0, a_1]``: ``factors`` on the norms of ``x``, ``v``, ``s`` and the param values."""
        out = self.factors({"x": nx, "v": nv, "s": ns}, **dict(zip(self.params, values)))
        return [out["s"], out["x"]]

    def finished(self, out: Tensor, bigs: tuple, norms: list | None, values: tuple, dim: int) -> Tensor:
        """``finish`` on the fresh result (``out`` unchanged without one); ``norms``: ``[|x|, |v|, |s|]``."""
        if self.finish is None:
            return out
        p = dict(zip(self.params, values))
        n = None if norms is None else dict(zip(("x", "v", "s"), norms))
        return self.finish(out, dict(zip(self.inputs, bigs)), n, dim, **{k: p[k] for k in self.finish_params})


def _split(op: RowOp | ShiftedRowOp, named: dict) -> tuple[tuple, tuple]:
    """The inputs (in the order of ``op.inputs``) and param values (in the order of ``op.params``) of a call that
    names them; ValueError naming what is missing or unknown."""
    if len(named) != len(op.inputs) + len(op.params) or not all(k in named for k in op.inputs + op.params):
        want, got = set(op.inputs + op.params), set(named)
        raise ValueError(
            f"{op.name} takes inputs {op.inputs} and params {op.params} by name; "
            f"missing {sorted(want - got)}, unknown {sorted(got - want)}"
        )
    return tuple(named[k] for k in op.inputs), tuple(named[k] for k in op.params)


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


@contextlib.contextmanager
def row_block_size(rows: int) -> Iterator[None]:
    """Within the ``with`` block, evaluate the per-row float64 sections of the ops in blocks of ``rows`` rows
    (:func:`_row_blocks`; the default is :data:`_ROW_BLOCK`, 32,768); a size at or above an input's row count
    evaluates it in one piece. The previous size is restored on exit, also when the block raises. The setting is
    process-wide (every thread sees it), for measuring the blocks against one piece (``benchmarks/row_blocks.py``):
    values and input gradients do not depend on it (bit for bit), a tensor curvature's gradient only to rounding
    (tests/hypgeo/test_rowwise_blocks.py); the number of ATen parallel regions does.

    Raises:
        ValueError: ``rows`` is not a positive int (naming it).
    """
    global _ROW_BLOCK
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
        raise ValueError(f"rows must be a positive int, got {rows!r}")
    before, _ROW_BLOCK = _ROW_BLOCK, rows
    try:
        yield
    finally:
        _ROW_BLOCK = before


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


def _finish_block(op, out: Tensor, bigs: tuple, norms: list, values: tuple, dim: int) -> None:
    """Run the finishing rule of ``op`` on a row block ``out`` of the result, keeping its values in ``out``."""
    res = op.finished(out, bigs, norms, values, dim)
    if res is not out:
        out.copy_(res)


def _record(fn: Callable, ns: list[Tensor], values: tuple) -> tuple[list[Tensor], tuple, object]:
    """Evaluate the per-row ``fn(ns, values)`` recording its graph: returns the leaves (``ns`` and tensor params,
    now requiring grad), the param values as passed to ``fn``, and ``fn``'s result."""
    with torch.enable_grad():
        for n in ns:
            n.requires_grad_(True)
        values_ = tuple(p.detach().requires_grad_(True) if isinstance(p, Tensor) else p for p in values)
        return [p for p in values_ if isinstance(p, Tensor)], values_, fn(ns, values_)


def _param_grads(is_tensor: list[bool], grads: list) -> list:
    """Gradients for the params in order: the next of ``grads`` for a tensor param, None for another value."""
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


#: Both engine Functions are applied as ``apply(op, dim, *inputs, *params)``: their tensors start here.
_STATIC = 2


def _save_params(ctx, values: tuple) -> None:
    """Keep which params are tensors and the values of the others on ``ctx`` (tensors go to the saved tensors)."""
    ctx.param_is_tensor = [isinstance(p, Tensor) for p in values]
    ctx.floats = [None if isinstance(p, Tensor) else p for p in values]


def _saved_params(ctx, tparams) -> tuple:
    """The param values of :func:`_save_params`, the saved tensor params ``tparams`` in their places."""
    it = iter(tparams)
    return tuple(next(it) if t else f for t, f in zip(ctx.param_is_tensor, ctx.floats))


def _block_grads(ctx, g: Tensor, bigs: tuple[Tensor, ...], block: Callable) -> list:
    """The first-order gradients of an engine Function whose forward ran in row blocks (:func:`_row_blocks`), for
    its inputs ``bigs`` and then its params: each input's gradient is one fresh buffer written block by block,
    the params' gradients are summed over the blocks.

    ``block(sl, graph, g_rows, into) -> param gradients``: the backward of the row block ``sl`` from its per-row
    ``graph`` (``ctx.graph[i]``) and its rows ``g_rows`` of the incoming gradient, writing the block of each
    input's gradient into ``into[k]`` (None for an input that needs none)."""
    d = bigs[0].shape[-1]
    needs = ctx.needs_input_grad[_STATIC : _STATIC + len(bigs)]
    outs = [torch.empty_like(b) if need else None for b, need in zip(bigs, needs)]
    flat = [None if o is None else o.view(-1, d) for o in outs]
    g2 = g.reshape(-1, g.shape[-1])
    total = None
    for sl, graph in zip(ctx.blocks, ctx.graph):
        pgrads = block(sl, graph, g2[sl], [None if o is None else o[sl] for o in flat])
        total = pgrads if total is None else [a if b is None else (b if a is None else a + b) for a, b in zip(total, pgrads)]
    return [*outs, *total]


# ----------------------------------------------------------------------------------------- RowOp: two forms
def _reference(op: RowOp, bigs: tuple[Tensor, ...], values: tuple, dim: int, finish: bool) -> Tensor:
    """The reference form on inputs and param values in the orders of ``op`` (``finish``: run the finishing rule;
    the backward under ``create_graph=True`` differentiates the formula alone)."""
    dtype = result_dtype(*bigs)
    bigs = tuple(b.to(dtype) for b in bigs)
    ls = [_combine(bigs, co) for co in op.combos]
    vals = op.factors([plain_norm64(v, dim) for v in ls], values)
    if op.terms is None:
        return vals[0]
    out = sum(ls[t] * v.to(dtype) for t, v in zip(op.terms, vals))
    return op.finished(out, bigs, None, values, dim) if finish else out


def rowwise_reference(op: RowOp, dim: int = -1, **named) -> Tensor:
    """The reference form of a row-wise op: ``op``'s formula in plain differentiable torch ops (float64 norms
    and factors, ``(..., D)`` tensors in the promoted dtype of the inputs), then its finishing rule with
    ``n=None``. Inputs and params by name, as in :func:`rowwise`."""
    bigs, values = _split(op, named)
    return _reference(op, bigs, values, dim, finish=True)


def rowwise(op: RowOp, dim: int = -1, **named) -> Tensor:
    """Evaluate the row-wise op ``op`` on its ``(..., D)`` inputs (promoted to a common dtype), passed by name with
    its params: ``rowwise(op, dim, x=x, y=y, c=c, dtype=dtype)`` for ``op.inputs == ("x", "y")`` and
    ``op.params == ("c", "dtype")``.

    Params: floats, dtypes or tensors (a tensor is differentiable), e.g. the float64 curvature. Returns
    ``(..., D)`` in the promoted dtype, or the float64 per-row result ``(..., 1)`` when ``op.result`` is None,
    after the op's finishing rule (:class:`RowOp`).

    Plain eager calls take the fast Function (:class:`_RowWise`); traced and transformed programs
    (:func:`hypgeo._tracing.plain_autograd`) take :func:`rowwise_reference`.
    """
    bigs, values = _split(op, named)
    dtype = result_dtype(*bigs)
    bigs = tuple(b.to(dtype) for b in bigs)
    if plain_autograd(*bigs, *values):
        return _reference(op, bigs, values, dim, finish=True)
    return _RowWise.apply(op, dim, *bigs, *values)


class _RowWise(torch.autograd.Function):
    """The fast eager form of :func:`rowwise`. The forward records the small per-row graph of ``op.formula``
    (shape ``(..., 1)``); the first-order backward differentiates it with autograd, then forms each input's
    gradient as ``g * (...) + sum_j w_j L_j`` in one buffer, so each big tensor is read a minimal number of times
    and few big buffers are allocated. Under ``create_graph=True`` the backward is the reference form's
    vector-Jacobian product instead (:func:`reference_vjp`), which autograd can differentiate again.
    """

    @staticmethod
    def forward(ctx, op, dim, *args):
        k = len(op.inputs)
        bigs, values = args[:k], args[k:]
        ls = [_combine(bigs, co) for co in op.combos]
        ctx.op, ctx.dim = op, dim
        ctx.shapes = [b.shape for b in bigs]
        _save_params(ctx, values)
        ctx.save_for_backward(*bigs, *(p for p in values if isinstance(p, Tensor)), *ls)
        record = any(ctx.needs_input_grad)
        ctx.blocks = _row_blocks(bigs, values, dim)
        if ctx.blocks is None:
            out, ctx.graph = _rowwise_forward(op, bigs, ls, values, dim, record)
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
                op, tuple(b[sl] for b in bigs2), [v[sl] for v in ls2], values, -1, record, out2[sl]
            )
            graphs.append(graph)
        ctx.graph = graphs
        return out

    @staticmethod
    def backward(ctx, g):
        op, dim = ctx.op, ctx.dim
        k = len(op.inputs)
        saved = ctx.saved_tensors
        n_tensor_params = sum(ctx.param_is_tensor)
        bigs, tparams, ls = saved[:k], saved[k : k + n_tensor_params], saved[k + n_tensor_params :]
        needs = ctx.needs_input_grad[_STATIC:]
        static = (None,) * _STATIC
        if torch.is_grad_enabled():  # create_graph=True: a backward autograd can differentiate again
            values = _saved_params(ctx, tparams)
            grads = reference_vjp(lambda *a: _reference(op, a[:k], a[k:], dim, finish=False), (*bigs, *values), needs, g)
            return (*static, *grads)
        if ctx.blocks is None:
            wide = _widened(ls[0].dtype)
            if wide is not None:  # 16-bit inputs: the big sums of the backward in float32, cast back once
                grads = _rowwise_backward(ctx, ctx.graph, g.to(wide), [v.to(wide) for v in ls], ctx.shapes, dim)
                return (*static, *_cast_grads(grads[:k], bigs), *grads[k:])
            return (*static, *_rowwise_backward(ctx, ctx.graph, g, ls, ctx.shapes, dim))
        d = bigs[0].shape[-1]
        ls2 = [v.view(-1, d) for v in ls]

        def block(sl, graph, g_rows, into):
            rows = [v[sl] for v in ls2]
            return _rowwise_backward(ctx, graph, g_rows, rows, [(sl.stop - sl.start, d)] * k, -1, into)[k:]

        return (*static, *_block_grads(ctx, g, bigs, block))


def _rowwise_forward(op, bigs, ls, values, dim, record: bool, out: Tensor | None = None):
    """The forward of :class:`_RowWise` on whole tensors, or on one row block with the result written into
    ``out`` (:func:`_row_blocks`). Returns the result (``out`` when given) and the per-row graph for the backward
    (None unless ``record``)."""
    dtype = bigs[0].dtype
    ns = [eager_norm64(v, dim) for v in ls]
    graph = None
    if record:
        leaves, _, vals = _record(op.factors, ns, values)
        graph = (ns, leaves, vals)
        vals = [v.detach() for v in vals]
    else:  # no backward will come: skip recording the per-row graph
        vals = op.factors(ns, values)
    if op.terms is None:
        if out is None:
            return vals[0], graph
        out.copy_(vals[0])
        return out, graph
    res = _lincomb([ls[t] for t in op.terms], [v.to(dtype) for v in vals], out)
    if op.finish is None:
        return res, graph
    if out is None:
        return op.finished(res, bigs, ns, values, dim), graph
    _finish_block(op, out, bigs, ns, values, dim)
    return out, graph


def _rowwise_backward(ctx, graph, g: Tensor, ls, shapes, dim: int, into: list | None = None) -> list:
    """First-order gradients of :class:`_RowWise` for its inputs and params (see the class docstring), from the
    per-row ``graph`` of the whole op or of one row block (then written into the blocks ``into`` of the input
    gradients; ``shapes``: the inputs' shapes as seen by ``graph``)."""
    ns, leaves, vals_g = graph
    op = ctx.op
    k = len(op.inputs)
    needs = ctx.needs_input_grad[_STATIC:]
    dtype, nl, combos, terms = ls[0].dtype, len(op.combos), op.combos, op.terms
    if terms is None:
        outs, gouts = [vals_g[0]], [g]
    else:
        outs = vals_g
        gouts = [_rowdot(g, ls[t], dim).sum_to_size(v.shape) for t, v in zip(terms, vals_g)]
    # retain_graph: the per-row graph is tiny, and a second backward (retain_graph=True upstream) reuses it
    grads = torch.autograd.grad(outs, ns + leaves, gouts, allow_unused=True, retain_graph=True)
    gns = grads[:nl]
    # each vector's norm gradient once, as (vector, per-row factor); tiny rows rewritten (norm_grad)
    ngs = [None if gn is None else norm_grad(ls[j], gn, ns[j].detach(), dim) for j, gn in enumerate(gns)]
    big_grads = []
    for kk in range(k):
        if not needs[kk]:
            big_grads.append(None)
            continue
        parts = []
        if terms is not None:
            cs = [v.detach() * combos[t][kk] for t, v in zip(terms, vals_g) if combos[t][kk] != 0]
            if cs:
                parts.append((g, sum(cs).to(dtype)))
        for j, co in enumerate(combos):
            if co[kk] != 0 and ngs[j] is not None:
                parts.append((ngs[j][0], ngs[j][1] if co[kk] > 0 else -ngs[j][1]))
        big_grads.append(_sum_terms(parts, shapes[kk], dtype, g.device, None if into is None else into[kk]))
    return big_grads + _param_grads(ctx.param_is_tensor, grads[nl:])


# -------------------------------------------------------------------------------- ShiftedRowOp: two forms
def _shifted_reference(op: ShiftedRowOp, x: Tensor, v: Tensor, values: tuple, dim: int, finish: bool) -> Tensor:
    """The reference form on ``x``, ``v`` and param values in the order of ``op.params`` (``finish``: as in
    :func:`_reference`)."""
    dtype = torch.promote_types(x.dtype, v.dtype)
    x, v = x.to(dtype), v.to(dtype)
    nx, nv = plain_norm64(x, dim), plain_norm64(v, dim)
    s = x + v * op.phi(nx, nv, values).to(dtype)
    a0, a1 = op.coefs(nx, nv, plain_norm64(s, dim), values)
    out = s * a0.to(dtype) + x * a1.to(dtype)
    return op.finished(out, (x, v), None, values, dim) if finish else out


def shifted_rowwise_reference(op: ShiftedRowOp, dim: int = -1, **named) -> Tensor:
    """The reference form of :func:`shifted_rowwise` in plain differentiable torch ops, then the finishing rule
    with ``n=None``."""
    (x, v), values = _split(op, named)
    return _shifted_reference(op, x, v, values, dim, finish=True)


def shifted_rowwise(op: ShiftedRowOp, dim: int = -1, **named) -> Tensor:
    """Evaluate ``a_0 (x + phi v) + a_1 x`` (see :class:`ShiftedRowOp`) on ``x``, ``v`` and the params, by name:
    ``shifted_rowwise(op, dim, x=x, v=v, c=c, dtype=dtype)``. The fast Function in plain eager code,
    :func:`shifted_rowwise_reference` where :func:`hypgeo._tracing.plain_autograd` holds; then the op's
    finishing rule (``n`` holding ``|x|, |v|, |s|``), as in :func:`rowwise`.
    """
    (x, v), values = _split(op, named)
    dtype = torch.promote_types(x.dtype, v.dtype)
    x, v = x.to(dtype), v.to(dtype)
    if plain_autograd(x, v, *values):
        return _shifted_reference(op, x, v, values, dim, finish=True)
    return _ShiftedRowWise.apply(op, dim, x, v, *values)


class _ShiftedRowWise(torch.autograd.Function):
    """The fast eager form of :func:`shifted_rowwise`; like :class:`_RowWise` it records the per-row graph and
    forms each gradient in one buffer, and under ``create_graph=True`` its backward is the reference form's
    vector-Jacobian product."""

    @staticmethod
    def forward(ctx, op, dim, x, v, *values):
        record = any(ctx.needs_input_grad)
        ctx.op = op
        _save_params(ctx, values)
        ctx.dim, ctx.shapes = dim, (x.shape, v.shape)
        ctx.blocks = _row_blocks((x, v), values, dim)
        if ctx.blocks is None:
            out, s, ctx.graph = _shifted_forward(op, x, v, values, dim, record)
        else:
            d = x.shape[-1]
            out, s = torch.empty_like(x), torch.empty_like(x)
            x2, v2, out2, s2 = (t.view(-1, d) for t in (x, v, out, s))
            ctx.graph = [
                _shifted_forward(op, x2[sl], v2[sl], values, -1, record, out2[sl], s2[sl])[2] for sl in ctx.blocks
            ]
        if record:
            ctx.save_for_backward(x, v, s, *(p for p in values if isinstance(p, Tensor)))
        return out

    @staticmethod
    def backward(ctx, g):
        x, v, s, *tparams = ctx.saved_tensors
        needs = ctx.needs_input_grad[_STATIC:]
        static = (None,) * _STATIC
        if torch.is_grad_enabled():  # create_graph=True: a backward autograd can differentiate again
            values = _saved_params(ctx, tparams)
            op, dim = ctx.op, ctx.dim
            grads = reference_vjp(
                lambda x_, v_, *p: _shifted_reference(op, x_, v_, p, dim, finish=False), (x, v, *values), needs, g
            )
            return (*static, *grads)
        if ctx.blocks is None:
            wide = _widened(x.dtype)
            if wide is not None:  # 16-bit inputs: the big sums of the backward in float32, cast back once
                xw, vw, sw = x.to(wide), v.to(wide), s.to(wide)
                grads = _shifted_backward(ctx, ctx.graph, g.to(wide), xw, vw, sw, ctx.dim, ctx.shapes)
                return (*static, *_cast_grads(grads[:2], (x, v)), *grads[2:])
            return (*static, *_shifted_backward(ctx, ctx.graph, g, x, v, s, ctx.dim, ctx.shapes))
        d = x.shape[-1]
        x2, v2, s2 = x.view(-1, d), v.view(-1, d), s.view(-1, d)

        def block(sl, graph, g_rows, into):
            shape = (sl.stop - sl.start, d)
            return _shifted_backward(ctx, graph, g_rows, x2[sl], v2[sl], s2[sl], -1, (shape, shape), into)[2:]

        return (*static, *_block_grads(ctx, g, (x, v), block))


def _shifted_forward(op, x, v, values, dim, record: bool, out: Tensor | None = None, s: Tensor | None = None):
    """The forward of :class:`_ShiftedRowWise` on whole tensors, or on one row block with the result and ``s``
    written into ``out`` and ``s`` (:func:`_row_blocks`). Returns the result, ``s`` and the per-row graph for the
    backward (None unless ``record``)."""
    dtype = x.dtype
    nx, nv = eager_norm64(x, dim), eager_norm64(v, dim)
    if record:
        leaves, values_, phi = _record(lambda ns, p: op.phi(*ns, p), [nx, nv], values)
    else:  # no backward will come: skip recording the per-row graph
        values_, phi = values, op.phi(nx, nv, values)
    s = torch.addcmul(x, v, phi.detach().to(dtype), out=s)
    ns = eager_norm64(s, dim)
    graph = None
    if record:
        with torch.enable_grad():
            ns.requires_grad_(True)
            vals = op.coefs(nx, nv, ns, values_)
        graph = (nx, nv, ns, phi, leaves, vals)
    else:
        vals = op.coefs(nx, nv, ns, values_)
    res = _lincomb([s, x], [t.detach().to(dtype) for t in vals], out)
    if op.finish is not None:
        if out is None:
            res = op.finished(res, (x, v), [nx, nv, ns], values, dim)
        else:
            _finish_block(op, out, (x, v), [nx, nv, ns], values, dim)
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
        gs = _accumulate(gs, *norm_grad(s, g1[2], ns.detach(), dim))
    gphi = _rowdot(gs, v, dim)
    g2 = torch.autograd.grad([phi], [nx, nv] + leaves, [gphi.sum_to_size(phi.shape)], allow_unused=True, retain_graph=True)

    def add(p, q):
        return q if p is None else (p if q is None else p + q)

    gnx, gnv = add(g1[0], g2[0]), add(g1[1], g2[1])
    wv = None if gnv is None else norm_grad(v, gnv, nv.detach(), dim)
    wx = None if gnx is None else norm_grad(x, gnx, nx.detach(), dim)
    gleaves = [add(p, q) for p, q in zip(g1[3:], g2[2:])]
    needs = ctx.needs_input_grad[_STATIC:]
    gv = None
    if needs[1]:
        gv = _sum_terms([(gs, phi.detach().to(dtype))] + ([] if wv is None else [wv]), shapes[1], dtype, g.device, into[1])
    gx = None
    if needs[0]:
        # gs is not needed any more: it becomes the buffer of the big terms
        terms = [(gs, None), (g, a1)] + ([] if wx is None else [wx])
        gx = _sum_terms(terms, shapes[0], dtype, g.device, into[0])
    return [gx, gv, *_param_grads(ctx.param_is_tensor, gleaves)]

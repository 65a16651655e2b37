"""Whether this thread's program is traced or transformed: the one decision between the fast eager form of the
ops (hand-written autograd Functions, host reads of values) and their plain-autograd reference form.

Wherever a program is traced or transformed (``torch.compile``, ``torch.export``, ``torch.jit.trace``, the
``torch.func`` transforms, inputs with forward-mode tangents) the per-row formulas run as plain differentiable
torch ops without reading tensor values on the host; the decision depends only on the calling thread's own state
and on the inputs of the call (see :func:`plain_autograd`).
"""

from __future__ import annotations

import torch
import torch.autograd.forward_ad as forward_ad
from torch import Tensor

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported

#: The private torch state :func:`plain_autograd` reads where torch has no public API for the question (dotted
#: paths): whether a ``torch.func`` transform is active on this thread, and whether this thread traces (a tracing
#: context, a fake or a proxy tensor mode). tests/hypgeo/test_tracing_hooks.py fails, naming the path, if a torch
#: release removes one or it stops reporting what it is read for.
_PRIVATE_HOOKS = (
    "torch._C._functorch.peek_interpreter_stack",
    "torch._guards.TracingContext.try_get",
    "torch._C._get_dispatch_mode",
    "torch._C._TorchDispatchModeKey.FAKE",
    "torch._C._TorchDispatchModeKey.PROXY",
)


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

    Read through public torch API: ``torch.compiler.is_dynamo_compiling``, ``torch.compiler.is_compiling``,
    ``torch.jit.is_tracing``, ``torch.autograd.forward_ad.unpack_dual``. Where torch has none, private state
    (:data:`_PRIVATE_HOOKS`): functorch's thread-local interpreter stack, and the per-thread tracing state that
    confirms ``is_compiling``.
    """
    return (
        torch.compiler.is_dynamo_compiling()  # Dynamo folds it to True in traced code; False in eager code
        or (torch.compiler.is_compiling() and _traced_on_this_thread())
        or torch.jit.is_tracing()
        or torch._C._functorch.peek_interpreter_stack() is not None  # thread-local (functorch's TLS)
        or _any_dual(tensors)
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
    """Whether one of ``tensors`` (others ignored) carries a forward-mode tangent at the current level
    (``unpack_dual`` finds none outside a ``dual_level``). The level is process-wide in torch, the tangent belongs
    to the tensor: a thread whose tensors have none keeps the fast form while another thread is inside
    ``dual_level()``."""
    for t in tensors:
        if isinstance(t, Tensor) and forward_ad.unpack_dual(t).tangent is not None:
            return True
    return False

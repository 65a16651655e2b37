"""The private torch state that hypgeo._tracing.plain_autograd reads where torch has no public API
(``_tracing._PRIVATE_HOOKS``: a ``torch.func`` transform active on this thread, a tracing context, a fake or a proxy
tensor mode): each hook exists and reports what it is read for. A torch release that removes or changes one fails
here, naming it, instead of sending the ops silently down the other form (the fast eager form under a transform,
or the reference form in eager code)."""

from __future__ import annotations

import importlib

import pytest
import torch

from hypgeo import _tracing
from hypgeo._tracing import plain_autograd


def _resolve(path: str):
    """The object at the dotted ``path`` (a module, then attributes)."""
    parts = path.split(".")
    obj = importlib.import_module(parts[0])
    for part in parts[1:]:
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("path", _tracing._PRIVATE_HOOKS)
def test_every_private_hook_exists(path):
    try:
        _resolve(path)
    except (ImportError, AttributeError) as e:
        pytest.fail(f"torch {torch.__version__} has no {path}, which hypgeo._tracing.plain_autograd reads: {e}")


def test_the_functorch_hook_reports_a_transform_on_this_thread():
    peek = _resolve("torch._C._functorch.peek_interpreter_stack")
    seen = []

    def probe(t):
        seen.append((peek() is not None, plain_autograd(t)))
        return t.sum()

    assert peek() is None and not plain_autograd(torch.ones(2))
    torch.func.vmap(probe)(torch.ones(2, 3))
    torch.func.grad(probe)(torch.ones(3))
    assert seen == [(True, True), (True, True)], f"torch {torch.__version__}: the functorch hook changed: {seen}"


def test_the_fake_and_proxy_mode_hooks_report_their_modes():
    from torch._subclasses.fake_tensor import FakeTensorMode
    from torch.fx.experimental.proxy_tensor import make_fx

    get_mode = _resolve("torch._C._get_dispatch_mode")
    fake, proxy = _resolve("torch._C._TorchDispatchModeKey.FAKE"), _resolve("torch._C._TorchDispatchModeKey.PROXY")
    assert get_mode(fake) is None and get_mode(proxy) is None and not _tracing._traced_on_this_thread()
    with FakeTensorMode():
        assert get_mode(fake) is not None, f"torch {torch.__version__}: the fake-mode hook changed"
        assert _tracing._traced_on_this_thread()
    seen = []

    def probe(t):
        seen.append((get_mode(proxy) is not None, _tracing._traced_on_this_thread()))
        return t * 2

    make_fx(probe)(torch.ones(2))
    assert seen == [(True, True)], f"torch {torch.__version__}: the proxy-mode hook changed: {seen}"


def test_the_tracing_context_hook_reports_a_context():
    from torch._guards import TracingContext, tracing

    try_get = _resolve("torch._guards.TracingContext.try_get")
    assert try_get() is None
    with tracing(TracingContext(None)):
        assert try_get() is not None, f"torch {torch.__version__}: the tracing-context hook changed"
        assert _tracing._traced_on_this_thread()
    assert try_get() is None

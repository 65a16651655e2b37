"""No cross-thread state (issue 33, item 4): whether an op takes the fast eager form or the reference form
depends only on the calling thread's own state and on its inputs.

Old code: ``plain_autograd`` read torch's process-wide forward-AD level, so while any thread was inside
``forward_ad.dual_level()`` every thread's eager ops switched to the reference form: ``x (+) 0 == x`` stopped being
exact and gradients moved (by up to 0.125 at radius 14-15)."""

from __future__ import annotations

import threading

import torch
import torch.autograd.forward_ad as fwAD

import hypgeo.poincare as P
from hypgeo._tracing import plain_autograd

F32 = torch.float32


def _inputs():
    g = torch.Generator().manual_seed(0)
    d = torch.randn(64, 8, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=-1, keepdim=True)
    r = torch.linspace(0.5, 15.0, 64, dtype=torch.float64).unsqueeze(-1)
    x = (torch.tanh(r / 2) * d).to(F32)
    y = (torch.tanh(r.flip(0) / 2) * torch.roll(d, 1, 0)).to(F32)
    return x, y


def _results():
    """Values and gradients of a few eager ops (the fast form), as plain tensors."""
    x, y = _inputs()
    x.requires_grad_(True)
    y.requires_grad_(True)
    outs = {
        "add0": P.mobius_add(x, torch.zeros_like(x)),
        "add": P.mobius_add(x, y),
        "expmap": P.expmap(x, y),
        "expmap0": P.expmap0(y * 30),
        "logmap0": P.logmap0(x),
        "dist": P.dist(x, y),
    }
    total = sum(o.sum() for o in outs.values())
    gx, gy = torch.autograd.grad(total, (x, y))
    res = {k: v.detach().clone() for k, v in outs.items()}
    res["gx"], res["gy"] = gx, gy
    return res


def _run_beside(context_factory):
    """``_results()`` in this thread while another thread holds ``context_factory()`` open."""
    entered, release = threading.Event(), threading.Event()
    errors = []

    def hold():
        try:
            with context_factory():
                entered.set()
                release.wait(30)
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)
            entered.set()

    t = threading.Thread(target=hold)
    t.start()
    try:
        assert entered.wait(30)
        return _results()
    finally:
        release.set()
        t.join()
        assert not errors, errors


def _assert_bit_identical(a, b):
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_another_threads_dual_level_leaves_this_threads_results_bit_identical():
    alone = _results()
    x, _ = _inputs()
    assert torch.equal(alone["add0"], x)  # the fast form's exact identity
    beside = _run_beside(fwAD.dual_level)
    _assert_bit_identical(alone, beside)


def test_a_dual_level_on_this_thread_moves_only_dual_inputs_to_the_reference_form():
    x, y = _inputs()
    with fwAD.dual_level():
        assert not plain_autograd(x, y)
        xd = fwAD.make_dual(x, torch.ones_like(x))
        assert plain_autograd(xd, y)
        out, tangent = fwAD.unpack_dual(P.mobius_add(xd, y))
    torch.testing.assert_close(out, P.mobius_add(x, y), rtol=1e-6, atol=1e-6)
    assert tangent is not None and bool(torch.isfinite(tangent).all())


def test_another_threads_compile_session_leaves_this_threads_results_bit_identical():
    """torch holds ``torch.compiler.is_compiling()`` True process-wide for a whole compile session."""
    session = getattr(torch.compiler, "_compile_session_context", None)
    if session is None:  # pragma: no cover - another torch release
        return
    alone = _results()
    beside = _run_beside(session)
    _assert_bit_identical(alone, beside)

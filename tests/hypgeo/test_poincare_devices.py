"""Every hypgeo.poincare op on the meta device and in 16-bit dtypes on CPU; a tensor curvature on another device
is checked without reading its values on the host; the chunked float64 norm (a CPU cache trick) is CPU-only.

Old code: a tensor c on meta raised (its value was read with .item()/bool), cdist had no 16-bit kernel, every op
read a tensor c's values on the host (one device synchronisation per op on a GPU), and the float64 norm of a
262,144 x 64 tensor ran as 512 chunk kernels on any device.
"""

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import hypgeo._numerics as N
from hypgeo import poincare as P
from hypgeo._norms import eager_norm64
from tests.hypgeo.cases import CASES

F64 = torch.float64


def _c_for(name, c_shape, device):
    c = torch.full(c_shape, 0.8, dtype=F64, device=device)
    if name in ("cdist", "attention_midpoint") and c_shape:
        c = c.unsqueeze(-1)[:1]  # (..., 1, 1)
    return c


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("c", ["float", (), (3, 1)])
def test_every_op_runs_on_meta(name, c):
    fn, tensors = CASES[name]
    cc = 0.8 if c == "float" else _c_for(name, c, "meta").requires_grad_(True)
    args = tuple(t.to("meta", torch.float32).requires_grad_(True) for t in tensors)
    out = fn(*args, cc)
    ref = fn(*(t.float() for t in tensors), 0.8 if c == "float" else _c_for(name, c, "cpu"))
    assert out.device.type == "meta" and out.shape == ref.shape and out.dtype == ref.dtype
    grads = torch.autograd.grad(out.sum(), args + ((cc,) if c != "float" else ()))
    assert all(g.device.type == "meta" and g.shape == a.shape for g, a in zip(grads, args))


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_every_op_runs_in_16_bit_on_cpu(name, dtype):
    """Forward and backward in the 16-bit dtype: the result keeps the dtype, is finite and agrees with the float64
    evaluation of the same (rounded) inputs to the dtype's precision."""
    fn, tensors = CASES[name]
    args = tuple(t.to(dtype).requires_grad_(True) for t in tensors)
    out = fn(*args, 0.8)
    assert out.dtype == dtype and torch.isfinite(out).all()
    ref = fn(*(a.detach().double() for a in args), 0.8)
    tol = 8 * torch.finfo(dtype).eps * max(1.0, ref.abs().max().item())
    torch.testing.assert_close(out.double(), ref, rtol=0, atol=tol)
    grads = torch.autograd.grad(out.float().sum(), args)
    assert all(g.dtype == dtype and torch.isfinite(g).all() for g in grads)


class _Ops(TorchDispatchMode):
    """Records the aten ops dispatched inside."""

    def __init__(self):
        super().__init__()
        self.names = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.names.append(str(func.overloadpacket))
        return func(*args, **(kwargs or {}))


def _host_reads(names):
    return sum(n in ("aten._local_scalar_dense", "aten.is_nonzero", "aten.item") for n in names)


@pytest.mark.parametrize("name", ["dist", "expmap0", "logmap0", "gyration", "inner", "conformal_factor", "cdist"])
def test_tensor_c_off_cpu_is_checked_without_a_host_read(name, monkeypatch):
    """Where reading a tensor costs a device synchronisation (every device but the CPU; simulated here by
    declaring CPU reads costly), a tensor c adds no host read to an op: its check is queued with
    torch._assert_async, which then rejects a bad c (on a GPU at the next synchronisation)."""
    fn, tensors = CASES[name]
    args = tuple(t.clone() for t in tensors)
    with _Ops() as floats:
        fn(*args, 0.8)
    monkeypatch.setattr(N, "_host_reads_are_free", lambda t: False)
    with _Ops() as tensor_c:
        fn(*args, _c_for(name, (), "cpu"))
    assert _host_reads(tensor_c.names) == _host_reads(floats.names)
    assert "aten._assert_async" in tensor_c.names
    with pytest.raises(RuntimeError, match="curvature c must be finite and > 0"):
        fn(*args, torch.tensor(-1.0, dtype=F64))


def test_chunked_norm_is_cpu_only():
    """The float64 norm of a large contiguous tensor is taken in cache-sized chunks on CPU, in one call elsewhere."""
    for device, expect_one in (("cpu", False), ("meta", True)):
        x = torch.empty(262_144, 64, device=device)
        with _Ops() as ops:
            eager_norm64(x, -1)
        calls = sum(n == "aten.linalg_vector_norm" for n in ops.names)
        assert (calls == 1) == expect_one, (device, calls)


def test_invalid_tensor_c_on_meta_is_not_checked():
    """On meta there are no values to check: the op runs (documented: an invalid c gives NaN where values exist)."""
    x = torch.empty(3, 4, device="meta")
    assert P.dist0(x, c=torch.tensor(-1.0, device="meta")).shape == (3,)

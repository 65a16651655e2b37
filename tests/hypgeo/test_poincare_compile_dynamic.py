"""torch.compile(fullgraph=True, dynamic=True) of every hypgeo.poincare op and hypgeo.nn layer, with a float and
with a tensor curvature: one graph, no graph break, and no recompilation when the batch size (or the float c)
changes, forward and backward (torch._dynamo's counters; the old ops broke the graph at ``math.isfinite(c)``
for a symbolic float c).

Graph breaks, guards and recompilations are Dynamo's, so the suite captures with the "eager" backend (no
AOTAutograd tracing, six to fifteen times faster here; test_poincare_compile.py traces every op's backward with
"aot_eager"); set HYPGEO_DYNAMIC_BACKEND=aot_eager or inductor to run the backends too.
"""

import os

import pytest
import torch
from torch._dynamo.testing import CompileCounterWithBackend
from torch._dynamo.utils import counters

from tests.hypgeo.cases import CASES
from tests.hypgeo.nn.layer_cases import LAYERS, make_layer, node_points

BACKEND = os.environ.get("HYPGEO_DYNAMIC_BACKEND", "eager")
BATCHES = (6, 7, 9)  # sizes no other axis of the inputs has (Dynamo would guard on the equality)


def _batched(tensors, b):
    """The op's inputs with a new leading batch axis of size ``b`` (rows scaled a little, so no two are equal);
    1-d inputs (a vector broadcast against all rows, e.g. mobius_pointwise_mul's ``w``) stay as they are."""
    scale = torch.linspace(0.9, 1.0, b, dtype=torch.float64)
    return tuple(
        (t.unsqueeze(0) * scale.reshape(-1, *[1] * t.dim())).clone() if t.dim() >= 2 else t.clone() for t in tensors
    )


def _run_compiled(compiled, cnt, make_args):
    """Call ``compiled`` forward and backward for every batch size; return the last output and gradients, and the
    number of compilations after the first call and after all of them. (A first compilation may be counted twice
    when Dynamo restarts its analysis to specialise a float: not a recompilation.)"""
    counts = []
    for b in BATCHES:
        args, c = make_args(b)
        leaves = [a for a in args if isinstance(a, torch.Tensor) and a.requires_grad]
        out = compiled(*args, c)
        grads = torch.autograd.grad(out.square().sum(), leaves)
        counts.append(cnt.frame_count)
    return out, grads, counts


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("c_kind", ["float", "tensor"])
def test_op_compiles_once_for_every_batch_size(name, c_kind):
    fn, tensors = CASES[name]
    torch._dynamo.reset()
    counters.clear()
    cnt = CompileCounterWithBackend(BACKEND)
    compiled = torch.compile(fn, backend=cnt, fullgraph=True, dynamic=True)

    def make_args(b):
        args = tuple(t.requires_grad_(True) for t in _batched(tensors, b))
        c_value = 1.5 - 0.05 * b  # a new c with each batch size; <= 1.5 keeps the points (made for 1.5) inside
        return args, (c_value if c_kind == "float" else torch.tensor(c_value, dtype=torch.float64))

    out, grads, counts = _run_compiled(compiled, cnt, make_args)
    assert counts[-1] == counts[0], f"{name}: compilations after each batch size {BATCHES}: {counts}"
    assert not counters["graph_break"], dict(counters["graph_break"])
    args, c = make_args(BATCHES[-1])
    ref = fn(*args, c)
    torch.testing.assert_close(out, ref)
    ref_grads = torch.autograd.grad(ref.square().sum(), [a for a in args if a.requires_grad])
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r)


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_layer_compiles_once_for_every_batch_size(name):
    layer = make_layer(name)
    torch._dynamo.reset()
    counters.clear()
    cnt = CompileCounterWithBackend(BACKEND)
    compiled = torch.compile(layer, backend=cnt, fullgraph=True, dynamic=True)
    counts = []
    for b in BATCHES:
        x = node_points(b, seed=b).requires_grad_(True)
        out = compiled(x)
        grads = torch.autograd.grad(out.square().sum(), [x, *layer.parameters()])
        counts.append(cnt.frame_count)
    assert counts[-1] == counts[0], f"{name}: compilations after each batch size {BATCHES}: {counts}"
    assert not counters["graph_break"], dict(counters["graph_break"])
    ref = layer(x)
    torch.testing.assert_close(out, ref)
    for g, r in zip(grads, torch.autograd.grad(ref.square().sum(), [x, *layer.parameters()])):
        torch.testing.assert_close(g, r)

"""Every hypgeo.poincare op runs under torch.compile(fullgraph=True) without a graph break, forward and backward.

The suite compiles with the "aot_eager" backend (Dynamo capture and AOTAutograd tracing of the backward, both of
which fail on a graph break under fullgraph=True) to keep the run short; set HYPGEO_COMPILE_BACKEND=inductor to
check code generation too.
"""

import os

import torch

from hypgeo import poincare as P
from tests.hypgeo.test_poincare_gradients import CASES

BACKEND = os.environ.get("HYPGEO_COMPILE_BACKEND", "aot_eager")


def test_every_op_compiles_with_fullgraph_and_matches_eager():
    failures = {}
    for name, (fn, tensors) in sorted(CASES.items()):
        torch._dynamo.reset()
        for c in (1.5, torch.tensor(1.5, dtype=torch.float64)):
            args = tuple(t.clone().requires_grad_(True) for t in tensors)
            compiled = torch.compile(fn, fullgraph=True, backend=BACKEND)
            try:
                out = compiled(*args, c)
                grads = torch.autograd.grad(out.sum(), args)
            except Exception as exc:  # collect all failures, report them together
                failures[f"{name} (c={type(c).__name__})"] = f"{type(exc).__name__}: {str(exc)[:300]}"
                continue
            ref_args = tuple(t.clone().requires_grad_(True) for t in tensors)
            ref = fn(*ref_args, c)
            ref_grads = torch.autograd.grad(ref.sum(), ref_args)
            torch.testing.assert_close(out, ref)
            for g, rg in zip(grads, ref_grads):
                torch.testing.assert_close(g, rg)
    assert not failures, failures
    assert set(P.__all__) <= {k.split("_near")[0] for k in CASES}

"""Shared checks of the transformer-kit tests (test_poincare_linear, test_norm, test_transformer): points up to a
given hyperbolic radius, the ball-membership contract, gradients reaching every parameter, compiled == eager."""

from __future__ import annotations

import copy
import math

import torch

from hypgeo import poincare
from hypgeo._limits import boundary_margin
from tests.hypgeo.strategies import ball_points, directions


def far_points(shape: tuple[int, ...], max_r: float, *, seed: int = 0, c: float = 1.0, dtype=torch.float32):
    """Points of ``shape`` at hyperbolic radii uniform in ``[0, max_r]``, a quarter of the rows exactly at ``max_r``
    (rounded to ``dtype``, then moved inside its default boundary by ``poincare.project``)."""
    g = torch.Generator().manual_seed(seed)
    r = torch.rand(*shape[:-1], 1, generator=g, dtype=torch.float64) * max_r
    r = torch.where(torch.rand(r.shape, generator=g, dtype=torch.float64) < 0.25, max_r, r)
    return poincare.project(ball_points(r, directions(shape, seed + 1, dtype), c), c=c)


def assert_inside(y: torch.Tensor, c: float = 1.0) -> None:
    """Every row finite and within the default boundary ``sqrt(c)|y| <= 1 - eps(dtype)`` (float64 norm of the
    rounded values, as ``poincare.project`` measures)."""
    assert torch.isfinite(y).all(), "non-finite output"
    n = math.sqrt(c) * torch.linalg.vector_norm(y.detach().double(), dim=-1)
    assert float(n.max()) <= 1.0 - boundary_margin(y.dtype), float(n.max())


def assert_grads_reach_every_parameter(module: torch.nn.Module) -> None:
    """After a backward: every parameter has a finite gradient that is not all zero."""
    for name, p in module.named_parameters():
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), f"{name} has a non-finite gradient"
        assert p.grad.abs().sum() > 0, f"{name} has an all-zero gradient"


def assert_compiles_fullgraph(module: torch.nn.Module, *args) -> None:
    """``torch.compile(fullgraph=True, backend="aot_eager")`` runs without a graph break and matches eager (on a
    copy, so that buffers updated in training mode start equal)."""
    eager = copy.deepcopy(module)
    compiled = torch.compile(module, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(*args), eager(*args))

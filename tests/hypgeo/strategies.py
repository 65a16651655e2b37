"""Hypothesis strategies for Poincare-ball tests, shared by the hypgeo test modules.

Hypothesis draws the *description* of a sample (seed, batch shape, dimension, curvature, hyperbolic radii);
torch turns it into tensors. That keeps examples fast and shrinkable while covering points near the origin and
near the dtype's boundary, dims 1-64, batch shapes and curvatures.

Use ``data.draw(points(...))`` etc. inside ``@given(data=st.data())`` or compose them with ``st.builds``.
"""

from __future__ import annotations

import math

import torch
from hypothesis import strategies as st

from hypgeo._limits import max_radius

#: curvature magnitudes for identities (moderate) and for NaN/Inf-freedom (the full supported range)
CURVATURES = st.floats(min_value=1e-3, max_value=1e2)
ALL_CURVATURES = st.floats(min_value=1e-6, max_value=1e3)

dims = st.integers(min_value=1, max_value=64)
batch_shapes = st.lists(st.integers(min_value=1, max_value=4), min_size=0, max_size=2).map(tuple)
seeds = st.integers(min_value=0, max_value=2**31 - 1)


def directions(shape: tuple[int, ...], seed: int, dtype: torch.dtype) -> torch.Tensor:
    """Uniform random unit vectors of shape ``(..., D)`` (the last axis is the vector)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(*shape, generator=g, dtype=torch.float64)
    return (u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp_min(1e-300)).to(dtype)


def ball_points(radii: torch.Tensor, u: torch.Tensor, c: float) -> torch.Tensor:
    """Points at hyperbolic distances ``radii: (..., 1)`` from the origin along unit vectors ``u: (..., D)``:
    ``tanh(sqrt(c) r / 2) / sqrt(c) * u``, the norm computed in float64 then cast."""
    sc = math.sqrt(c)
    n = torch.tanh(sc * radii.to(torch.float64) / 2) / sc
    return (u.to(torch.float64) * n).to(u.dtype)


@st.composite
def points(
    draw,
    shape: tuple[int, ...],
    c: float,
    dtype: torch.dtype = torch.float64,
    near: str = "any",
    max_r: float | None = None,
) -> torch.Tensor:
    """Points of shape ``shape`` (last axis = vector) in the ball of curvature ``-c``.

    ``near``: ``"origin"`` (hyperbolic radius <= 1e-3 .. 1), ``"boundary"`` (within 1.5 of ``max_r``),
    ``"any"`` (a mixture, row by row). ``max_r`` defaults to the dtype's boundary radius, minus a margin.
    """
    seed = draw(seeds)
    top = max_radius(c, dtype) * math.sqrt(c) - 0.05 if max_r is None else max_r * math.sqrt(c)
    g = torch.Generator().manual_seed(seed + 1)
    rows = shape[:-1] + (1,)
    u = torch.rand(*rows, generator=g, dtype=torch.float64)
    if near == "origin":
        scale = draw(st.sampled_from([1e-3, 1e-1, 1.0]))
        r = u * scale
    elif near == "boundary":
        r = top - 1.5 * u
    else:
        mix = torch.rand(*rows, generator=g, dtype=torch.float64)
        r = torch.where(mix < 0.3, top - 1.5 * u, torch.where(mix < 0.5, u * 1e-2, u * top))
    r = r.clamp_min(0.0) / math.sqrt(c)  # sqrt(c)-scaled radius -> radius
    return ball_points(r, directions(shape, seed, dtype), c)


@st.composite
def tangents(draw, shape: tuple[int, ...], dtype: torch.dtype = torch.float64, lo: float = -3.0, hi: float = 1.0):
    """Tangent vectors of shape ``shape`` with norms ``10**U(lo, hi)`` row by row."""
    seed = draw(seeds)
    g = torch.Generator().manual_seed(seed + 2)
    rows = shape[:-1] + (1,)
    e = lo + (hi - lo) * torch.rand(*rows, generator=g, dtype=torch.float64)
    return (directions(shape, seed + 3, torch.float64) * 10.0**e).to(dtype)


@st.composite
def shapes(draw, max_dim: int = 64) -> tuple[int, ...]:
    """A batch shape followed by a vector dimension 1..max_dim."""
    return draw(batch_shapes) + (draw(st.integers(min_value=1, max_value=max_dim)),)

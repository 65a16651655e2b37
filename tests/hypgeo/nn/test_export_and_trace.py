"""hypgeo under torch.export (the supported route to a graph, strict and non-strict, with a dynamic batch size)
and torch.jit.trace (works: traced and transformed programs take the ops' plain-autograd form, which has no
data-dependent branches, so a trace replays correctly on other batch sizes and radii). Old code: jit.trace
failed with a misleading "vector dimension differs: x: (tensor(3), tensor(4))"."""

import warnings

import pytest
import torch
from torch.export import Dim

from hypgeo import poincare as P
from hypgeo.nn import DualSpaceAttention, HypMLR, MobiusLinear, ToPoincare


class _Model(torch.nn.Module):
    """Euclidean features -> ball (learnable c) -> geodesic dual-space attention -> Mobius linear -> gyroplane MLR."""

    def __init__(self):
        super().__init__()
        self.to_ball = ToPoincare(0.5, learnable_c=True, clip_r=2.0)
        self.attention = DualSpaceAttention(8, 2, hyperbolic="geodesic")
        self.linear = MobiusLinear(8, 3, c=0.5)
        self.mlr = HypMLR(3, 2, c=0.5)

    def forward(self, x):
        return self.mlr(self.linear(self.attention(self.to_ball(x))))


class _Ops(torch.nn.Module):
    """The row-wise ops with a tensor curvature input."""

    def forward(self, x, y, c):
        out = P.mobius_add(x, y, c=c) + P.logmap(x, y, c=c) + P.expmap(x, y, c=c) + P.project(x * 3, c=c)
        out = out + P.expmap0(y, c=c) + P.logmap0(x, c=c) + P.mobius_scalar_mul(0.7, x, c=c)
        return out.sum(-1) + P.dist(x, y, c=c) + P.dist0(x, c=c) + P.cdist(x, y, c=c).sum(-1)


def _inputs(batch, scale=1.0, seed=0):
    return torch.randn(batch, 5, 8, generator=torch.Generator().manual_seed(seed)) * scale


@pytest.mark.parametrize("strict", [False, True])
def test_export_with_a_dynamic_batch_matches_eager(strict):
    torch.manual_seed(0)
    model = _Model()
    ep = torch.export.export(model, (_inputs(4),), dynamic_shapes={"x": {0: Dim("batch")}}, strict=strict)
    for batch, scale in ((7, 3.0), (2, 0.1)):
        x = _inputs(batch, scale, seed=batch)
        torch.testing.assert_close(ep.module()(x), model(x), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("strict", [False, True])
def test_export_of_the_ops_with_a_tensor_curvature(strict):
    x, y = P.expmap0(_inputs(4)[:, 0]) * 0.5, P.expmap0(_inputs(4, seed=1)[:, 0]) * 0.5
    c = torch.tensor(0.8, dtype=torch.float64)
    ep = torch.export.export(_Ops(), (x, y, c), dynamic_shapes=({0: Dim("n")}, {0: Dim("n")}, None), strict=strict)
    x2, y2 = P.expmap0(_inputs(6, seed=2)[:, 0]), P.expmap0(_inputs(6, seed=3)[:, 0])
    c2 = torch.tensor(1.3, dtype=torch.float64)
    torch.testing.assert_close(ep.module()(x2, y2, c2), _Ops()(x2, y2, c2), rtol=1e-5, atol=1e-5)


def test_jit_trace_replays_on_other_batches_and_radii():
    torch.manual_seed(0)
    model = _Model()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        traced = torch.jit.trace(model, _inputs(4))
    ours = [w for w in caught if issubclass(w.category, torch.jit.TracerWarning) and "hypgeo" in w.filename]
    assert not ours, [str(w.message) for w in ours]
    for batch, scale in ((7, 3.0), (2, 0.1), (3, 50.0)):
        x = _inputs(batch, scale, seed=batch)
        torch.testing.assert_close(traced(x), model(x), rtol=1e-5, atol=1e-6)

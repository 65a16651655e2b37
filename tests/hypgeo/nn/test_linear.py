"""MobiusLinear and HypMLR: HNN formulas, ball membership, learning a separable hyperbolic dataset, errors."""

import math

import pytest
import torch

from hypgeo import poincare
from hypgeo.nn import HypMLR, MobiusLinear


def _ball_points(n=32, d=4, c=1.0, seed=0, dtype=torch.float64, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    return poincare.expmap0(scale * torch.randn(n, d, generator=g, dtype=dtype), c=c)


@pytest.mark.parametrize("c", [0.5, 1.0])
def test_mobius_linear_is_exp_of_linear_of_log_plus_mobius_bias(c):
    layer = MobiusLinear(4, 3, c=c).double()
    with torch.no_grad():
        layer.bias.normal_(0, 0.3)
    x = _ball_points(c=c)
    mx = poincare.expmap0(poincare.logmap0(x, c=c) @ layer.weight.T, c=c)
    ref = poincare.mobius_add(mx, poincare.expmap0(layer.bias, c=c), c=c)
    torch.testing.assert_close(layer(x), ref)
    assert (torch.linalg.vector_norm(layer(x), dim=-1) < 1 / math.sqrt(c)).all()


def test_mobius_linear_without_bias_and_batch_shapes():
    layer = MobiusLinear(4, 6, c=1.0, bias=False)
    x = _ball_points(dtype=torch.float32).view(2, 16, 4)
    y = layer(x)
    assert y.shape == (2, 16, 6)
    assert layer.bias is None


def test_mobius_linear_gradients_reach_every_parameter():
    layer = MobiusLinear(4, 3, c=1.0)
    layer(_ball_points(dtype=torch.float32)).pow(2).sum().backward()
    for name, p in layer.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name


def test_hyp_mlr_logits_match_the_hnn_formula():
    c = 0.7
    layer = HypMLR(4, 3, c=c).double()
    with torch.no_grad():
        layer.offset.normal_(0, 0.4)
    x = _ball_points(c=c, scale=0.8)
    logits = layer(x)
    assert logits.shape == (32, 3)
    p = poincare.expmap0(layer.offset, c=c)
    a = poincare.transp0(p, layer.normal, c=c)
    for k in range(3):
        z = poincare.mobius_add(-p[k], x, c=c)
        lam = 2 / (1 - c * p[k].square().sum())
        arg = 2 * math.sqrt(c) * (z @ a[k]) / ((1 - c * z.square().sum(-1)) * a[k].norm())
        ref = lam * a[k].norm() / math.sqrt(c) * torch.asinh(arg)
        torch.testing.assert_close(logits[:, k], ref)


def test_hyp_mlr_learns_a_separable_hyperbolic_dataset():
    torch.manual_seed(0)
    c = 1.0
    # Two clusters on either side of a gyroplane through a point off the origin.
    centre = poincare.expmap0(torch.tensor([0.3, 0.2]), c=c)
    g = torch.Generator().manual_seed(1)
    offsets = torch.randn(200, 2, generator=g) * 0.35
    labels = (offsets[:, 0] > 0).long()
    offsets[:, 0] += torch.where(labels == 1, 0.25, -0.25)
    x = poincare.mobius_add(centre.expand(200, 2), poincare.expmap0(offsets, c=c), c=c)
    model = HypMLR(2, 2, c=c)
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    for _ in range(150):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(model(x), labels)
        loss.backward()
        opt.step()
    accuracy = (model(x).argmax(-1) == labels).float().mean()
    assert accuracy >= 0.97, accuracy
    assert loss < 0.2, loss


def test_hyp_mlr_gradients_reach_every_parameter():
    layer = HypMLR(4, 3, c=1.0)
    torch.nn.functional.cross_entropy(layer(_ball_points(dtype=torch.float32)), torch.arange(32) % 3).backward()
    for name, p in layer.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and torch.count_nonzero(p.grad) > 0, name


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: MobiusLinear(0, 3), "in_features must be a positive int"),
        (lambda: MobiusLinear(3, -1), "out_features must be a positive int"),
        (lambda: MobiusLinear(3, 3, c=0.0), "curvature c"),
        (lambda: HypMLR(3, 0), "n_classes must be a positive int"),
        (lambda: HypMLR(3, 2, c=-1.0), "curvature c"),
    ],
)
def test_bad_arguments_raise(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_wrong_input_width_raises():
    with pytest.raises(ValueError, match=r"expected ball points of shape \(\.\.\., 4\)"):
        MobiusLinear(4, 3)(torch.zeros(5, 3))
    with pytest.raises(ValueError, match=r"expected ball points of shape \(\.\.\., 4\)"):
        HypMLR(4, 3)(torch.zeros(5, 3))


@pytest.mark.parametrize("make", [lambda: MobiusLinear(4, 3, c=0.5), lambda: HypMLR(4, 3, c=0.5)])
def test_compiles_fullgraph(make):
    layer = make()
    x = _ball_points(n=6, dtype=torch.float32)
    compiled = torch.compile(layer, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(x), layer(x))

"""The transformer kit on the hyperboloid: LorentzMultiheadAttention (HyboNet), LorentzResidual
(LResNet), LorentzFeedForward, LorentzTransformerLayer and LorentzTransformer."""

import copy
import math

import pytest
import torch

from hypgeo import lorentz
from hypgeo.nn.lorentz_transformer import (
    LorentzFeedForward,
    LorentzMultiheadAttention,
    LorentzResidual,
    LorentzTransformer,
    LorentzTransformerLayer,
)
from tests.hypgeo.nn.ball_kit import assert_grads_reach_every_parameter
from tests.hypgeo.nn.lorentz_kit import assert_on_sheet, far_lorentz, tangent_error

B, N, D, H = 2, 5, 8, 2
BF16 = torch.finfo(torch.bfloat16).eps
F32 = torch.finfo(torch.float32).eps


def _mask():
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, 3:] = False
    mask[1, 1] = False
    return mask


def _seeded(make, dtype=torch.float64, seed=0):
    torch.manual_seed(seed)
    module = make().to(dtype)
    with torch.no_grad():  # offsets and time columns away from zero, so that the tests see them
        for name, p in module.named_parameters():
            if name.endswith("bias"):
                p.normal_(0, 0.2)
            if name.endswith("weight"):
                p[:, 0].normal_(0, 0.1)
    return module


MODULES = {
    "attention": lambda c=1.0: LorentzMultiheadAttention(D, H, c=c),
    "layer": lambda c=1.0: LorentzTransformerLayer(D, H, c=c, ffn_dim=12),
    "transformer": lambda c=1.0: LorentzTransformer(D, 2, H, c=c, ffn_dim=12),
    "transformer_learnable_residual": lambda c=1.0: LorentzTransformer(D, 2, H, c=c, ffn_dim=12,
                                                                        learnable_residual=True),
    # batch statistics over the real tokens (training) and the running ones (eval)
    "layer_batch_norm": lambda c=1.0: LorentzTransformerLayer(D, H, c=c, ffn_dim=12, norm="batch"),
    "layer_batch_norm_eval": lambda c=1.0: LorentzTransformerLayer(D, H, c=c, ffn_dim=12, norm="batch").eval(),
}


def _naive_centroid(v, w, c):
    """Law et al.'s formula written out in float64: s / (sqrt(c) sqrt(-<s, s>_L))."""
    s = w @ v
    return s / (math.sqrt(c) * torch.sqrt(-lorentz.lorentz_inner(s, s, keepdim=True)))


def _explicit_attention(layer, x, c):
    """The layer's formula one batch element, head and query at a time (float64, written-out centroid)."""
    d = D // H
    outs = []
    for b in range(x.shape[0]):
        q, k, v = (f(x[b]) for f in (layer.q, layer.k, layer.v))
        heads = []
        for h in range(H):
            qh, kh, vh = (lorentz.from_space(t[:, 1 + h * d:1 + (h + 1) * d], c=c) for t in (q, k, v))
            rows = []
            for i in range(x.shape[1]):
                sq = -2.0 / c - 2.0 * lorentz.lorentz_inner(qh[i], kh)
                alpha = torch.softmax(-torch.exp(layer.log_tau) / math.sqrt(d) * sq, dim=0)
                rows.append(_naive_centroid(vh, alpha[None], c)[0])
            heads.append(torch.stack(rows)[:, 1:])
        outs.append(layer.out(lorentz.from_space(torch.cat(heads, dim=-1), c=c)))
    return torch.stack(outs)


@pytest.mark.parametrize("c", [0.5, 1.0])
def test_attention_matches_its_formula(c):
    layer = _seeded(lambda: LorentzMultiheadAttention(D, H, c=c))
    with torch.no_grad():
        layer.log_tau.fill_(0.4)
    x = far_lorentz((B, N, D + 1), 2.0, c=c, dtype=torch.float64)
    torch.testing.assert_close(layer(x), _explicit_attention(layer, x, c), rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_shapes_and_outputs_on_the_sheet(name):
    for dtype in (torch.float32, torch.float64):
        for c in (0.5, 1.0):
            module = _seeded(lambda: MODULES[name](c), dtype)
            for mask in (None, _mask()):
                y = module(far_lorentz((B, N, D + 1), 6.0, c=c, dtype=dtype), mask)
                assert y.shape == (B, N, D + 1) and y.dtype == dtype
                assert_on_sheet(y, c)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_permutation_equivariance_over_nodes(name):
    module = _seeded(MODULES[name])
    x = far_lorentz((B, N, D + 1), 5.0, dtype=torch.float64)
    perm = torch.tensor([3, 0, 4, 1, 2])
    mask = _mask()
    torch.testing.assert_close(module(x[:, perm], mask[:, perm]), module(x, mask)[:, perm], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(module(x[:, perm]), module(x)[:, perm], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_padded_nodes_change_nothing_and_output_the_origin(name):
    module = _seeded(MODULES[name])
    mask = _mask()
    x = far_lorentz((B, N, D + 1), 5.0, dtype=torch.float64)
    other = x.clone()
    other[~mask] = far_lorentz((int((~mask).sum()), D + 1), 9.0, seed=11, dtype=torch.float64)
    y, y_other = module(x, mask), module(other, mask)
    torch.testing.assert_close(y_other[mask], y[mask], rtol=0, atol=0)
    origin = lorentz.from_space(torch.zeros(D, dtype=torch.float64), c=1.0)
    assert bool((y[~mask] == origin).all())
    # a batch element with no real token: finite, all origin
    empty = torch.zeros(B, N, dtype=torch.bool)
    z = module(x, empty)
    assert bool((z == origin).all())


@pytest.mark.parametrize("name", sorted(MODULES))
def test_gradients_reach_every_parameter(name):
    module = _seeded(MODULES[name])
    x = far_lorentz((B, N, D + 1), 4.0, dtype=torch.float64).requires_grad_()
    lorentz.logmap0(module(x, _mask())).pow(2).sum().backward()
    assert_grads_reach_every_parameter(module)
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("name", sorted(MODULES))
def test_float32_agrees_with_float64(name):
    module = _seeded(MODULES[name])
    x = far_lorentz((B, N, D + 1), 8.0, seed=5, dtype=torch.float32)
    ref = module(x.double(), _mask())
    low = copy.deepcopy(module).float()(x, _mask())
    assert low.dtype == torch.float32
    assert tangent_error(low, ref) <= 4 * F32, tangent_error(low, ref) / F32  # measured: at most 1 eps


@pytest.mark.parametrize("name", sorted(MODULES))
@pytest.mark.parametrize("seed", [0, 1])
def test_bf16_autocast_keeps_float32_points_within_a_few_bf16_eps_of_float64_up_to_radius_15(name, seed):
    module = _seeded(MODULES[name], torch.float32, seed)
    x = far_lorentz((B, N, D + 1), 15.0, seed=seed + 2, dtype=torch.float32).requires_grad_()
    ref = copy.deepcopy(module).double()(x.detach().double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = module(x)
    assert y.dtype == torch.float32
    assert_on_sheet(y)
    low, full = tangent_error(y, ref), tangent_error(module(x.detach()), ref)
    assert low <= 4 * BF16, (low / BF16, full / BF16)
    assert low <= full + 2 * BF16, (low / BF16, full / BF16)
    for g in torch.autograd.grad(lorentz.logmap0(y).sum(), [x, *module.parameters()]):
        assert torch.isfinite(g).all()


@pytest.mark.parametrize("c", [0.5, 1.0])
def test_residual_with_equal_weights_is_the_geodesic_midpoint(c):
    x = far_lorentz((6, D + 1), 7.0, c=c, seed=1, dtype=torch.float64)
    y = far_lorentz((6, D + 1), 7.0, c=c, seed=2, dtype=torch.float64)
    z = LorentzResidual(c=c).double()(x, y)
    assert_on_sheet(z, c)
    d = lorentz.dist(x, y, c=c)
    torch.testing.assert_close(lorentz.dist(x, z, c=c), d / 2, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(lorentz.dist(z, y, c=c), d / 2, rtol=1e-10, atol=1e-12)


def test_residual_weights_follow_lresnet():
    x = far_lorentz((6, D + 1), 3.0, seed=1, dtype=torch.float64)
    y = far_lorentz((6, D + 1), 3.0, seed=2, dtype=torch.float64)
    res = LorentzResidual(weight_x=2.0, weight_y=0.5, learnable=True).double()
    wx, wy = torch.exp(res.log_w.detach())
    assert float(wx) == pytest.approx(2.0, rel=1e-7) and float(wy) == pytest.approx(0.5, rel=1e-7)
    s = wx * x + wy * y
    expected = s / torch.sqrt(-lorentz.lorentz_inner(s, s, keepdim=True))
    z = res(x, y)
    torch.testing.assert_close(z, expected, rtol=1e-12, atol=1e-12)
    lorentz.logmap0(z).pow(2).sum().backward()
    assert_grads_reach_every_parameter(res)


def test_feed_forward_is_two_linear_layers_around_the_activation():
    ffn = _seeded(lambda: LorentzFeedForward(D, 12, activation="tanh"))
    x = far_lorentz((3, D + 1), 4.0, dtype=torch.float64)
    h = ffn.fc1(x)
    torch.testing.assert_close(ffn(x), ffn.fc2(lorentz.from_space(torch.tanh(h[..., 1:]), c=1.0)), rtol=0, atol=0)
    assert_on_sheet(ffn(x))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: LorentzMultiheadAttention(8, 3), "heads=3 does not divide dim=8"),
        (lambda: LorentzMultiheadAttention(0, 1), "dim must be a positive int, got 0"),
        (lambda: LorentzMultiheadAttention(8, 2, bias="no"), "bias must be a bool, got 'no'"),
        (lambda: LorentzMultiheadAttention(8, 2, c=-2.0), "-2.0"),
        (lambda: LorentzResidual(weight_x=0.0), "weight_x must be a finite number > 0, got 0.0"),
        (lambda: LorentzResidual(learnable=1), "learnable must be a bool, got 1"),
        (lambda: LorentzFeedForward(8, activation="swish"), "unknown activation 'swish'"),
        (lambda: LorentzFeedForward(8, hidden=-1), "hidden must be a positive int, got -1"),
        (lambda: LorentzTransformerLayer(8, 2, ffn_dim=0), "ffn_dim must be a positive int, got 0"),
        (lambda: LorentzTransformerLayer(8, 2, norm="layer"), "unknown norm 'layer'"),
        (lambda: LorentzTransformerLayer(8, 2, learnable_residual="yes"), "learnable_residual must be a bool"),
        (lambda: LorentzTransformer(8, 0, 2), "depth must be a positive int, got 0"),
    ],
)
def test_bad_constructor_arguments_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("name", sorted(MODULES))
def test_bad_inputs_raise(name):
    module = MODULES[name]()
    x = far_lorentz((B, N, D + 1), 2.0)
    for bad in (x[..., 1:], x[0], torch.cat([x, x[..., :1]], -1)):
        with pytest.raises(ValueError, match=r"expected nodes of shape \(B, N, 9\)"):
            module(bad)
    with pytest.raises(ValueError, match="mask must be a bool tensor"):
        module(x, torch.ones(B, N))
    with pytest.raises(ValueError, match="mask shape"):
        module(x, torch.ones(B, N + 1, dtype=torch.bool))


def test_residual_and_feed_forward_refuse_bad_shapes():
    x = far_lorentz((3, D + 1), 2.0)
    with pytest.raises(ValueError, match=r"x of shape \(3, 9\) and fx of shape \(3, 8\) must have one shape"):
        LorentzResidual()(x, x[..., 1:])
    with pytest.raises(ValueError, match="at least 2 coordinates"):
        LorentzResidual()(x[..., :1], x[..., :1])
    with pytest.raises(ValueError, match=r"expected Lorentz points of shape \(\.\.\., 8 \+ 1\)"):
        LorentzFeedForward(D)(x[..., 1:])


def test_transformer_has_the_call_shape_of_the_poincare_transformer():
    from hypgeo.nn import PoincareTransformer

    ball = PoincareTransformer(D, 2, H, c=0.5, ffn_dim=12)
    hyp = LorentzTransformer(D, 2, H, c=0.5, ffn_dim=12)
    assert len(hyp.layers) == len(ball.layers) == 2
    x = far_lorentz((B, N, D + 1), 3.0, c=0.5)
    assert hyp(x, _mask()).shape == hyp(x).shape == (B, N, D + 1)

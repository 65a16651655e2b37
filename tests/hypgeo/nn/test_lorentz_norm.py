"""LorentzBatchNorm (Bdeir et al., ICLR 2024) on the hyperboloid."""

import copy

import pytest
import torch

from hypgeo import lorentz
from hypgeo.nn.lorentz_norm import LorentzBatchNorm
from tests.hypgeo.nn.ball_kit import assert_grads_reach_every_parameter
from tests.hypgeo.nn.lorentz_kit import assert_on_sheet, far_lorentz, tangent_error

B, N, D = 3, 5, 6
BF16 = torch.finfo(torch.bfloat16).eps
F32 = torch.finfo(torch.float32).eps


def _mask():
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, 3:] = False
    mask[2, 0] = False
    return mask


def _norm(c=1.0, dtype=torch.float64, seed=0, **kwargs):
    torch.manual_seed(seed)
    layer = LorentzBatchNorm(D, c=c, **kwargs).to(dtype)
    with torch.no_grad():
        layer.mean.normal_(0, 0.5)
        layer.scale.fill_(1.3)
    return layer


@pytest.mark.parametrize("c", [0.5, 1.0, 2.0])
def test_training_output_is_its_formula_and_on_the_sheet(c):
    layer = _norm(c)
    x = far_lorentz((B, N, D + 1), 5.0, c=c, dtype=torch.float64)
    y = layer(x)
    assert y.shape == x.shape and y.dtype == x.dtype
    assert_on_sheet(y, c)
    rows = x.reshape(-1, D + 1)
    mu = lorentz.centroid(rows, c=c)
    var = lorentz.dist(rows, mu, c=c).square().mean()
    beta = lorentz.expmap0(torch.nn.functional.pad(layer.mean, (1, 0)), c=c)
    v = lorentz.transp(mu, beta, lorentz.logmap(mu, x, c=c), c=c) * (1.3 / torch.sqrt(var + layer.eps))
    torch.testing.assert_close(y, lorentz.expmap(beta, v, c=c), rtol=1e-12, atol=1e-12)
    # the dispersion about beta is gamma^2 var / (var + eps): transport and the maps keep the distances
    d_out = lorentz.dist(y.reshape(-1, D + 1), beta, c=c)
    d_in = lorentz.dist(rows, mu, c=c)
    torch.testing.assert_close(d_out, 1.3 * d_in / torch.sqrt(var + layer.eps), rtol=1e-9, atol=1e-12)


def test_running_statistics_follow_bdeir_et_al_and_are_used_in_eval_mode():
    layer = _norm(momentum=0.25)
    origin = layer.running_mean.clone()
    x = far_lorentz((B, N, D + 1), 4.0, dtype=torch.float64)
    y_train = layer(x)
    rows = x.reshape(-1, D + 1)
    mu = lorentz.centroid(rows)
    var = lorentz.dist(rows, mu).square().mean()
    expected_mean = lorentz.centroid(torch.stack([origin, mu]), torch.tensor([0.75, 0.25], dtype=torch.float64))
    torch.testing.assert_close(layer.running_mean, expected_mean, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(layer.running_var, 0.75 + 0.25 * var, rtol=1e-14, atol=0)
    # momentum 1: the running statistics are the batch's, so eval mode repeats the training output
    full = _norm(momentum=1.0)
    y_train = full(x)
    full.eval()
    torch.testing.assert_close(full(x), y_train, rtol=1e-10, atol=1e-10)
    assert lorentz.dist(full.running_mean, mu) < 1e-12


def test_mask_excludes_padded_rows_from_the_statistics_and_outputs_the_origin():
    mask = _mask()
    x = far_lorentz((B, N, D + 1), 5.0, dtype=torch.float64)
    other = x.clone()
    other[~mask] = far_lorentz((int((~mask).sum()), D + 1), 12.0, seed=9, dtype=torch.float64)
    a, b = _norm(), _norm()
    ya, yb = a(x, mask), b(other, mask)
    torch.testing.assert_close(yb[mask], ya[mask], rtol=0, atol=0)
    torch.testing.assert_close(b.running_mean, a.running_mean, rtol=0, atol=0)
    origin = lorentz.from_space(torch.zeros(D, dtype=torch.float64))
    assert bool((ya[~mask] == origin).all())
    # the statistics of the real rows only
    ref = _norm()(x[mask])
    torch.testing.assert_close(ya[mask], ref, rtol=1e-12, atol=1e-12)


def test_gradients_reach_every_parameter():
    layer = _norm()
    x = far_lorentz((B, N, D + 1), 4.0, dtype=torch.float64).requires_grad_()
    lorentz.logmap0(layer(x, _mask())).pow(3).sum().backward()
    assert_grads_reach_every_parameter(layer)
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


@pytest.mark.parametrize("train", [True, False])
def test_float32_agrees_with_float64(train):
    layer = _norm()
    x = far_lorentz((B, N, D + 1), 10.0, seed=4, dtype=torch.float32)
    low, high = copy.deepcopy(layer).float(), copy.deepcopy(layer)
    if not train:
        high(x.double())
        low(x)
        low.eval(), high.eval()
    y, ref = low(x), high(x.double())
    assert y.dtype == torch.float32
    assert tangent_error(y, ref) <= 4 * F32, tangent_error(y, ref) / F32  # measured: at most 1 eps


@pytest.mark.parametrize("seed", [0, 1])
def test_bf16_autocast_keeps_float32_points_within_a_few_bf16_eps_of_float64_up_to_radius_15(seed):
    layer = _norm(dtype=torch.float32, seed=seed)
    x = far_lorentz((B, N, D + 1), 15.0, seed=seed + 2, dtype=torch.float32).requires_grad_()
    ref = copy.deepcopy(layer).double()(x.detach().double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = copy.deepcopy(layer)(x)
    assert y.dtype == torch.float32
    assert_on_sheet(y)
    low, full = tangent_error(y, ref), tangent_error(copy.deepcopy(layer)(x.detach()), ref)
    assert low <= 4 * BF16, (low / BF16, full / BF16)
    assert low <= full + 2 * BF16, (low / BF16, full / BF16)
    for g in torch.autograd.grad(lorentz.logmap0(y).sum(), [x]):
        assert torch.isfinite(g).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dim": 0}, "dim must be a positive int, got 0"),
        ({"dim": D, "momentum": 0.0}, r"momentum must be a number in \(0, 1\], got 0.0"),
        ({"dim": D, "momentum": 1.5}, r"momentum must be a number in \(0, 1\], got 1.5"),
        ({"dim": D, "eps": -1.0}, "eps must be a finite number > 0, got -1.0"),
        ({"dim": D, "c": 0.0}, "0.0"),
    ],
)
def test_bad_constructor_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LorentzBatchNorm(**kwargs)


def test_bad_inputs_raise():
    layer = LorentzBatchNorm(D)
    x = far_lorentz((B, N, D + 1), 2.0)
    with pytest.raises(ValueError, match=r"expected Lorentz points of shape \(\.\.\., 6 \+ 1\)"):
        layer(x[..., 1:])
    with pytest.raises(ValueError, match="mask must be a bool tensor"):
        layer(x, torch.ones(B, N))
    with pytest.raises(ValueError, match="mask shape"):
        layer(x, torch.ones(B, N + 1, dtype=torch.bool))

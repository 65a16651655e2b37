"""DualSpaceAttention: the paper's space-specific interaction, both hyperbolic forms, ablations, masks, errors."""

import copy

import pytest
import torch

from hypgeo import poincare
from hypgeo.nn import DualSpaceAttention, HyperbolicAttention, MetricAttention

B, N, C, H = 2, 6, 16, 4


def _nodes(seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, N, C, generator=g, dtype=dtype)


def _mask():
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, 4:] = False
    return mask


def _randomise(module, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return module


def _variants():
    torch.manual_seed(0)
    return [
        DualSpaceAttention(C, H),
        DualSpaceAttention(C, H, style="layernorm_relu"),
        DualSpaceAttention(C, H, hyperbolic="geodesic", metric_init="identity"),
        DualSpaceAttention(C, H, euclidean_branch=False),
        DualSpaceAttention(C, H, hyperbolic_branch=False),
        DualSpaceAttention(C, H, metric="riemannian", metric_init="identity", hyperbolic="geodesic"),
    ]


def test_ball_coordinates_form_is_weighted_sum_of_metric_attention_on_f_and_exp0_f():
    layer = _randomise(DualSpaceAttention(C, H, c=0.1, style="layernorm_relu")).double()
    x = _nodes(dtype=torch.float64)
    assert isinstance(layer.euclidean, MetricAttention) and isinstance(layer.hyperbolic, MetricAttention)
    f_h = poincare.project(poincare.expmap0(x, c=0.1), c=0.1)
    w = layer.branch_weights
    ref = w[0] * layer.euclidean(x) + w[1] * layer.hyperbolic(f_h)
    torch.testing.assert_close(layer(x), ref)


def test_geodesic_form_maps_back_with_log0():
    layer = _randomise(DualSpaceAttention(C, H, c=0.5, hyperbolic="geodesic")).double()
    x = _nodes(dtype=torch.float64)
    assert isinstance(layer.hyperbolic, HyperbolicAttention)
    w = layer.branch_weights
    hyp = poincare.logmap0(layer.hyperbolic(poincare.expmap0(x, c=0.5)), c=0.5)
    torch.testing.assert_close(layer(x), w[0] * layer.euclidean(x) + w[1] * hyp)


def test_published_defaults():
    layer = DualSpaceAttention(512, 8, style="layernorm_relu")
    assert layer.to_ball.c == 0.1
    torch.testing.assert_close(layer.branch_weights.detach(), torch.ones(2))
    for branch in (layer.euclidean, layer.hyperbolic):
        assert branch.metric_matrix.shape == (64, 64)
        assert torch.count_nonzero(branch.metric_matrix) == 0
        assert branch.style.layer_norm and branch.style.relu and not branch.style.scaled


def test_ablations_drop_a_branch():
    no_hyp = DualSpaceAttention(C, H, hyperbolic_branch=False)
    no_euc = DualSpaceAttention(C, H, euclidean_branch=False)
    assert no_hyp.hyperbolic is None and no_hyp.branch_weights.shape == (1,)
    assert no_euc.euclidean is None and no_euc.branch_weights.shape == (1,)
    x = _nodes()
    torch.testing.assert_close(no_hyp(x), no_hyp.euclidean(x))
    torch.testing.assert_close(no_euc(x), no_euc.hyperbolic(no_euc.to_ball(x)))


@pytest.mark.parametrize("layer", _variants())
def test_shapes_masks_and_padding(layer):
    x, mask = _nodes(), _mask()
    out = layer(x, mask=mask)
    assert out.shape == (B, N, C) and torch.isfinite(out).all()
    x2 = torch.where(mask[..., None], x, 100 * _nodes(seed=3))
    torch.testing.assert_close(layer(x2, mask=mask)[mask], out[mask])
    assert torch.count_nonzero(out[~mask]) == 0


@pytest.mark.parametrize("layer", _variants())
def test_gradients_reach_every_parameter(layer):
    (layer(_nodes(), mask=_mask()) ** 2).sum().backward()
    for name, p in layer.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name
        p.grad = None


@pytest.mark.parametrize("layer", _variants())
def test_permutation_equivariance(layer):
    x, mask = _nodes(), _mask()
    out = layer(x, mask=mask)
    g = torch.Generator().manual_seed(2)
    for _ in range(2):
        perm = torch.randperm(N, generator=g)
        torch.testing.assert_close(layer(x[:, perm], mask=mask[:, perm]), out[:, perm], rtol=1e-5, atol=1e-5)


def test_float64():
    layer = DualSpaceAttention(C, H, hyperbolic="geodesic").double()
    assert layer(_nodes(dtype=torch.float64), mask=_mask()).dtype == torch.float64


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(hyperbolic="lorentz"), "unknown hyperbolic branch 'lorentz'"),
        (dict(euclidean_branch=False, hyperbolic_branch=False), "leave no branch"),
        (dict(c=0.0), "curvature c"),
        (dict(metric="spd"), "unknown metric 'spd'"),
    ],
)
def test_bad_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DualSpaceAttention(C, H, **kwargs)


def test_heads_must_divide_dim():
    with pytest.raises(ValueError, match="heads=5 does not divide dim=16"):
        DualSpaceAttention(16, 5)


@pytest.mark.parametrize("hyperbolic", ["ball_coordinates", "geodesic"])
def test_compiles_fullgraph(hyperbolic):
    layer = DualSpaceAttention(8, 2, hyperbolic=hyperbolic, style="layernorm_relu")
    x = torch.randn(2, 5, 8)
    mask = torch.tensor([[True] * 5, [True, False, True, True, False]])
    compiled = torch.compile(layer, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(x, mask=mask), layer(x, mask=mask))


@pytest.mark.parametrize("hyperbolic", ["ball_coordinates", "geodesic"])
@pytest.mark.parametrize("seed", range(4))
def test_learnable_c_is_one_value_for_the_whole_branch(hyperbolic, seed):
    # Seeded, so the weights do not depend on which tests ran before in the worker. The step is small (lr 0.05):
    # a step of lr 0.5 grows the weights until the attention is so ill-conditioned that the one-ulp difference
    # between exp_0 at a float c and at a tensor c grows to O(1) in the output (seen for 1 seed in 20).
    torch.manual_seed(seed)
    layer = DualSpaceAttention(C, H, c=0.3, hyperbolic=hyperbolic, learnable_c=True).double()
    subs = [m for m in (layer.to_ball, layer.hyperbolic, layer.from_ball) if hasattr(m, "curvature")]
    assert len(subs) == (1 if hyperbolic == "ball_coordinates" else 3)
    assert all(m.curvature is layer.to_ball.curvature for m in subs)
    assert sum(1 for name, _ in layer.named_parameters() if name.endswith("isp_c")) == 1
    opt = torch.optim.SGD(layer.parameters(), lr=0.05)
    layer(_nodes(dtype=torch.float64)).square().sum().backward()
    grad = layer.to_ball.curvature.isp_c.grad
    assert grad is not None and grad.abs() > 0
    opt.step()
    c = float(layer.c.detach())
    assert c != pytest.approx(0.3, abs=1e-5)
    assert all(float(m.curvature().detach()) == c for m in subs)  # moved together
    # the whole branch now computes at the new c: equal to a fixed-c layer built with it and the same weights
    fixed = DualSpaceAttention(C, H, c=c, hyperbolic=hyperbolic).double()
    fixed.load_state_dict({k: v for k, v in layer.state_dict().items() if not k.endswith("isp_c")}, strict=False)
    x = _nodes(seed=3, dtype=torch.float64)
    torch.testing.assert_close(layer(x), fixed(x))


def test_the_shared_curvature_gets_the_gradient_of_every_sub_layer():
    """c acts in the exp map, the distances and the log map: the one parameter's gradient is the sum of the gradients
    three separate curvatures (one per sub-layer, same value and weights) get, and none of them is zero."""
    torch.manual_seed(0)
    shared = _randomise(DualSpaceAttention(C, H, c=0.3, hyperbolic="geodesic", learnable_c=True)).double()
    separate = copy.deepcopy(shared)
    separate.hyperbolic.curvature = copy.deepcopy(shared.to_ball.curvature)
    separate.from_ball.curvature = copy.deepcopy(shared.to_ball.curvature)
    x = _nodes(dtype=torch.float64)
    torch.testing.assert_close(separate(x), shared(x))
    shared(x).square().sum().backward()
    separate(x).square().sum().backward()
    grads = [m.curvature.isp_c.grad for m in (separate.to_ball, separate.hyperbolic, separate.from_ball)]
    assert all(g is not None and g.abs() > 0 for g in grads)
    torch.testing.assert_close(shared.to_ball.curvature.isp_c.grad, sum(grads))


def test_fixed_c_state_dict_keys_unchanged_by_the_shared_curvature():
    keys = set(DualSpaceAttention(C, H, hyperbolic="geodesic").state_dict())
    assert {"to_ball.curvature.c", "hyperbolic.curvature.c", "from_ball.curvature.c"} <= keys


def test_ball_x_feeds_only_the_hyperbolic_branch():
    layer = _randomise(DualSpaceAttention(C, H, c=0.1, style="layernorm_relu")).double()
    x = _nodes(dtype=torch.float64)
    raw = 5.0 * _nodes(seed=4, dtype=torch.float64)
    w = layer.branch_weights
    f_h = poincare.project(poincare.expmap0(raw, c=0.1), c=0.1)
    torch.testing.assert_close(layer(x, ball_x=raw), w[0] * layer.euclidean(x) + w[1] * layer.hyperbolic(f_h))
    with pytest.raises(ValueError, match=r"ball_x has shape \(2, 5, 16\)"):
        layer(x, ball_x=raw[:, :5])

"""GraphAttention and MetricAttention: the paper's formulas, masks, equivariance, metric constraints, errors."""

import math

import pytest
import torch

from hypgeo.nn import AttentionStyle, DualSpaceAttention, GraphAttention, MetricAttention
from hypgeo.nn.attention import masked_softmax

B, N, C, H = 2, 7, 12, 3


def _nodes(seed=0, dtype=torch.float32, shape=(B, N, C)):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=dtype)


def _mask():
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, 4:] = False
    mask[1, 1] = False
    return mask


def _randomise(layer, seed=1, scale=0.5):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in layer.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return layer


def _layers():
    torch.manual_seed(0)
    return [
        GraphAttention(C, H),
        GraphAttention(C, H, style="layernorm_relu"),
        GraphAttention(C, H, style="transformer"),
        MetricAttention(C, H),
        _randomise(MetricAttention(C, H, metric="symmetric", style="layernorm_relu")),
        _randomise(MetricAttention(C, H, metric="positive_definite", metric_init="identity", share_metric=False)),
        _randomise(MetricAttention(C, H, metric="riemannian", metric_init="identity")),
        MetricAttention(C, H, metric=None),
    ]


def _explicit(x, weight, bias, heads, metric=None):
    """The paper's GA / AMk, one head at a time, written out: concat_k softmax(P_k M P_k^T) P_k."""
    p = x @ weight.T + bias
    d = x.shape[-1] // heads
    outs = []
    for k in range(heads):
        pk = p[..., k * d : (k + 1) * d]
        mk = torch.eye(d, dtype=x.dtype) if metric is None else (metric if metric.dim() == 2 else metric[k])
        a = torch.softmax(pk @ mk @ pk.transpose(-1, -2), dim=-1)
        outs.append(a @ pk)
    return torch.cat(outs, dim=-1)


@pytest.mark.parametrize("layer", _layers(), ids=lambda m: type(m).__name__)
def test_shapes_with_and_without_mask(layer):
    x = _nodes()
    assert layer(x).shape == (B, N, C)
    out = layer(x, mask=_mask())
    assert out.shape == (B, N, C)
    assert torch.isfinite(out).all()


def test_graph_attention_plain_style_matches_the_equations():
    layer = GraphAttention(C, H)
    x = _nodes(dtype=torch.float64)
    layer = layer.double()
    ref = _explicit(x, layer.proj.weight, layer.proj.bias, H)
    torch.testing.assert_close(layer(x), ref)


@pytest.mark.parametrize("share", [True, False])
def test_metric_attention_matches_eq_amk(share):
    layer = _randomise(MetricAttention(C, H, share_metric=share)).double()
    x = _nodes(dtype=torch.float64)
    m = layer.metric_matrix
    assert m.shape == ((C // H, C // H) if share else (H, C // H, C // H))
    ref = _explicit(x, layer.proj.weight, layer.proj.bias, H, metric=m)
    torch.testing.assert_close(layer(x), ref)


def test_layernorm_relu_style_is_layernorm_then_relu():
    layer = GraphAttention(C, H, style="layernorm_relu").double()
    x = _nodes(dtype=torch.float64)
    core = _explicit(x, layer.proj.weight, layer.proj.bias, H)
    ref = torch.relu(torch.nn.functional.layer_norm(core, (C,), layer.norm.weight, layer.norm.bias))
    torch.testing.assert_close(layer(x), ref)


def test_scaled_residual_style():
    style = AttentionStyle(scaled=True, residual=True)
    layer = GraphAttention(C, H, style=style).double()
    x = _nodes(dtype=torch.float64)
    d = C // H
    # Scaling the scores by 1/sqrt(d) equals scaling the metric by 1/sqrt(d).
    ref = _explicit(x, layer.proj.weight, layer.proj.bias, H, metric=torch.eye(d, dtype=x.dtype) / math.sqrt(d)) + x
    torch.testing.assert_close(layer(x), ref)


def test_zero_metric_gives_uniform_attention_over_real_nodes():
    layer = MetricAttention(C, H)  # published init: M = 0
    assert torch.count_nonzero(layer.metric_matrix) == 0
    x, mask = _nodes(), _mask()
    p = layer.proj(x)
    out = layer(x, mask=mask)
    for b in range(B):
        mean = p[b, mask[b]].mean(0)
        torch.testing.assert_close(out[b, mask[b]], mean.expand(int(mask[b].sum()), C))


def test_identity_metric_equals_graph_attention():
    ga = GraphAttention(C, H)
    ma = MetricAttention(C, H, metric="free", metric_init="identity")
    ma.proj.load_state_dict(ga.proj.state_dict())
    x = _nodes()
    torch.testing.assert_close(ma(x), ga(x))


@pytest.mark.parametrize("layer", _layers(), ids=lambda m: type(m).__name__)
def test_padded_nodes_get_no_weight_and_do_not_change_real_outputs(layer):
    x, mask = _nodes(), _mask()
    out = layer(x, mask=mask)
    # Replace padded nodes by garbage: real outputs must not move, padded outputs are zero.
    x2 = torch.where(mask[..., None], x, 1e3 * _nodes(seed=5))
    out2 = layer(x2, mask=mask)
    torch.testing.assert_close(out2[mask], out[mask])
    assert torch.count_nonzero(out[~mask]) == 0
    # The same real nodes without any padding give the same outputs.
    real = x[0, mask[0]][None]
    torch.testing.assert_close(layer(real)[0], out[0, mask[0]], rtol=1e-5, atol=1e-5)


def test_masked_softmax_all_padded_row_has_no_nan():
    scores = torch.randn(2, 1, 3, 3, requires_grad=True)
    mask = torch.tensor([[False, False, False], [True, False, True]])
    w = masked_softmax(scores, mask)
    assert torch.count_nonzero(w[0]) == 0
    torch.testing.assert_close(w[1].sum(-1), torch.ones(1, 3))
    assert torch.count_nonzero(w[1][..., 1]) == 0
    w.sum().backward()
    assert torch.isfinite(scores.grad).all()


@pytest.mark.parametrize("layer", _layers(), ids=lambda m: type(m).__name__)
def test_all_padded_batch_element_is_finite_with_finite_grads(layer):
    x = _nodes().requires_grad_(True)
    mask = _mask()
    mask[1] = False
    out = layer(x, mask=mask)
    assert torch.isfinite(out).all()
    assert torch.count_nonzero(out[1]) == 0
    out.sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("layer", _layers(), ids=lambda m: type(m).__name__)
def test_gradients_reach_every_parameter(layer):
    x = _nodes()
    (layer(x, mask=_mask()) ** 2).sum().backward()
    for name, p in layer.named_parameters():
        assert p.grad is not None, name
        assert torch.count_nonzero(p.grad) > 0, name
        p.grad = None


@pytest.mark.parametrize("layer", _layers(), ids=lambda m: type(m).__name__)
def test_permutation_equivariance(layer):
    x, mask = _nodes(), _mask()
    out = layer(x, mask=mask)
    g = torch.Generator().manual_seed(3)
    for _ in range(3):
        perm = torch.randperm(N, generator=g)
        out_p = layer(x[:, perm], mask=mask[:, perm])
        torch.testing.assert_close(out_p, out[:, perm], rtol=1e-5, atol=1e-6)


def test_symmetric_metric_is_symmetric():
    layer = _randomise(MetricAttention(C, H, metric="symmetric", share_metric=False), scale=2.0)
    m = layer.metric_matrix
    torch.testing.assert_close(m, m.transpose(-1, -2), rtol=0, atol=0)
    assert m.abs().max() > 0


def test_positive_definite_metric_is_positive_but_not_symmetric():
    layer = _randomise(MetricAttention(C, H, metric="positive_definite", metric_init="identity"), scale=2.0)
    m = layer.metric_matrix.double()
    assert not torch.allclose(m, m.T), "the skew part should make M non-symmetric"
    xs = torch.randn(4096, m.shape[0], dtype=torch.float64)
    quad = torch.einsum("bi,ij,bj->b", xs, m, xs)
    assert (quad > 0).all()
    # Positivity is a property of the symmetric part: its eigenvalues are positive.
    assert (torch.linalg.eigvalsh(0.5 * (m + m.T)) > 0).all()


def test_riemannian_metric_is_spd():
    layer = _randomise(MetricAttention(C, H, metric="riemannian", metric_init="identity", share_metric=False), scale=2.0)
    m = layer.metric_matrix.double()
    torch.testing.assert_close(m, m.transpose(-1, -2))
    assert (torch.linalg.eigvalsh(m) > 0).all()


@pytest.mark.parametrize("metric", ["positive_definite", "riemannian"])
def test_constraints_hold_after_training_steps(metric):
    torch.manual_seed(0)
    layer = MetricAttention(C, H, metric=metric, metric_init="identity")
    opt = torch.optim.Adam(layer.parameters(), lr=0.3)
    x = _nodes()
    target = _nodes(seed=9)
    for _ in range(20):
        opt.zero_grad()
        ((layer(x) - target) ** 2).mean().backward()
        opt.step()
    m = layer.metric_matrix.detach().double()
    assert (torch.linalg.eigvalsh(0.5 * (m + m.T)) > 0).all()
    if metric == "riemannian":
        torch.testing.assert_close(m, m.T)


def test_identity_init_for_constrained_metrics():
    for metric in ["symmetric", "positive_definite", "riemannian", "free"]:
        m = MetricAttention(C, H, metric=metric, metric_init="identity").metric_matrix
        torch.testing.assert_close(m, torch.eye(C // H))


@pytest.mark.parametrize("metric, start", [("free", 0.0), ("symmetric", 0.0), ("positive_definite", 1.0),
                                           ("riemannian", 1.0)])
def test_the_default_init_suits_every_metric(metric, start):
    """metric_init=None (the default): zeros where the metric can start there, the identity where it must."""
    m = MetricAttention(C, H, metric=metric).metric_matrix
    torch.testing.assert_close(m, start * torch.eye(C // H))
    assert DualSpaceAttention(C, H, metric=metric).euclidean.metric_matrix.allclose(m)
    assert MetricAttention(C, H, metric=None).metric_matrix is None


def test_float64_and_dtype_follow_module():
    layer = MetricAttention(C, H, style="layernorm_relu").to(torch.float64)
    out = layer(_nodes(dtype=torch.float64), mask=_mask())
    assert out.dtype == torch.float64


def test_bfloat16_runs():
    layer = MetricAttention(C, H, style="layernorm_relu", metric_init="identity").to(torch.bfloat16)
    out = layer(_nodes(dtype=torch.bfloat16), mask=_mask())
    assert out.dtype == torch.bfloat16 and torch.isfinite(out.float()).all()


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: GraphAttention(12, 5), "heads=5 does not divide dim=12"),
        (lambda: GraphAttention(0, 1), "dim must be a positive int"),
        (lambda: GraphAttention(12, 0), "heads must be a positive int"),
        (lambda: GraphAttention(12, 3, style="fancy"), "unknown attention style 'fancy'"),
        (lambda: MetricAttention(12, 3, metric="hermitian"), "unknown metric 'hermitian'"),
        (lambda: MetricAttention(12, 3, metric_init="random"), "unknown metric init 'random'"),
        (lambda: MetricAttention(12, 3, metric="riemannian", metric_init="zeros"), "init='zeros' is not positive definite"),
    ],
)
def test_bad_arguments_raise(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_bad_inputs_raise():
    layer = GraphAttention(C, H)
    with pytest.raises(ValueError, match=r"expected nodes of shape \(B, N, 12\)"):
        layer(torch.randn(N, C))
    with pytest.raises(ValueError, match="mask must be a bool tensor"):
        layer(_nodes(), mask=torch.ones(B, N))
    with pytest.raises(ValueError, match="does not match nodes"):
        layer(_nodes(), mask=torch.ones(B, N + 1, dtype=torch.bool))


@pytest.mark.parametrize(
    "layer",
    [GraphAttention(8, 2, style="layernorm_relu"), MetricAttention(8, 2, metric="positive_definite", metric_init="identity")],
    ids=lambda m: type(m).__name__,
)
def test_compiles_fullgraph(layer):
    x = torch.randn(2, 5, 8)
    mask = torch.tensor([[True] * 5, [True, True, False, True, False]])
    compiled = torch.compile(layer, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(x, mask=mask), layer(x, mask=mask))

"""ToPoincare / FromPoincare: the exp and log maps at 0, clipping, learnable curvature (its parametrisation, shared
with PoincareBall, and old checkpoints), errors."""

import math

import geoopt
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hypgeo import PoincareBall, poincare
from hypgeo.nn import Curvature, FromPoincare, ToPoincare
from hypgeo.nn.maps import clip_features


def _x(seed=0, shape=(2, 5, 6), scale=1.0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(*shape, generator=g, dtype=dtype)


@pytest.mark.parametrize("c", [0.1, 1.0, 3.0])
def test_to_poincare_is_the_closed_form_exp_map(c):
    x = _x()
    y = ToPoincare(c)(x)
    n = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    ref = torch.tanh(math.sqrt(c) * n) * x / (math.sqrt(c) * n)
    torch.testing.assert_close(y, ref)
    assert (torch.linalg.vector_norm(y, dim=-1) < 1 / math.sqrt(c)).all()


@pytest.mark.parametrize("c", [0.1, 1.0])
def test_from_poincare_inverts_to_poincare(c):
    x = _x(scale=0.7)
    torch.testing.assert_close(FromPoincare(c)(ToPoincare(c)(x)), x)


def test_huge_features_stay_inside_the_ball_in_float32():
    x = _x(scale=1e4, dtype=torch.float32)
    y = ToPoincare(1.0)(x)
    assert torch.isfinite(y).all()
    assert (torch.linalg.vector_norm(y.double(), dim=-1) < 1.0).all()


def test_clipping_caps_norms_and_leaves_short_vectors_alone():
    x = torch.cat([_x(scale=5.0), _x(seed=1, scale=0.01)], dim=1)
    clipped = clip_features(x, 1.5)
    norms = torch.linalg.vector_norm(clipped, dim=-1)
    assert (norms <= 1.5 + 1e-12).all()
    short = torch.linalg.vector_norm(x, dim=-1) <= 1.5
    torch.testing.assert_close(clipped[short], x[short], rtol=0, atol=0)
    long = ~short
    torch.testing.assert_close(norms[long], torch.full_like(norms[long], 1.5))
    # Clipping keeps directions.
    cos = torch.nn.functional.cosine_similarity(clipped, x, dim=-1)
    torch.testing.assert_close(cos, torch.ones_like(cos))


def test_to_poincare_with_clip_equals_exp_of_clipped():
    x = _x(scale=4.0)
    torch.testing.assert_close(ToPoincare(1.0, clip_r=2.0)(x), poincare.expmap0(clip_features(x, 2.0), c=1.0))


def test_clipping_at_zero_has_finite_gradient():
    x = torch.zeros(3, 4, requires_grad=True)
    ToPoincare(1.0, clip_r=1.0)(x).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_learnable_curvature_gets_gradients_and_stays_positive():
    layer = ToPoincare(0.5, learnable_c=True)
    assert isinstance(layer.c, torch.Tensor)
    torch.testing.assert_close(layer.c, torch.tensor(0.5))
    x = _x(dtype=torch.float32)
    layer(x).pow(2).sum().backward()
    assert layer.curvature.isp_c.grad is not None and layer.curvature.isp_c.grad != 0
    with torch.no_grad():
        layer.curvature.isp_c.fill_(-50.0)
    assert layer.c > 0


def test_fixed_curvature_is_a_float_and_has_no_parameters():
    layer = ToPoincare(0.1)
    assert layer.c == 0.1
    assert list(layer.parameters()) == []


@pytest.mark.parametrize("c", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_bad_curvature_raises(c):
    with pytest.raises(ValueError, match="curvature c"):
        ToPoincare(c)
    with pytest.raises(ValueError, match="curvature c"):
        FromPoincare(c)
    with pytest.raises(ValueError, match="curvature c"):
        Curvature(c)


@pytest.mark.parametrize("r", [0.0, -2.0, float("inf"), "2"])
def test_bad_clip_raises(r):
    with pytest.raises(ValueError, match="clip_r must be"):
        ToPoincare(1.0, clip_r=r)


def test_maps_compile_fullgraph():
    to_ball, from_ball = ToPoincare(0.1, clip_r=2.0), FromPoincare(0.1)
    x = _x(dtype=torch.float32, scale=3.0)

    def roundtrip(v):
        return from_ball(to_ball(v))

    compiled = torch.compile(roundtrip, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(x), roundtrip(x))


def test_max_radius_caps_the_hyperbolic_distance_from_the_origin():
    c = 0.1
    published = 2 * math.atanh(1 - 1e-3) / math.sqrt(c)  # the authors' projection to (1 - 1e-3)/sqrt(c)
    y = ToPoincare(c, max_radius=published)(_x(scale=100.0))
    norms = torch.linalg.vector_norm(y, dim=-1)
    torch.testing.assert_close(norms, torch.full_like(norms, (1 - 1e-3) / math.sqrt(c)))
    small = _x(scale=0.1)
    torch.testing.assert_close(ToPoincare(c, max_radius=published)(small), ToPoincare(c)(small))


@pytest.mark.parametrize("r", [0.0, -1.0, float("nan"), "3"])
def test_bad_max_radius_raises(r):
    with pytest.raises(ValueError, match="max_radius must be"):
        ToPoincare(1.0, max_radius=r)


def test_learnable_curvature_compiles_fullgraph_and_backpropagates():
    layer = ToPoincare(0.5, learnable_c=True)
    x = _x(dtype=torch.float32)
    compiled = torch.compile(layer, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(x), layer(x))
    compiled(x).square().sum().backward()
    assert torch.isfinite(layer.curvature.isp_c.grad) and layer.curvature.isp_c.grad != 0


@settings(max_examples=25, deadline=None)
@given(c=st.floats(min_value=1e-3, max_value=500.0))
def test_learnable_curvature_is_the_poincare_balls_parametrisation(c):
    """One parametrisation (geoopt's ``c = softplus(isp_c)``): a layer's learnable curvature, ``hypgeo.PoincareBall``
    and ``geoopt.PoincareBall`` load each other's state and then hold the same ``c``, with the same gradient."""
    layer = Curvature(c, learnable=True)
    assert list(layer.state_dict()) == ["isp_c"]
    ours, theirs = PoincareBall(1.0, learnable=True), geoopt.PoincareBall(1.0, learnable=True)
    ours.load_state_dict(layer.state_dict())
    theirs.load_state_dict(layer.state_dict())
    for ball in (ours, theirs):
        assert torch.equal(ball.c, layer())
        assert float(ball.c.detach()) == pytest.approx(c, rel=1e-6)
    back = Curvature(1.0, learnable=True)
    back.load_state_dict(theirs.state_dict())
    assert torch.equal(back(), layer())
    g_layer = torch.autograd.grad(layer(), layer.isp_c)[0]
    g_ball = torch.autograd.grad(ours.c, ours.isp_c)[0]
    assert torch.equal(g_layer, g_ball) and 0 < float(g_layer) <= 1  # d softplus / d isp = sigmoid(isp)


@settings(max_examples=25, deadline=None)
@given(c=st.floats(min_value=1e-3, max_value=500.0), dtype=st.sampled_from([torch.float32, torch.float64]))
def test_a_checkpoint_of_the_earlier_exp_log_c_form_loads_as_the_same_c(c, dtype):
    """``...curvature.log_c`` (``c = exp(log_c)``, the earlier form) loads strictly, converted to the ``isp_c`` of
    the same ``c`` (to the parameter's float32 rounding), at every prefix a layer holds it under."""
    log_c = torch.tensor(math.log(c), dtype=dtype)
    saved = float(torch.exp(log_c.double()))
    layer = ToPoincare(1.0, learnable_c=True)
    result = layer.load_state_dict({"curvature.log_c": log_c})
    assert not result.missing_keys and not result.unexpected_keys
    assert float(layer.c.detach()) == pytest.approx(saved, rel=1e-6)  # isp_c rounded to float32 once
    assert list(layer.state_dict()) == ["curvature.isp_c"]


def test_an_old_checkpoint_of_a_shared_curvature_loads_under_every_prefix():
    """A geodesic DualSpaceAttention saved its one learnable c under three prefixes: all three convert, strictly,
    and the layer then computes what a fixed-c layer at that c with the same weights does."""
    from hypgeo.nn import DualSpaceAttention

    torch.manual_seed(0)
    saved = DualSpaceAttention(8, 2, c=0.1, hyperbolic="geodesic", learnable_c=True).double()
    state = saved.state_dict()
    prefixes = [k[: -len("isp_c")] for k in state if k.endswith("isp_c")]
    assert prefixes == ["to_ball.curvature.", "hyperbolic.curvature.", "from_ball.curvature."]
    for p in prefixes:
        del state[p + "isp_c"]
        state[p + "log_c"] = torch.tensor(math.log(0.37), dtype=torch.float64)
    layer = DualSpaceAttention(8, 2, c=1.0, hyperbolic="geodesic", learnable_c=True).double()
    layer.load_state_dict(state)
    assert float(layer.c.detach()) == pytest.approx(0.37, rel=1e-12)
    fixed = DualSpaceAttention(8, 2, c=float(layer.c.detach()), hyperbolic="geodesic").double()
    fixed.load_state_dict({k: v for k, v in state.items() if not k.endswith("log_c")}, strict=False)
    x = _x(shape=(2, 5, 8))
    torch.testing.assert_close(layer(x), fixed(x))

"""Every constructor argument of every hypgeo.nn layer refuses a bad value with a ValueError that names the
argument and the value (the shared checks of hypgeo.nn._checks), good edge values pass, and the one helper that
zeroes padded rows computes what both of its former copies did, bit for bit."""

import inspect
import math
import re

import pytest
import torch

from hypgeo.nn import (
    AttentionStyle,
    Curvature,
    DualSpaceAttention,
    FromPoincare,
    GraphAttention,
    HyperbolicAttention,
    HypMLR,
    MetricAttention,
    MobiusLinear,
    PoincareBatchNorm,
    PoincareFeedForward,
    PoincareLayerNorm,
    PoincareLinear,
    PoincareMultiheadAttention,
    PoincareResidual,
    PoincareTransformer,
    PoincareTransformerLayer,
    ToPoincare,
)
from hypgeo.nn._checks import zero_padded_rows

NAN, INF = float("nan"), float("inf")
#: bad values of each kind of argument
POSITIVE_INT = [0, -2, 2.5, True, "4"]
POSITIVE_NUMBER = [0.0, -1.0, NAN, INF, True, "1"]
FLAG = [1, 0, "yes", None]
AXIS = [1.5, True, "0", None]
NAME = ["nope", 3]

#: layer -> (its class, the arguments of a good instance, {argument: bad values})
LAYERS = {
    "GraphAttention": (GraphAttention, dict(dim=12, heads=3), dict(
        dim=POSITIVE_INT, heads=[*POSITIVE_INT, 5], bias=FLAG, style=NAME,
    )),
    "MetricAttention": (MetricAttention, dict(dim=12, heads=3), dict(
        dim=POSITIVE_INT, heads=[*POSITIVE_INT, 5], metric=[*NAME, "spd"], metric_init=NAME, share_metric=FLAG,
        bias=FLAG, style=NAME,
    )),
    "HyperbolicAttention": (HyperbolicAttention, dict(dim=12, heads=3), dict(
        dim=POSITIVE_INT, heads=[*POSITIVE_INT, 5], c=POSITIVE_NUMBER, bias=FLAG,
    )),
    "DualSpaceAttention": (DualSpaceAttention, dict(dim=12, heads=3), dict(
        dim=POSITIVE_INT, heads=[*POSITIVE_INT, 5], c=POSITIVE_NUMBER, metric=NAME, metric_init=NAME,
        share_metric=FLAG, style=NAME, hyperbolic=NAME, clip_r=POSITIVE_NUMBER, max_radius=POSITIVE_NUMBER,
        learnable_c=FLAG, euclidean_branch=FLAG, hyperbolic_branch=FLAG,
    )),
    # the arguments of a branch that is switched off are checked all the same
    "DualSpaceAttentionEuclideanOnly": (DualSpaceAttention, dict(dim=12, heads=3, hyperbolic_branch=False), dict(
        c=POSITIVE_NUMBER, clip_r=POSITIVE_NUMBER, max_radius=POSITIVE_NUMBER, learnable_c=FLAG,
    )),
    "DualSpaceAttentionGeodesicOnly": (
        DualSpaceAttention, dict(dim=12, heads=3, euclidean_branch=False, hyperbolic="geodesic"), dict(
            metric=NAME, metric_init=NAME, share_metric=FLAG, style=NAME,
        )),
    "Curvature": (Curvature, dict(), dict(c=POSITIVE_NUMBER, learnable=FLAG)),
    "ToPoincare": (ToPoincare, dict(), dict(
        c=POSITIVE_NUMBER, learnable_c=FLAG, clip_r=POSITIVE_NUMBER, max_radius=POSITIVE_NUMBER, dim=AXIS,
    )),
    "FromPoincare": (FromPoincare, dict(), dict(c=POSITIVE_NUMBER, learnable_c=FLAG, dim=AXIS)),
    "MobiusLinear": (MobiusLinear, dict(in_features=4, out_features=3), dict(
        in_features=POSITIVE_INT, out_features=POSITIVE_INT, c=POSITIVE_NUMBER, bias=FLAG,
    )),
    "HypMLR": (HypMLR, dict(in_features=4, n_classes=3), dict(
        in_features=POSITIVE_INT, n_classes=POSITIVE_INT, c=POSITIVE_NUMBER,
    )),
    "PoincareLinear": (PoincareLinear, dict(in_features=4, out_features=3), dict(
        in_features=POSITIVE_INT, out_features=POSITIVE_INT, c=POSITIVE_NUMBER, bias=FLAG,
    )),
    "PoincareBatchNorm": (PoincareBatchNorm, dict(dim=4), dict(
        dim=POSITIVE_INT, c=POSITIVE_NUMBER, momentum=[*POSITIVE_NUMBER, 1.5], eps=POSITIVE_NUMBER,
    )),
    "PoincareLayerNorm": (PoincareLayerNorm, dict(dim=4), dict(
        dim=POSITIVE_INT, c=POSITIVE_NUMBER, eps=POSITIVE_NUMBER, elementwise_affine=FLAG,
    )),
    "PoincareMultiheadAttention": (PoincareMultiheadAttention, dict(dim=8, heads=2), dict(
        dim=POSITIVE_INT, heads=[*POSITIVE_INT, 3], c=POSITIVE_NUMBER, bias=FLAG,
    )),
    "PoincareResidual": (PoincareResidual, dict(), dict(mode=NAME, c=POSITIVE_NUMBER)),
    "PoincareFeedForward": (PoincareFeedForward, dict(dim=8), dict(
        dim=POSITIVE_INT, hidden=POSITIVE_INT, c=POSITIVE_NUMBER, activation=NAME, bias=FLAG,
    )),
    "PoincareTransformerLayer": (PoincareTransformerLayer, dict(dim=8, heads=2), dict(
        dim=POSITIVE_INT, heads=[*POSITIVE_INT, 3], c=POSITIVE_NUMBER, ffn_dim=POSITIVE_INT, activation=NAME,
        residual=NAME, norm=NAME, bias=FLAG,
    )),
    # the layer arguments reach every layer through **layer_kwargs, and keep their names there
    "PoincareTransformer": (PoincareTransformer, dict(dim=8, depth=2, heads=2), dict(
        dim=POSITIVE_INT, depth=POSITIVE_INT, heads=[*POSITIVE_INT, 3], c=POSITIVE_NUMBER, ffn_dim=POSITIVE_INT,
        activation=NAME, residual=NAME, norm=NAME, bias=FLAG,
    )),
}

CASES = [
    pytest.param(layer, name, value, id=f"{layer}-{name}={value!r}")
    for layer, (_, _, bad) in LAYERS.items()
    for name, values in bad.items()
    for value in values
]


@pytest.mark.parametrize(("layer", "name", "value"), CASES)
def test_a_bad_argument_raises_a_value_error_naming_it_and_its_value(layer, name, value):
    cls, good, _ = LAYERS[layer]
    cls(**good)  # the good instance builds
    with pytest.raises(ValueError) as error:
        cls(**{**good, name: value})
    message = str(error.value)
    assert re.search(rf"(?<!\w){re.escape(name)}(?!\w)", message), message
    assert repr(value) in message, message


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: MetricAttention(12, 3, metric="riemannian", metric_init="zeros"), "metric_init='zeros'"),
        (lambda: MetricAttention(12, 3, metric="positive_definite", metric_init="zeros"), "metric_init='zeros'"),
        (lambda: DualSpaceAttention(12, 3, metric="riemannian", metric_init="zeros"), "metric_init='zeros'"),
        (lambda: DualSpaceAttention(12, 3, euclidean_branch=False, hyperbolic_branch=False), "leave no branch"),
    ],
)
def test_arguments_that_contradict_each_other_raise(make, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        make()


def test_every_constructor_argument_has_bad_values_in_the_table():
    missing = {}
    for layer, (cls, _, bad) in LAYERS.items():
        if layer.startswith("DualSpaceAttention") and layer != "DualSpaceAttention":
            continue
        params = inspect.signature(cls.__init__).parameters.values()
        names = {p.name for p in params if p.name != "self" and p.kind is not p.VAR_KEYWORD}
        if names - set(bad):
            missing[layer] = sorted(names - set(bad))
    assert missing == {}


@pytest.mark.parametrize(
    "make",
    [
        lambda: PoincareBatchNorm(4, momentum=1),  # the top of (0, 1], as an int
        lambda: PoincareBatchNorm(4, momentum=1e-300, eps=1e300),
        lambda: ToPoincare(2, clip_r=None, max_radius=None, dim=0),  # an int curvature
        lambda: MetricAttention(12, 3, metric=None, metric_init=None),
        lambda: MetricAttention(12, 3, metric=None, metric_init="identity"),
        lambda: GraphAttention(12, 3, style=AttentionStyle(scaled=True)),
        lambda: PoincareFeedForward(8, hidden=None),
        lambda: PoincareTransformerLayer(8, 2, norm=None, ffn_dim=None),
        lambda: DualSpaceAttention(12, 3, hyperbolic_branch=False, c=1e-9, clip_r=None),
    ],
)
def test_good_edge_values_pass(make):
    make()


def _bits(t):
    """The bit pattern of a floating tensor, as integers of its width (so -0.0 != 0.0 and NaN == NaN)."""
    return t.view({2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()])


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(2, 5, 3), (7, 3), (2, 2, 4, 3)])
def test_zero_padded_rows_is_both_former_helpers_bit_for_bit(dtype, shape):
    g = torch.Generator().manual_seed(0)
    y = torch.randn(shape, generator=g).to(dtype)
    mask = torch.rand(shape[:-1], generator=g) > 0.4
    mask.view(-1)[:2] = torch.tensor([True, False])
    finite = y.clone()
    y.view(-1, shape[-1])[:2, :3] = torch.tensor([math.inf, -math.inf, math.nan], dtype=dtype)  # a real, a padded row
    out = zero_padded_rows(y, mask)
    for former in (y * mask[..., None], y * mask.unsqueeze(-1).to(y.dtype)):  # attention.py's, norm.py's
        assert former.dtype == out.dtype == dtype and torch.equal(_bits(former), _bits(out))
    assert zero_padded_rows(y, None) is y
    kept = mask.unsqueeze(-1).expand_as(y)
    zeroed = zero_padded_rows(finite, mask)
    assert torch.equal(zeroed[kept], finite[kept]) and (zeroed[~kept] == 0).all()

"""The layer cases the per-layer tests of hypgeo.nn share (torch.func, compile with dynamic shapes): one small
float64 instance of every layer, fixed and learnable curvatures, and node-set points for them (a helper module,
not a test module)."""

import torch

from hypgeo import poincare
from hypgeo.nn import (
    DualSpaceAttention,
    FromPoincare,
    GraphAttention,
    HyperbolicAttention,
    HypMLR,
    LorentzBatchNorm,
    LorentzLinear,
    LorentzMLR,
    LorentzMultiheadAttention,
    LorentzTransformer,
    MetricAttention,
    MobiusLinear,
    PoincareBatchNorm,
    PoincareFeedForward,
    PoincareLayerNorm,
    PoincareLinear,
    PoincareMultiheadAttention,
    PoincareTransformer,
    ToPoincare,
)

F64 = torch.float64

LAYERS = {
    "GraphAttention": lambda: GraphAttention(8, 2, style="layernorm_relu"),
    "MetricAttention": lambda: MetricAttention(8, 2, metric="positive_definite", metric_init="identity"),
    "HyperbolicAttention": lambda: HyperbolicAttention(8, 2, 0.5),
    "DualSpaceBallCoordinates": lambda: DualSpaceAttention(8, 2),
    "DualSpaceGeodesic": lambda: DualSpaceAttention(8, 2, hyperbolic="geodesic"),
    "ToPoincare": lambda: ToPoincare(0.7, clip_r=1.0),
    "ToPoincareLearnable": lambda: ToPoincare(0.7, learnable_c=True, max_radius=3.0),
    "FromPoincare": lambda: FromPoincare(0.5, learnable_c=True),
    "MobiusLinear": lambda: MobiusLinear(8, 3, c=0.5),
    "HypMLR": lambda: HypMLR(8, 3, c=0.5),
    "PoincareLinear": lambda: PoincareLinear(8, 3, c=0.5),
    "PoincareLayerNorm": lambda: PoincareLayerNorm(8, c=0.5),
    # in training mode batch norm couples the samples (and updates its running statistics): eval mode here
    "PoincareBatchNormEval": lambda: PoincareBatchNorm(8, c=0.5).eval(),
    "PoincareMultiheadAttention": lambda: PoincareMultiheadAttention(8, 2, c=0.5),
    "PoincareFeedForward": lambda: PoincareFeedForward(8, 12, c=0.5),
    "PoincareTransformer": lambda: PoincareTransformer(8, 1, 2, c=0.5, ffn_dim=12),
    # the hyperboloid's layers read the (..., 8) node points as Lorentz tensors of space width 7 (a tensor stands
    # for the point of its space part, hypgeo.lorentz)
    "LorentzLinear": lambda: LorentzLinear(7, 3, c=0.5),
    "LorentzLinearNormalized": lambda: LorentzLinear(7, 3, c=0.5, normalize=True),
    "LorentzMLR": lambda: LorentzMLR(7, 3, c=0.5),
    "LorentzBatchNormEval": lambda: LorentzBatchNorm(7, c=0.5).eval(),
    "LorentzMultiheadAttention": lambda: LorentzMultiheadAttention(7, 1, c=0.5),
    "LorentzTransformer": lambda: LorentzTransformer(7, 1, 1, c=0.5, ffn_dim=12),
}


def make_layer(name):
    """The float64 layer ``name`` of ``LAYERS``, seeded, with small non-zero perturbations of every parameter."""
    torch.manual_seed(0)
    layer = LAYERS[name]().double()
    # non-zero Mobius biases / gyroplane offsets, so their gradients are generic
    with torch.no_grad():
        for p in layer.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel()), dtype=F64))
    return layer


def node_points(batch, seed=1):
    """``(batch, 5, 8)`` float64 points of the ball of curvature -0.5 (tangent norms about 0.7 sqrt(8))."""
    g = torch.Generator().manual_seed(seed)
    return poincare.expmap0(torch.randn(batch, 5, 8, generator=g, dtype=F64) * 0.7, c=0.5)

"""The hyperboloid's layers under torch.compile (fullgraph, aot_eager), torch.func (vmap, grad of
functional_call), torch.export with a dynamic batch and torch.jit.trace, as the ball's layers are tested
(test_transformer, test_func_layers, test_export_and_trace)."""

import copy
import warnings

import pytest
import torch
from torch.export import Dim
from torch.func import functional_call, grad, vmap

from hypgeo import lorentz
from hypgeo.nn import (
    LorentzBatchNorm,
    LorentzFeedForward,
    LorentzLinear,
    LorentzMLR,
    LorentzMultiheadAttention,
    LorentzResidual,
    LorentzTransformer,
)
from tests.hypgeo.nn.ball_kit import assert_compiles_fullgraph
from tests.hypgeo.nn.lorentz_kit import far_lorentz

B, N, D = 2, 5, 8


def _mask():
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, 3:] = False
    return mask


def _x(seed=0):
    return far_lorentz((B, N, D + 1), 4.0, seed=seed, dtype=torch.float64)


#: name -> (module factory, whether it takes a mask); node-set layers take (B, N, D + 1) and a (B, N) mask
CASES = {
    "LorentzLinear": (lambda: LorentzLinear(D, 4), False),
    "LorentzLinearNormalized": (lambda: LorentzLinear(D, 4, normalize=True), False),
    "LorentzMLR": (lambda: LorentzMLR(D, 3), False),
    "LorentzFeedForward": (lambda: LorentzFeedForward(D, 12), False),
    "LorentzBatchNorm": (lambda: LorentzBatchNorm(D), True),
    "LorentzBatchNormEval": (lambda: LorentzBatchNorm(D).eval(), True),
    "LorentzMultiheadAttention": (lambda: LorentzMultiheadAttention(D, 2), True),
    "LorentzTransformer": (lambda: LorentzTransformer(D, 1, 2, ffn_dim=12), True),
    "LorentzTransformerBatchNorm": (lambda: LorentzTransformer(D, 1, 2, ffn_dim=12, norm="batch"), True),
}


def _make(name):
    torch.manual_seed(0)
    return CASES[name][0]().double()


def _args(name, seed=0):
    return (_x(seed), _mask()) if CASES[name][1] else (_x(seed),)


@pytest.mark.parametrize("name", sorted(CASES))
def test_compiles_fullgraph_and_matches_eager(name):
    assert_compiles_fullgraph(_make(name), *_args(name))


def test_residual_compiles_fullgraph_and_matches_eager():
    x = _x()
    assert_compiles_fullgraph(LorentzResidual(learnable=True).double(), x, x.flip(1))


@pytest.mark.parametrize("name", sorted(n for n in CASES if "BatchNorm" not in n))
def test_vmap_over_a_leading_axis_is_the_batched_call(name):
    """Per-sample layers (batch norm couples its rows, so it is left out): vmap over a stack of three node sets
    equals calling the layer on each."""
    module = _make(name)
    stack = torch.stack([_x(s) for s in range(3)])
    if CASES[name][1]:
        out = vmap(lambda x: module(x, _mask()))(stack)
        ref = torch.stack([module(x, _mask()) for x in stack])
    else:
        out = vmap(module)(stack)
        ref = torch.stack([module(x) for x in stack])
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", sorted(CASES))
def test_grad_of_functional_call_is_autograd(name):
    module = _make(name)
    params = {k: v.detach().clone() for k, v in module.named_parameters()}
    args = _args(name)

    def loss(p):
        return functional_call(copy.deepcopy(module), p, args).square().sum()

    g = grad(loss)(params)
    ref_module = copy.deepcopy(module)
    ref_module(*args).square().sum().backward()
    for k, p in ref_module.named_parameters():
        torch.testing.assert_close(g[k], p.grad, rtol=1e-10, atol=1e-12)


class _Model(torch.nn.Module):
    """Euclidean features -> the hyperboloid (expmap0) -> a Lorentz transformer -> Lorentz MLR."""

    def __init__(self):
        super().__init__()
        self.encoder = LorentzTransformer(D, 1, 2, c=0.5, ffn_dim=12)
        self.mlr = LorentzMLR(D, 3, c=0.5)

    def forward(self, x, mask):
        y = lorentz.expmap0(torch.nn.functional.pad(x, (1, 0)), c=0.5)
        return self.mlr(self.encoder(y, mask))


def _features(batch, seed=0):
    return torch.randn(batch, N, D, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("strict", [False, True])
def test_export_with_a_dynamic_batch_matches_eager(strict):
    torch.manual_seed(0)
    model = _Model()
    mask = torch.ones(4, N, dtype=torch.bool)
    batch = Dim("batch")
    ep = torch.export.export(model, (_features(4), mask), dynamic_shapes={"x": {0: batch}, "mask": {0: batch}},
                             strict=strict)
    for b in (7, 2):
        x, m = _features(b, seed=b), torch.rand(b, N, generator=torch.Generator().manual_seed(b)) < 0.8
        torch.testing.assert_close(ep.module()(x, m), model(x, m), rtol=1e-5, atol=1e-5)


def test_jit_trace_replays_on_another_batch():
    torch.manual_seed(0)
    model = _Model()
    mask = torch.ones(3, N, dtype=torch.bool)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(model, (_features(3), mask), check_trace=False)
    x, m = _features(6, seed=6), torch.rand(6, N, generator=torch.Generator().manual_seed(6)) < 0.8
    torch.testing.assert_close(traced(x, m), model(x, m), rtol=1e-5, atol=1e-5)

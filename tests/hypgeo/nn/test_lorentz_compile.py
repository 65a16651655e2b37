"""The hyperboloid's layers under torch.compile (fullgraph, aot_eager), torch.func (vmap, grad of
functional_call) and in eval mode, as the ball's layers are tested (test_transformer, test_func_layers)."""

import copy

import pytest
import torch
from torch.func import functional_call, grad, vmap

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

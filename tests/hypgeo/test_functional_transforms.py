"""hypgeo.functional (HNN++'s MLR, fully-connected map, beta-split and beta-concat) under torch.func and double
backward, as the hypgeo.poincare ops are (docs/numerics.md, "Composing with PyTorch, as tested"): vmap equals the
batched call, grad / jacrev / jacfwd agree with plain autograd, per-sample gradients through functional_call +
vmap(grad) equal one backward per sample, and gradgradcheck passes in float64 with the curvature a tensor."""

import pytest
import torch
from torch.func import functional_call, grad, jacfwd, jacrev, vmap

from hypgeo import functional as F
from hypgeo import poincare

F64 = torch.float64
D, K = 4, 3


def _points(n, seed, radius=1.5):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, D, generator=g, dtype=F64)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(n, 1, generator=g, dtype=F64) * radius
    return poincare.expmap0(v)


def _planes(seed):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(K, D, generator=g, dtype=F64), 0.3 * torch.randn(K, generator=g, dtype=F64)


#: name -> f(x, z, r, c) returning one tensor of x's leading shape
OPS = {
    "unidirectional_mlr": lambda x, z, r, c: F.unidirectional_mlr(x, z, r, c=c),
    "poincare_fc": lambda x, z, r, c: F.poincare_fc(x, z, r, c=c),
    "beta_split": lambda x, z, r, c: torch.cat(F.beta_split(x, [1, 3], c=c), dim=-1),
    "beta_concat": lambda x, z, r, c: F.beta_concat([x, x[..., :2]], c=c),
}


@pytest.mark.parametrize("name", sorted(OPS))
def test_vmap_equals_the_batched_call(name):
    x, (z, r) = _points(6, 0), _planes(1)
    c = torch.tensor(0.7, dtype=F64)
    fn = OPS[name]
    torch.testing.assert_close(vmap(lambda xi: fn(xi, z, r, c))(x), fn(x, z, r, c))


@pytest.mark.parametrize("name", sorted(OPS))
def test_grad_jacrev_jacfwd_agree_with_autograd(name):
    x, (z, r) = _points(1, 2)[0], _planes(3)
    c = torch.tensor(0.7, dtype=F64)
    fn = OPS[name]
    xr = x.clone().requires_grad_(True)
    out = fn(xr, z, r, c)
    rows = [torch.autograd.grad(out[k], xr, retain_graph=True)[0] for k in range(out.shape[-1])]
    expected = torch.stack(rows)
    torch.testing.assert_close(jacrev(lambda xi: fn(xi, z, r, c))(x), expected)
    torch.testing.assert_close(jacfwd(lambda xi: fn(xi, z, r, c))(x), expected)
    torch.testing.assert_close(grad(lambda xi: fn(xi, z, r, c).sum())(x), expected.sum(0))
    # the curvature's derivative too
    cr = c.clone().requires_grad_(True)
    expected_c = torch.autograd.grad(fn(x, z, r, cr).sum(), cr)[0]
    torch.testing.assert_close(grad(lambda ci: fn(x, z, r, ci).sum())(c), expected_c)


@pytest.mark.parametrize("name", sorted(OPS))
def test_gradgradcheck_with_a_tensor_curvature(name):
    x, (z, r) = _points(3, 4), _planes(5)
    c = torch.tensor(0.7, dtype=F64)
    fn = OPS[name]
    inputs = tuple(t.clone().requires_grad_(True) for t in (x, z, r, c))
    assert torch.autograd.gradgradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_per_sample_gradients_of_a_poincare_linear_layer():
    from hypgeo.nn import PoincareLinear

    torch.manual_seed(0)
    layer = PoincareLinear(D, K).double()
    x = _points(5, 6)
    params = {k: v.detach() for k, v in layer.named_parameters()}

    def loss(p, xi):
        return poincare.dist0(functional_call(layer, p, (xi.unsqueeze(0),))).sum()

    per_sample = vmap(grad(loss), in_dims=(None, 0))(params, x)
    for i in range(x.shape[0]):
        layer.zero_grad()
        poincare.dist0(layer(x[i : i + 1])).sum().backward()
        for k, p in layer.named_parameters():
            torch.testing.assert_close(per_sample[k][i], p.grad)

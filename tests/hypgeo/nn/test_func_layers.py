"""Every hypgeo.nn layer under torch.func: per-sample gradients with ``functional_call`` + ``vmap(grad(...))``
match a loop of ordinary backward passes, and the layers run under ``vmap``, ``jacrev``, ``jacfwd`` and
forward-mode AD (float64; fixed and learnable curvatures). The old hand-written autograd Functions made all of
these raise."""

import pytest
import torch
import torch.autograd.forward_ad as fwAD
from torch.func import functional_call, grad, jacfwd, jacrev, vmap

from tests.hypgeo.nn.layer_cases import F64, LAYERS, make_layer, node_points


def test_learnable_variants_learn_c():
    for name in ("ToPoincareLearnable", "FromPoincare"):
        assert "curvature.isp_c" in dict(make_layer(name).named_parameters())


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_per_sample_gradients_match_a_loop(name):
    layer = make_layer(name)
    xs = node_points(3)
    params = {k: v.detach() for k, v in layer.named_parameters()}
    buffers = dict(layer.named_buffers())

    def loss(p, x):
        return functional_call(layer, (p, buffers), (x.unsqueeze(0),)).square().sum()

    per_sample, per_sample_x = vmap(grad(loss, argnums=(0, 1)), in_dims=(None, 0))(params, xs)
    for i in range(xs.shape[0]):
        x = xs[i : i + 1].clone().requires_grad_(True)
        names, leaves = zip(*layer.named_parameters()) if params else ((), ())
        grads = torch.autograd.grad(layer(x).square().sum(), (x, *leaves))
        torch.testing.assert_close(per_sample_x[i], grads[0][0], rtol=1e-9, atol=1e-12)
        for k, g in zip(names, grads[1:]):
            torch.testing.assert_close(per_sample[k][i], g, rtol=1e-9, atol=1e-12, msg=lambda m, k=k: f"{k}: {m}")


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_vmap_and_jacobians_match_eager(name):
    layer = make_layer(name)
    xs = node_points(2, seed=2)
    ref = torch.stack([layer(xs[i : i + 1])[0] for i in range(2)])
    torch.testing.assert_close(vmap(lambda x: layer(x.unsqueeze(0))[0])(xs), ref, rtol=1e-10, atol=1e-12)
    x = xs[:1]
    eager = torch.autograd.functional.jacobian(layer, x)
    torch.testing.assert_close(jacrev(layer)(x), eager, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(jacfwd(layer)(x), eager, rtol=1e-9, atol=1e-12)
    t = torch.randn(x.shape, generator=torch.Generator().manual_seed(4), dtype=F64)
    with fwAD.dual_level():
        _, tangent = fwAD.unpack_dual(layer(fwAD.make_dual(x, t)))
    want = (eager.reshape(-1, x.numel()) @ t.reshape(-1)).reshape(tangent.shape)
    torch.testing.assert_close(tangent, want, rtol=1e-9, atol=1e-12)

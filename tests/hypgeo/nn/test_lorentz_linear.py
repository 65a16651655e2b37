"""LorentzLinear (HyboNet, Chen et al. 2022) and LorentzMLR (Bdeir et al. 2024) on the hyperboloid."""

import copy
import math

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from hypgeo import lorentz
from hypgeo.nn.lorentz_linear import LorentzLinear, LorentzMLR
from tests.hypgeo.nn.ball_kit import assert_grads_reach_every_parameter
from tests.hypgeo.nn.lorentz_kit import assert_on_sheet, far_lorentz, logit_error, tangent_error

D_IN, D_OUT, K = 6, 4, 5
BF16 = torch.finfo(torch.bfloat16).eps
F32 = torch.finfo(torch.float32).eps


def _linear(normalize=False, c=1.0, dtype=torch.float64, seed=0, bias=True):
    torch.manual_seed(seed)
    layer = LorentzLinear(D_IN, D_OUT, c=c, normalize=normalize, bias=bias).to(dtype)
    with torch.no_grad():  # a generic time column and offsets, so that the tests see them
        layer.weight[:, 0].normal_(0, 0.1)
        if layer.bias is not None:
            layer.bias.normal_(0, 0.2)
    return layer


def _mlr(c=1.0, dtype=torch.float64, seed=0):
    torch.manual_seed(seed)
    return LorentzMLR(D_IN, K, c=c).to(dtype)


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("shape", [(D_IN + 1,), (3, D_IN + 1), (2, 3, D_IN + 1)])
def test_linear_shapes_and_points_on_the_sheet(normalize, shape):
    for dtype in (torch.float32, torch.float64):
        for c in (0.5, 2.0):
            layer = _linear(normalize, c=c, dtype=dtype)
            y = layer(far_lorentz(shape, 8.0, c=c, dtype=dtype))
            assert y.shape == (*shape[:-1], D_OUT + 1) and y.dtype == dtype
            assert_on_sheet(y, c)


@pytest.mark.parametrize("c", [0.5, 1.0])
def test_plain_linear_is_a_linear_map_of_the_point_with_the_time_recomputed(c):
    layer = _linear(c=c)
    x = far_lorentz((7, D_IN + 1), 5.0, c=c, dtype=torch.float64)
    y = layer(x)
    torch.testing.assert_close(y[..., 1:], x @ layer.weight.t() + layer.bias, rtol=1e-14, atol=0)
    torch.testing.assert_close(y[..., 0], torch.sqrt(1.0 / c + (y[..., 1:] ** 2).sum(-1)), rtol=1e-15, atol=0)


@pytest.mark.parametrize("c", [0.5, 1.0])
def test_normalized_linear_follows_hybonet(c):
    layer = _linear(normalize=True, c=c)
    with torch.no_grad():
        layer.log_scale.fill_(math.log(3.0))
    x = far_lorentz((7, D_IN + 1), 5.0, c=c, dtype=torch.float64)
    out = x @ layer.weight.t() + layer.bias
    y = layer(x)
    torch.testing.assert_close(math.sqrt(c) * y[..., 0], 3.0 * torch.sigmoid(out[..., 0]) + 1.1, rtol=1e-14, atol=0)
    direction = out[..., 1:] / out[..., 1:].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(y[..., 1:] / y[..., 1:].norm(dim=-1, keepdim=True), direction, rtol=1e-14, atol=1e-15)
    # its radius is bounded by arcosh(lambda + 1.1) / sqrt(c) whatever the input
    far = layer(far_lorentz((50, D_IN + 1), 30.0, c=c, dtype=torch.float64) * 1e3).detach()
    assert float(lorentz.dist0(far, c=c).max()) <= math.acosh(3.0 + 1.1) / math.sqrt(c) + 1e-12


@pytest.mark.parametrize("normalize", [False, True])
def test_linear_reads_the_space_part_only(normalize):
    layer = _linear(normalize)
    x = far_lorentz((5, D_IN + 1), 4.0, dtype=torch.float64)
    moved = x.clone()
    moved[..., 0] = moved[..., 0] * 3.0 - 1.0
    torch.testing.assert_close(layer(moved), layer(x), rtol=0, atol=0)


@pytest.mark.parametrize("normalize", [False, True])
def test_linear_gradients_reach_every_parameter(normalize):
    layer = _linear(normalize)
    x = far_lorentz((4, 3, D_IN + 1), 4.0, dtype=torch.float64).requires_grad_()
    lorentz.logmap0(layer(x)).pow(2).sum().backward()
    assert_grads_reach_every_parameter(layer)
    assert torch.isfinite(x.grad).all() and x.grad[..., 1:].abs().sum() > 0


def test_mlr_gradients_reach_every_parameter():
    layer = _mlr()
    x = far_lorentz((4, 3, D_IN + 1), 4.0, dtype=torch.float64).requires_grad_()
    layer(x).pow(2).sum().backward()
    assert_grads_reach_every_parameter(layer)
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: LorentzLinear(0, 3), "in_features must be a positive int, got 0"),
        (lambda: LorentzLinear(3, True), "out_features must be a positive int, got True"),
        (lambda: LorentzLinear(3, 3, bias=1), "bias must be a bool, got 1"),
        (lambda: LorentzLinear(3, 3, normalize="yes"), "normalize must be a bool, got 'yes'"),
        (lambda: LorentzLinear(3, 3, c=-1.0), "-1.0"),
        (lambda: LorentzMLR(3, 0), "num_classes must be a positive int, got 0"),
        (lambda: LorentzMLR(2.5, 3), "in_features must be a positive int, got 2.5"),
        (lambda: LorentzMLR(3, 3, c=0.0), "0.0"),
    ],
)
def test_bad_constructor_arguments_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("make", [lambda: LorentzLinear(D_IN, D_OUT), lambda: LorentzMLR(D_IN, K)])
def test_bad_input_shapes_raise(make):
    layer = make()
    for bad in (torch.zeros(3, D_IN), torch.zeros(3, D_IN + 2), torch.zeros(())):
        with pytest.raises(ValueError, match=r"expected Lorentz points of shape \(\.\.\., 6 \+ 1\)"):
            layer(bad)


def _plane_point(a: float, z: torch.Tensor, c: float) -> torch.Tensor:
    """The point of the hyperplane nearest the origin: at signed distance ``a`` from it along ``z``."""
    zh = z / z.norm()
    sc = math.sqrt(c)
    return torch.cat([torch.tensor([math.cosh(sc * a)]), math.sinh(sc * a) * zh]).double() / sc


@pytest.mark.parametrize("c", [0.5, 1.0, 3.0])
def test_mlr_logit_is_norm_of_z_times_the_distance_found_by_a_search_along_the_hyperplane(c):
    """D = 2: the hyperplane is a geodesic, q(t) = cosh(sqrt(c) t) p + sinh(sqrt(c) t) e / sqrt(c) through its point p
    nearest the origin with unit tangent e (Euclidean-perpendicular to z, time 0); the distance from x to q(t) is
    convex in t (hyperbolic space is CAT(0)), so a ternary search finds its minimum. The logit must be
    +-|z| times that minimum, positive on the side z points to (beyond the hyperplane along z)."""
    torch.manual_seed(1)
    layer = LorentzMLR(2, 3, c=c).double()
    with torch.no_grad():
        layer.a.copy_(torch.tensor([0.7, -1.3, 0.0]))
        layer.z.copy_(torch.tensor([[1.5, -0.4], [0.2, 0.9], [-2.0, 0.3]]))
    x = far_lorentz((6, 3), 6.0, c=c, seed=3, dtype=torch.float64)
    logits = layer(x)
    for k in range(3):
        a, z = float(layer.a[k]), layer.z[k].detach()
        p = _plane_point(a, z, c)
        e = torch.tensor([0.0, -float(z[1]), float(z[0])]).double() / z.norm().double()
        sc = math.sqrt(c)

        def dist_at(t, xi):
            q = math.cosh(sc * t) * p + math.sinh(sc * t) / sc * e
            return float(lorentz.dist(xi, q, c=c))

        for i in range(x.shape[0]):
            lo, hi = -40.0 / sc, 40.0 / sc
            for _ in range(200):
                m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
                if dist_at(m1, x[i]) < dist_at(m2, x[i]):
                    hi = m2
                else:
                    lo = m1
            best = dist_at((lo + hi) / 2, x[i])
            # the side: sign of the Minkowski product with the normal w = (sinh(sqrt(c) a)|z|, cosh(sqrt(c) a) z)
            w = torch.cat([torch.tensor([math.sinh(sc * a) * float(z.norm())]), math.cosh(sc * a) * z.double()])
            side = math.copysign(1.0, float(lorentz.lorentz_inner(w, x[i])))
            assert float(logits[i, k]) == pytest.approx(side * float(z.norm()) * best, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("c", [0.5, 2.0])
def test_mlr_logit_matches_the_foot_of_the_perpendicular_in_any_dimension(c):
    """D = 6: the foot of the perpendicular from x to the hyperplane of unit normal n (<n, n>_L = 1) is
    p = (x - s n) / sqrt(1 + c s^2), s = <n, x>_L; p is on the sheet and on the hyperplane, and the logit is
    sign(s) |z| d(x, p)."""
    layer = _mlr(c=c, seed=2)
    with torch.no_grad():
        layer.a.mul_(3.0)
    x = far_lorentz((20, D_IN + 1), 7.0, c=c, seed=5, dtype=torch.float64)
    logits = layer(x)
    sc = math.sqrt(c)
    for k in range(K):
        a, z = layer.a[k].detach().double(), layer.z[k].detach().double()
        n = torch.cat([(torch.sinh(sc * a) * z.norm()).reshape(1), torch.cosh(sc * a) * z]) / z.norm()
        assert float(lorentz.lorentz_inner(n, n)) == pytest.approx(1.0, rel=1e-14)
        s = lorentz.lorentz_inner(n, x, keepdim=True)
        p = (x - s * n) / torch.sqrt(1.0 + c * s * s)
        torch.testing.assert_close(lorentz.lorentz_inner(p, p), torch.full((20,), -1.0 / c, dtype=torch.float64),
                                   rtol=1e-9, atol=0)
        assert float(lorentz.lorentz_inner(p, n).abs().max()) < 1e-9 * float(x[:, 0].max())
        expected = torch.sign(s[:, 0]) * z.norm() * lorentz.dist(x, p, c=c)
        torch.testing.assert_close(logits[:, k], expected, rtol=1e-9, atol=1e-12)


def test_mlr_class_with_zero_direction_has_logit_zero():
    layer = _mlr()
    with torch.no_grad():
        layer.z[1].zero_()
    logits = layer(far_lorentz((5, D_IN + 1), 4.0, dtype=torch.float64))
    assert torch.isfinite(logits).all() and bool((logits[:, 1] == 0).all())


@pytest.mark.parametrize("name", ["plain", "normalized", "mlr"])
def test_float32_layers_agree_with_float64_up_to_radius_15(name):
    make = {"plain": lambda: _linear(), "normalized": lambda: _linear(True), "mlr": lambda: _mlr()}[name]
    layer = make()
    x = far_lorentz((64, D_IN + 1), 15.0, seed=7, dtype=torch.float32)
    ref = layer(x.double())
    low = copy.deepcopy(layer).float()(x)
    assert low.dtype == torch.float32
    err = logit_error(low, ref) if name == "mlr" else tangent_error(low, ref)
    assert err <= 8 * F32, err / F32


@pytest.mark.parametrize("name", ["plain", "normalized", "mlr"])
@pytest.mark.parametrize("seed", [0, 1])
def test_bf16_autocast_keeps_float32_points_within_a_few_bf16_eps_of_float64_up_to_radius_15(name, seed):
    make = {"plain": lambda: _linear(seed=seed), "normalized": lambda: _linear(True, seed=seed),
            "mlr": lambda: _mlr(seed=seed)}[name]
    layer = make().float()
    x = far_lorentz((4, 8, D_IN + 1), 15.0, seed=seed + 2, dtype=torch.float32).requires_grad_()
    ref = copy.deepcopy(layer).double()(x.detach().double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = layer(x)
    assert y.dtype == torch.float32
    plain = layer(x.detach())
    error = logit_error if name == "mlr" else tangent_error
    low, full = error(y, ref), error(plain, ref)
    assert low <= 4 * BF16, (low / BF16, full / BF16)
    assert low <= full + 2 * BF16, (low / BF16, full / BF16)
    if name != "mlr":
        assert_on_sheet(y)
    scalar = y.sum() if name == "mlr" else lorentz.logmap0(y).sum()
    for g in torch.autograd.grad(scalar, [x, *layer.parameters()]):
        assert torch.isfinite(g).all()



def test_normalized_linear_goes_to_the_origin_where_its_direction_vanishes():
    """HyboNet's floor of |W x + b| at 1e-4: at W x + b = 0 the output is the origin with finite gradients (a
    float64 floor of 1e-150 gave NaN in float32), below the floor the space part is linear in W x + b."""
    torch.manual_seed(0)
    layer = LorentzLinear(D_IN, D_OUT, normalize=True, bias=False)  # weight[:, 0] = 0: the origin maps to W x = 0
    origin = lorentz.from_space(torch.zeros(3, D_IN)).requires_grad_()
    y = layer(origin)
    assert torch.equal(y[..., 1:], torch.zeros(3, D_OUT))
    for g in torch.autograd.grad(lorentz.logmap0(y).sum(), [origin, *layer.parameters()]):
        assert torch.isfinite(g).all()
    x = lorentz.from_space(torch.randn(3, D_IN, dtype=torch.float64) * 1e-7)
    s = x @ layer.weight[1:].double().t()
    assert float(s.norm(dim=-1).max()) < 1e-4
    u = torch.exp(layer.log_scale.double()) * torch.sigmoid(x @ layer.weight[:1].double().t()) + 0.1
    expected = torch.sqrt(u * (u + 2.0)) * s / 1e-4
    torch.testing.assert_close(layer.double()(x)[..., 1:], expected, rtol=1e-12, atol=0)


class _Products(TorchDispatchMode):
    """The operand dtypes of every matrix product that runs."""

    def __init__(self):
        super().__init__()
        self.dtypes = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.overloadpacket.__name__ in ("mm", "bmm", "addmm", "baddbmm"):
            self.dtypes.append(tuple(a.dtype for a in args if isinstance(a, torch.Tensor)))
        return func(*args, **(kwargs or {}))


def test_autocast_runs_the_linear_map_in_bf16_and_the_mlr_in_float64():
    x = far_lorentz((4, 8, D_IN + 1), 10.0, seed=3)
    seen = _Products()
    with torch.autocast("cpu", dtype=torch.bfloat16), seen:
        LorentzLinear(D_IN, D_OUT)(x)
    assert seen.dtypes and all(d == (torch.bfloat16,) * len(d) for d in seen.dtypes), seen.dtypes
    seen = _Products()
    with torch.autocast("cpu", dtype=torch.bfloat16), seen:
        LorentzMLR(D_IN, K)(x)
    assert seen.dtypes and all(set(d) == {torch.float64} for d in seen.dtypes), seen.dtypes

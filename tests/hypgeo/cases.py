"""The op cases the per-op tests of hypgeo.poincare share (gradients, second derivatives, compile, devices,
torch.func): one entry per op and input regime (a helper module, not a test module)."""

import torch

from hypgeo import poincare as P
from tests.hypgeo.strategies import ball_points, directions

F64 = torch.float64


def case_point(seed, shape=(3, 4), r=(0.0, 0.4, 2.5)):
    radii = torch.tensor(r, dtype=F64).reshape(-1, 1).expand(shape[0], 1)
    return ball_points(radii, directions(shape, seed, F64), 1.5)


def case_vector(seed, shape=(3, 4)):
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed), dtype=F64)


#: ``x, w -> exp_0(log_0(x) @ w)``: the Mobius version of a matrix product, made once as a user makes it
_MOBIUS_MATMUL = P.mobiusify(torch.matmul)

# each entry: (function of (*tensors, c), tensors); c is a leaf tensor so its gradient is checked too
CASES = {
    "mobius_add": (lambda x, y, c: P.mobius_add(x, y, c=c), (case_point(0), case_point(1))),
    "mobius_add_near_inverse": (lambda x, y, c: P.mobius_add(x, y, c=c), (case_point(0), -case_point(0) + 1e-3)),
    "mobius_sub": (lambda x, y, c: P.mobius_sub(x, y, c=c), (case_point(0), case_point(1))),
    "mobius_scalar_mul": (lambda r, x, c: P.mobius_scalar_mul(r, x, c=c), (torch.tensor([[0.7], [-1.3], [2.0]], dtype=F64), case_point(2))),
    "mobius_matvec": (lambda m, x, c: P.mobius_matvec(m, x, c=c), (case_vector(3, (5, 4)) / 3, case_point(4))),
    "mobius_coadd": (lambda x, y, c: P.mobius_coadd(x, y, c=c), (case_point(20), case_point(21))),
    "mobius_cosub": (lambda x, y, c: P.mobius_cosub(x, y, c=c), (case_point(22), case_point(23))),
    "mobius_pointwise_mul": (lambda w, x, c: P.mobius_pointwise_mul(w, x, c=c), (case_vector(24, (4,)), case_point(25))),
    "gyration": (lambda u, v, w, c: P.gyration(u, v, w, c=c), (case_point(5), case_point(6), case_vector(7))),
    "conformal_factor": (lambda x, c: P.conformal_factor(x, c=c), (case_point(8),)),
    "expmap": (lambda x, v, c: P.expmap(x, v, c=c), (case_point(9), case_vector(10))),
    "logmap": (lambda x, y, c: P.logmap(x, y, c=c), (case_point(11), case_point(12))),
    "expmap0": (lambda v, c: P.expmap0(v, c=c), (case_vector(13),)),
    "logmap0": (lambda y, c: P.logmap0(y, c=c), (case_point(14),)),
    "mobius_fn_apply": (lambda x, c: P.mobius_fn_apply(torch.tanh, x, c=c), (case_point(40),)),
    "mobiusify": (lambda x, w, c: _MOBIUS_MATMUL(x, w, c=c), (case_point(41), case_vector(42, (4, 5)) / 3)),
    "dist": (lambda x, y, c: P.dist(x, y, c=c), (case_point(15), case_point(16))),
    "dist0": (lambda x, c: P.dist0(x, c=c), (case_point(17),)),
    "cdist": (lambda x, y, c: P.cdist(x, y, c=c), (case_point(18), case_point(19, (2, 4), (0.3, 1.0)))),
    "parallel_transport": (lambda x, y, v, c: P.parallel_transport(x, y, v, c=c), (case_point(20), case_point(21), case_vector(22))),
    "transp0": (lambda y, v, c: P.transp0(y, v, c=c), (case_point(23), case_vector(24))),
    "inner": (lambda x, u, v, c: P.inner(x, u, v, c=c), (case_point(25), case_vector(26), case_vector(27))),
    "norm": (lambda x, u, c: P.norm(x, u, c=c), (case_point(28), case_vector(29))),
    "project": (lambda x, c: P.project(x, c=c, max_radius=1.0), (case_point(30) * 0.9,)),
    "geodesic": (lambda t, x, y, c: P.geodesic(t, x, y, c=c), (torch.tensor([[0.2], [0.5], [1.4]], dtype=F64), case_point(31), case_point(32))),
    "weighted_midpoint": (lambda x, w, c: P.weighted_midpoint(x, w, c=c), (case_point(33), torch.tensor([0.2, 1.0, 0.5], dtype=F64))),
    "dist2plane": (lambda x, p, a, c: P.dist2plane(x, p, a, c=c, signed=True), (case_point(34), case_point(35), case_vector(36))),
    "attention_midpoint": (
        lambda x, w, c: P.attention_midpoint(x, w, c=c),
        (torch.stack([case_point(37), case_point(38)]), torch.rand(2, 2, 3, generator=torch.Generator().manual_seed(39), dtype=F64) + 0.1),
    ),
}


def _off_origin(t, seed):
    """``t`` with its exactly-zero rows (vectors along the last axis) replaced by vectors of norm 0.05."""
    if t.dim() < 2:
        return t
    zero = torch.linalg.vector_norm(t, dim=-1, keepdim=True) == 0
    return torch.where(zero, 0.05 * directions(t.shape, seed, F64), t)


def second_order_inputs(name, c_shape):
    """``(fn, inputs)`` of the case ``name`` for second-order checks: points off the origin, a leaf curvature of
    shape ``c_shape`` broadcasting against the op."""
    fn, tensors = CASES[name]
    tensors = [_off_origin(t, 100 + i) for i, t in enumerate(tensors)]
    c = torch.full(c_shape, 1.5, dtype=F64)
    if name == "cdist" and c_shape:
        c = c.unsqueeze(-1)[:1]  # broadcasts against (..., N, M)
    if name == "attention_midpoint" and c_shape:
        c = c.unsqueeze(-1)[:2]  # one curvature per batch element, (2, 1, 1)
    return fn, tuple(t.clone().requires_grad_(True) for t in tensors) + (c.requires_grad_(True),)

"""geoopt's PoincareBall as an independent oracle for every hypgeo.poincare op (float64, moderate radii)."""

import math

import geoopt
import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import poincare as P
from tests.hypgeo.strategies import CURVATURES, points, shapes, tangents

F64 = torch.float64
TOL = dict(rtol=1e-8, atol=1e-10)


def pts(data, shape, c, r=3.0):
    """Points up to radius r / sqrt(c): geoopt itself loses digits further out (1 - c|x|^2 in float64)."""
    return data.draw(points(shape, c, max_r=r / math.sqrt(c)))


@given(data=st.data(), shape=shapes(), c=CURVATURES)
def test_matches_geoopt(data, shape, c):
    ball = geoopt.PoincareBall(c=torch.tensor(c, dtype=F64))
    x, y = pts(data, shape, c), pts(data, shape, c)
    # tangent vectors of Riemannian norm <= 3 / sqrt(c) at x, so results stay inside geoopt's boundary
    u, v = data.draw(tangents(shape, hi=0.5)), data.draw(tangents(shape))
    u = u / math.sqrt(c) / P.conformal_factor(x, c=c, keepdim=True)
    r = torch.tensor(1.7, dtype=F64)
    m = torch.randn(3, shape[-1], generator=torch.Generator().manual_seed(1), dtype=F64) / math.sqrt(shape[-1])
    cases = {
        "mobius_add": (P.mobius_add(x, y, c=c), ball.mobius_add(x, y)),
        "mobius_sub": (P.mobius_sub(x, y, c=c), ball.mobius_sub(x, y)),
        "mobius_scalar_mul": (P.mobius_scalar_mul(r, x, c=c), ball.mobius_scalar_mul(r, x)),
        "mobius_matvec": (P.mobius_matvec(m, x, c=c), ball.mobius_matvec(m, x)),
        "gyration": (P.gyration(x, y, u, c=c), ball.gyration(x, y, u)),
        "conformal_factor": (P.conformal_factor(x, c=c), ball.lambda_x(x)),
        "expmap": (P.expmap(x, u, c=c), ball.expmap(x, u)),
        "logmap": (P.logmap(x, y, c=c), ball.logmap(x, y)),
        "expmap0": (P.expmap0(2 * u, c=c), ball.expmap0(2 * u)),
        "logmap0": (P.logmap0(y, c=c), ball.logmap0(y)),
        "dist": (P.dist(x, y, c=c), ball.dist(x, y)),
        "dist0": (P.dist0(x, c=c), ball.dist0(x)),
        "parallel_transport": (P.parallel_transport(x, y, u, c=c), ball.transp(x, y, u)),
        "transp0": (P.transp0(y, u, c=c), ball.transp0(y, u)),
        "inner": (P.inner(x, u, v, c=c), ball.inner(x, u, v, keepdim=True).squeeze(-1)),
        "norm": (P.norm(x, u, c=c), ball.norm(x, u)),
        "geodesic": (P.geodesic(0.3, x, y, c=c), ball.geodesic(torch.tensor(0.3, dtype=F64), x, y)),
        "dist2plane": (P.dist2plane(x, y, u, c=c), ball.dist2plane(x, y, u)),
    }
    for name, (ours, ref) in cases.items():
        torch.testing.assert_close(ours, ref, **TOL, msg=lambda m, name=name: f"{name}: {m}")


@given(data=st.data(), b=st.integers(1, 3), n=st.integers(1, 6), d=st.integers(1, 16), c=CURVATURES)
def test_cdist_and_midpoint_match_geoopt(data, b, n, d, c):
    ball = geoopt.PoincareBall(c=torch.tensor(c, dtype=F64))
    x, y = pts(data, (b, n, d), c), pts(data, (b, n + 1, d), c)
    torch.testing.assert_close(P.cdist(x, y, c=c), ball.dist(x.unsqueeze(-2), y.unsqueeze(-3)), **TOL)
    w = torch.rand(b, n, generator=torch.Generator().manual_seed(n), dtype=F64) + 0.1
    torch.testing.assert_close(
        P.weighted_midpoint(x, w, c=c), ball.weighted_midpoint(x, w, reducedim=[-2], dim=-1), **TOL
    )

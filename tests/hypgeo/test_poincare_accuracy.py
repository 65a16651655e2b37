"""float32 accuracy of dist, dist0 and logmap0 against a 40-digit mpmath evaluation on the same float inputs.

Target (issue item 4): relative error <= 1e-5 at every hyperbolic radius up to 15 with default settings
(geoopt, measured on this machine: 5.8e-4 at radius 6, 2.8e-2 at 8, 4.5e-1 at 15 for dist).
"""

import math

import mpmath
import pytest
import torch

from hypgeo import poincare as P
from tests.hypgeo.strategies import ball_points, directions

mpmath.mp.dps = 40
RADII = [1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 15.0]
PER_RADIUS = 12
D = 8


def _mp(row, sc):
    return [mpmath.mpf(float(v)) * sc for v in row]


def _sq(v):
    return mpmath.fsum(a * a for a in v)


@pytest.mark.parametrize("c", [1.0, 0.3, 7.0])
def test_float32_relative_error_at_radii_up_to_15(c):
    sc = mpmath.sqrt(mpmath.mpf(c))
    radii = torch.tensor(RADII, dtype=torch.float64).repeat_interleave(PER_RADIUS)[:, None] / math.sqrt(c)
    x = ball_points(radii, directions((radii.shape[0], D), 1, torch.float32), c)
    # y: at the same radius, or half of it, in another direction
    ry = radii * torch.tensor([1.0, 0.5], dtype=torch.float64).repeat(radii.shape[0] // 2)[:, None]
    y = ball_points(ry, directions((radii.shape[0], D), 2, torch.float32), c)
    d, d0, l0 = P.dist(x, y, c=c), P.dist0(x, c=c), P.logmap0(x, c=c)
    worst = {"dist": 0.0, "dist0": 0.0, "logmap0": 0.0}
    for i in range(x.shape[0]):
        xs, ys = _mp(x[i], sc), _mp(y[i], sc)  # sqrt(c) x: the c = 1 picture
        gx, gy = 1 - _sq(xs), 1 - _sq(ys)
        diff = mpmath.sqrt(mpmath.fsum((a - b) ** 2 for a, b in zip(xs, ys)))
        ref_d = 2 * mpmath.asinh(diff / mpmath.sqrt(gx * gy)) / sc
        nx = mpmath.sqrt(_sq(xs))
        ref_d0 = 2 * mpmath.atanh(nx) / sc
        q = mpmath.atanh(nx) / nx  # logmap0(x) = q x
        ref_l0 = [q * mpmath.mpf(float(v)) for v in x[i]]
        worst["dist"] = max(worst["dist"], float(abs(d[i].item() - ref_d) / ref_d))
        worst["dist0"] = max(worst["dist0"], float(abs(d0[i].item() - ref_d0) / ref_d0))
        err = mpmath.sqrt(mpmath.fsum((l0[i, j].item() - ref_l0[j]) ** 2 for j in range(D)))
        worst["logmap0"] = max(worst["logmap0"], float(err / mpmath.sqrt(_sq(ref_l0))))
    print(f"c={c}: worst relative errors {worst}")
    assert max(worst.values()) <= 1e-5, worst

"""Long geodesics against a 50-digit mpmath evaluation: expmap and geodesic travel the whole way, dist2plane and
HypMLR stay accurate far from the origin.

Tolerance of a returned point ``y`` against the exact endpoint ``e`` (both measured exactly, from the rounded
coordinates of ``y``): its distance from the origin and from the start agree with those of ``e`` to
``max(1e-5 d, 2 K eps / (sqrt(c) g_e))``, ``K = 8``: the change of a distance when the coordinates move by
``K eps / sqrt(c)`` (a few ulps), i.e. the gap ``g_e = 1 - c|e|^2`` by a few ulps. Where the exact endpoint lies
beyond the dtype's boundary the result must saturate there (its gap within a few ulps of the boundary's).

On the code before issue 12: float32 expmap stopped about 18 units from its start (radius 10, inward step 25:
8.15 instead of 15), geodesic did the same, dist2plane stuck at 15.2 (truth 17.0) and HypMLR's float32 and
float64 argmax differed.
"""

from __future__ import annotations

import math

import mpmath as mp
import pytest
import torch
import torch.autograd.forward_ad as fwAD

from hypgeo import poincare as P
from hypgeo._limits import boundary_margin, max_radius, min_gap
from hypgeo.nn import HypMLR

mp.mp.dps = 50


@pytest.fixture(autouse=True)
def _fifty_digits():
    """50-digit mpmath for every test here, whatever another module set the process-wide precision to."""
    with mp.workdps(50):
        yield
F64 = torch.float64
K = 8

#: start radii (sqrt(c)-scaled) tested per dtype: float32 to 16 (its boundary is 16.6); float64 to 24, the radius
#: up to which a float64 point's own gap is known to 1e-5 (see docs/numerics.md: beyond it the norm's rounding)
START = {torch.float32: [0.0, 1.0, 5.0, 10.0, 14.0, 16.0], torch.float64: [0.0, 5.0, 12.0, 20.0, 24.0]}
#: float64 start radius for geodesics (between points, or through the origin) in a direction that is not a coordinate
#: axis: every float64 representation of a point at radius r is off the line by ~1e-16 e^r / 2 hyperbolic units
#: transversally, which grows by cosh(r) on the way to the origin; from radius 24 the far endpoint's radius is
#: 0.25 % off (measured), from 16 it is within 1e-5. Along coordinate axes (exact zeros) radius 24 is tested.
GENERIC_F64 = 16.0
LENGTHS = {torch.float32: [0.5, 5.0, 12.0, 18.0, 22.0, 25.0, 30.0, 32.0], torch.float64: [0.5, 10.0, 25.0, 38.0, 44.0, 48.0]}


def vec(t: torch.Tensor) -> list:
    return [mp.mpf(float(v)) for v in t.to(F64).tolist()]


def dot(a, b):
    return mp.fsum(p * q for p, q in zip(a, b))


def madd(x, y, c):
    xy, x2, y2 = dot(x, y), dot(x, x), dot(y, y)
    den = 1 + 2 * c * xy + c * c * x2 * y2
    return [((1 + 2 * c * xy + c * y2) * a + (1 - c * x2) * b) / den for a, b in zip(x, y)]


def mexpmap(x, v, c):
    nv = mp.sqrt(dot(v, v))
    if nv == 0:
        return list(x)
    lam = 2 / (1 - c * dot(x, x))
    sc = mp.sqrt(c)
    return madd(x, [mp.tanh(sc * lam * nv / 2) * a / (sc * nv) for a in v], c)


def mlogmap(x, y, c):
    u = madd([-a for a in x], y, c)
    nu = mp.sqrt(dot(u, u))
    if nu == 0:
        return [mp.mpf(0)] * len(x)
    lam = 2 / (1 - c * dot(x, x))
    sc = mp.sqrt(c)
    return [2 / (sc * lam) * mp.atanh(sc * nu) * a / nu for a in u]


def mdist(x, y, c):
    d = [a - b for a, b in zip(x, y)]
    g = (1 - c * dot(x, x)) * (1 - c * dot(y, y))
    return 2 / mp.sqrt(c) * mp.asinh(mp.sqrt(c) * mp.sqrt(dot(d, d)) / mp.sqrt(g))


def check_endpoint(y_ours: torch.Tensor, x, e, c: float, dtype: torch.dtype, what: str, extra: float = 0.0) -> None:
    """``y_ours`` (the op's result) against the exact endpoint ``e`` reached from ``x`` (mpmath vectors);
    ``extra``: an absolute slack added to the distances' tolerance (see :func:`start_slack`)."""
    y = vec(y_ours)
    g_e = 1 - c * dot(e, e)
    g_y = 1 - c * dot(y, y)
    assert g_y > 0, what
    eps = boundary_margin(dtype)
    if g_e <= min_gap(dtype) * (1 + 1e-6):  # the exact endpoint is beyond the boundary: saturate there
        assert g_y <= min_gap(dtype) + 4 * K * eps, (what, float(g_y), float(g_e))
        return
    slack = 2 * K * eps / (math.sqrt(c) * float(g_e))
    slack += extra
    zero = [mp.mpf(0)] * len(e)
    for name, a, b in (("from origin", mdist(zero, y, c), mdist(zero, e, c)), ("from start", mdist(x, y, c), mdist(x, e, c))):
        err, tol = abs(float(a - b)), max(1e-5 * float(b), slack)
        assert err <= tol, (what, name, float(a), float(b), err, tol)


def start_slack(x, c: float) -> float:
    """The change of a distance when the float64 start's gap ``1 - c|x|^2`` moves by a few ulps
    (``2 K eps / (sqrt(c) g_x)``): that gap is known only to the float64 rounding of ``c|x|^2``, 1e-3 of it at
    radius 30 (docs/numerics.md, limits)."""
    return 2 * K * boundary_margin(F64) / (math.sqrt(c) * float(1 - mp.mpf(c) * dot(x, x)))


def directions(kind: str, d: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    base = torch.zeros(d, dtype=F64)
    base[0] = 1.0
    if kind == "random":
        base = torch.randn(d, generator=g, dtype=F64)
        base /= base.norm()
    step = {"inward": -base, "outward": base}.get(kind)
    if kind == "random":
        step = torch.randn(d, generator=g, dtype=F64)
        step /= step.norm()
    if kind == "nearly-inward":
        step = -base + 1e-3 * torch.randn(d, generator=g, dtype=F64)
        step /= step.norm()
    return base, step


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("c", [1.0, 0.3, 4.0])
@pytest.mark.parametrize("kind", ["inward", "outward", "random", "nearly-inward"])
def test_expmap_travels_the_whole_geodesic(dtype, c, kind):
    sc = math.sqrt(c)
    for i, r0 in enumerate(START[dtype]):
        base, step = directions(kind, 4, seed=i)
        x = (math.tanh(r0 / 2) / sc * base).to(dtype)
        lam = float(P.conformal_factor(x.to(F64), c=c))
        for length in LENGTHS[dtype]:
            v = (step * (length / sc) / lam).to(dtype)
            y = P.expmap(x[None], v[None], c=c)[0]
            e = mexpmap(vec(x), vec(v), mp.mpf(c))
            check_endpoint(y, vec(x), e, c, dtype, f"r0={r0} L={length}")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("c", [1.0, 0.3])
def test_geodesic_travels_the_whole_way_and_extrapolates(dtype, c):
    sc = math.sqrt(c)
    g = torch.Generator().manual_seed(3)
    for kind in ("axis", "diameter", "random"):
        # float64 through (near) the origin in a generic direction: see GENERIC_F64
        top = GENERIC_F64 if dtype == F64 and kind != "axis" else START[dtype][-1]
        for r0, r1 in ((a, b) for a in (0.0, top / 2, top) for b in (1.0, top / 2, top)):
                u0 = torch.randn(4, generator=g, dtype=F64)
                if kind == "axis":
                    u0 = torch.eye(4, dtype=F64)[1]
                u0 /= u0.norm()
                u1 = -u0 if kind in ("axis", "diameter") else torch.randn(4, generator=g, dtype=F64)
                u1 /= u1.norm()
                x = (math.tanh(r0 / 2) / sc * u0).to(dtype)
                y = (math.tanh(r1 / 2) / sc * u1).to(dtype)
                u = mlogmap(vec(x), vec(y), mp.mpf(c))
                for t in (-1.0, 0.25, 0.75, 1.0, 1.5, 2.0, 3.0):
                    ours = P.geodesic(t, x[None], y[None], c=c)[0]
                    e = mexpmap(vec(x), [t * a for a in u], mp.mpf(c))
                    check_endpoint(ours, vec(x), e, c, dtype, f"r0={r0} r1={r1} {kind} t={t}")


@pytest.mark.parametrize("c,radii", [(1.0, (30.0, 36.0)), (4.0, (30.0, 36.0)), (0.3, (30.0,))])
@pytest.mark.parametrize("kind", ["inward", "outward", "random", "nearly-inward"])
def test_float64_expmap_travels_in_full_from_the_boundary_range(c, radii, kind):
    """float64 starts at radius 30 and 36 (the float64 boundary is 36.7; ``expmap0`` reaches 36.07), lengths to
    72: through the origin to the far side, and saturating beyond it; to within the rounding of the result and of
    the start's own gap (:func:`start_slack`). At radius 36 that rounding is the whole gap unless the squared norm is
    exact (c = 1 or 4 on a coordinate axis, where no slack is added); with c = 0.3 radius 30 is tested with the slack
    of its start's rounding (its gap is known to 1e-3)."""
    sc = math.sqrt(c)
    for i, r0 in enumerate(radii):
        base, step = directions(kind, 4, seed=10 + i)
        x = (math.tanh(r0 / 2) / sc * base).to(F64)
        lam = float(P.conformal_factor(x, c=c))
        for length in (0.5, 10.0, 25.0, 36.0, 48.0, 60.0, 72.0):
            v = step * (length / sc) / lam
            y = P.expmap(x[None], v[None], c=c)[0]
            e = mexpmap(vec(x), vec(v), mp.mpf(c))
            extra = start_slack(vec(x), c) if c == 0.3 else 0.0
            check_endpoint(y, vec(x), e, c, F64, f"r0={r0} L={length}", extra)


@pytest.mark.parametrize("c", [1.0, 4.0])
def test_float64_geodesic_from_radius_36_along_a_diameter(c):
    """Both ends at radius 36 on opposite sides of a diameter (a geodesic of length 72 through the origin), to
    within the rounding of the result (the ends' gaps are exact for c = 1 and 4 on an axis), plus 1e-12 absolute: the
    midpoint lands 5e-14 from the origin after the splits of the long step."""
    sc = math.sqrt(c)
    e = torch.eye(4, dtype=F64)[2]
    for r0, r1 in ((36.0, 36.0), (36.0, 18.0), (18.0, 36.0)):
        x = math.tanh(r0 / 2) / sc * e
        y = -math.tanh(r1 / 2) / sc * e
        u = mlogmap(vec(x), vec(y), mp.mpf(c))
        for t in (-1.0, 0.25, 0.5, 0.75, 1.0, 1.5):
            ours = P.geodesic(t, x[None], y[None], c=c)[0]
            e_t = mexpmap(vec(x), [t * a for a in u], mp.mpf(c))
            check_endpoint(ours, vec(x), e_t, c, F64, f"r0={r0} r1={r1} t={t}", 1e-12)


@pytest.mark.parametrize("kind", ["inward", "random", "nearly-inward"])
def test_float32_expmap_and_geodesic_travel_in_full_in_transformed_programs(kind):
    """Traced and transformed programs (torch.compile / export / torch.func / forward-mode AD: the reference form,
    without the eager recomputation of ill-conditioned rows) travel the whole way too. Old code: from radius 16 an
    inward step of 30 ended at radius 1.6 instead of 14.1."""
    for i, r0 in enumerate(START[torch.float32]):
        base, step = directions(kind, 4, seed=i)
        x = (math.tanh(r0 / 2) * base).to(torch.float32)
        lam = float(P.conformal_factor(x.to(F64)))
        for length in LENGTHS[torch.float32]:
            v = (step * length / lam).to(torch.float32)
            with fwAD.dual_level():  # inputs with tangents: the reference form runs
                xd, vd = fwAD.make_dual(x[None], torch.ones(1, 4)), fwAD.make_dual(v[None], torch.ones(1, 4))
                y = fwAD.unpack_dual(P.expmap(xd, vd)).primal[0]
                g = fwAD.unpack_dual(P.geodesic(0.5, xd, fwAD.make_dual(y[None], torch.ones(1, 4)))).primal[0]
            check_endpoint(y, vec(x), mexpmap(vec(x), vec(v), mp.mpf(1)), 1.0, torch.float32, f"r0={r0} L={length}")
            half = mexpmap(vec(x), [a / 2 for a in mlogmap(vec(x), vec(y), mp.mpf(1))], mp.mpf(1))
            check_endpoint(g, vec(x), half, 1.0, torch.float32, f"geodesic r0={r0} L={length}")


def mdist2plane(x, p, a, c):
    z = madd([-q for q in p], x, c)
    return mp.asinh(2 * mp.sqrt(c) * abs(dot(z, a)) / ((1 - c * dot(z, z)) * mp.sqrt(dot(a, a)))) / mp.sqrt(c)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("c", [1.0, 0.5])
def test_dist2plane_is_accurate_far_from_the_origin(dtype, c):
    sc = math.sqrt(c)
    g = torch.Generator().manual_seed(11)
    limit = {torch.float32: 16.0, torch.float64: 36.0}[dtype]
    top = START[dtype][-1]
    checked = 0
    for rp in (0.0, 3.0, top / 2, top):
        for rx in (0.5, 5.0, top / 2, top):
            for _ in range(4):
                up, ux, a = (torch.randn(5, generator=g, dtype=F64) for _ in range(3))
                p = (math.tanh(rp / 2) / sc * up / up.norm()).to(dtype)
                x = (math.tanh(rx / 2) / sc * ux / ux.norm()).to(dtype)
                a = a.to(dtype)
                exact = mdist2plane(vec(x), vec(p), vec(a), mp.mpf(c))
                if exact > limit / sc:
                    continue
                ours = float(P.dist2plane(x[None], p[None], a[None], c=c)[0])
                assert abs(ours - float(exact)) <= 1e-5 * float(exact) + 1e-12, (rp, rx, ours, float(exact))
                checked += 1
    assert checked > 40


def test_hypmlr_float32_and_float64_agree_on_every_argmax():
    torch.manual_seed(0)
    layer = HypMLR(6, 10, c=1.0).double()
    with torch.no_grad():
        layer.offset.copy_(torch.randn(10, 6, dtype=F64) * 3.0)  # gyroplanes through points out to radius ~15
        layer.offset.copy_(layer.offset.float().double())
        layer.normal.copy_(layer.normal.float().double())
    u = torch.randn(2000, 6, dtype=F64)
    r = torch.rand(2000, 1, dtype=F64) * 16.0
    x = (torch.tanh(r / 2) * u / u.norm(dim=-1, keepdim=True)).float()
    logits64 = layer(x.double())
    logits32 = layer.float()(x)
    top2 = logits64.topk(2, dim=-1).values
    clear = (top2[:, 0] - top2[:, 1]) > 1e-4 * top2[:, 0].abs().clamp_min(1.0)  # leave out exact near-ties
    assert clear.sum() > 1900
    assert torch.equal(logits32.argmax(-1)[clear], logits64.argmax(-1)[clear])
    rel = ((logits32.double() - logits64).abs() / logits64.abs().clamp_min(1.0)).max()
    assert rel < 1e-5, rel


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dist2plane_of_far_points_near_the_plane(dtype):
    """``x`` far from ``p`` (``d(p, x)`` beyond the dtype's boundary radius, where ``(-p) (+) x`` is not
    representable) but near the gyroplane: the old code capped ``(-p) (+) x`` at the boundary (float32: 15.2
    where the truth was 17.0)."""
    g = torch.Generator().manual_seed(5)
    # float64: points out to radius 20 (d(p, x) up to 40); from radius 24 the float64 rounding of the inner
    # products shows (measured 7e-4 relative): the distance then depends on the inputs' last bits (docs/numerics.md)
    top = {torch.float32: 15.0, torch.float64: 20.0}[dtype]
    far = {torch.float32: max_radius(1.0, torch.float32), torch.float64: 30.0}[dtype]
    limit = {torch.float32: 16.0, torch.float64: 36.0}[dtype]
    checked = 0
    for i in range(60):
        up = torch.randn(5, generator=g, dtype=F64)
        up /= up.norm()
        ux = -up + 0.3 * torch.randn(5, generator=g, dtype=F64)
        ux /= ux.norm()
        rp, rx = top * (0.5 + 0.5 * torch.rand(2, generator=g, dtype=F64))
        p = (math.tanh(float(rp) / 2) * up).to(dtype)
        x = (math.tanh(float(rx) / 2) * ux).to(dtype)
        z = madd([-q for q in vec(p)], vec(x), mp.mpf(1))
        nz = mp.sqrt(dot(z, z))
        zhat = [q / nz for q in z]
        q = vec(torch.randn(5, generator=g, dtype=F64))
        target = 1.0 + (limit - 2.0) * float(torch.rand((), generator=g))
        eta = (1 - nz * nz) * mp.sinh(target) / (2 * nz)  # <a, zhat> giving a distance of about `target`
        a_mp = [qi - (dot(q, zhat) - eta) * zi for qi, zi in zip(q, zhat)]
        a = torch.tensor([float(t) for t in a_mp], dtype=F64).to(dtype)
        exact = mdist2plane(vec(x), vec(p), vec(a), mp.mpf(1))
        if exact > limit or float(P.dist(p, x)) < far:
            continue
        ours = float(P.dist2plane(x, p, a))
        assert abs(ours - float(exact)) <= 1e-5 * float(exact), (i, ours, float(exact))
        checked += 1
    assert checked >= 20, checked


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_dist2plane_in_16_bit_is_right_to_its_rounding(dtype):
    """Old code: off by 3.5 (float16) / 5.9 (bfloat16) at radius 6, from (-p) (+) x capped at the 16-bit boundary.
    Now the distance is the exact one of the rounded inputs, rounded once to the dtype."""
    g = torch.Generator().manual_seed(9)
    top = {torch.float16: 6.0, torch.bfloat16: 4.5}[dtype]
    for _ in range(40):
        up, ux, a = (torch.randn(4, generator=g, dtype=F64) for _ in range(3))
        p = (math.tanh(top / 2) * up / up.norm()).to(dtype)
        x = (math.tanh(top / 2) * -ux / ux.norm()).to(dtype)
        a = a.to(dtype)
        exact = float(mdist2plane(vec(x), vec(p), vec(a), mp.mpf(1)))
        ours = float(P.dist2plane(x, p, a))
        assert abs(ours - exact) <= boundary_margin(dtype) * max(exact, 1e-3), (ours, exact)

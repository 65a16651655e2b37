"""hypgeo.distributions: accuracy of the log-densities and of the normaliser, and the samplers' accuracy and cost.

One run prints five markdown tables (and writes them with ``--out PATH``):

1. float32 ``log_prob`` against a 40-digit mpmath evaluation of the same float32 inputs, per hyperbolic distance
   r from ``loc`` (c = 1; ``loc`` at the origin or at distance 1 from it, random directions; wrapped normal
   D = 6 with random diagonal scales in [0.3, 3], Riemannian normal D = 5 with sigma in {0.05, 0.3, 1, 2.5}).
   Error: ``|lp - ref| / max(1, |ref|)``, the largest over the points.
2. The Riemannian normal's ``log Z`` (float64) against mpmath quadrature over ``sqrt(c) sigma`` in [1e-4, 4]
   (c = 1), the same error measure: hypgeo (series below the switch ``s*``, closed form above) beside the
   alternating closed form of Mathieu et al. (2019, appendix) evaluated alone in float64.
3. The Riemannian normal's radial sampler: ``|F(x) - u|`` with ``F`` the radial CDF by mpmath quadrature at the
   returned radius ``x`` for the uniform ``u`` it was given (half uniform, half in the tails), the largest over
   the draws, absolute and divided by the tail mass ``min(u, 1 - u)``.
4. The normaliser's once-per-dimension set-up time, D up to 1024.
5. Cost: ``rsample`` forward and forward + backward for a batch of B distributions, float32, median of
   ``--repeats`` after a warm-up call; geoopt's ``wrapped_normal`` (forward only) beside.

Usage::

    python -m benchmarks.distributions [--out runs/distributions.md] [--quick] [--repeats N] [--threads N]

``--quick`` uses tiny sizes (a smoke test, its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import time
from typing import Sequence

import geoopt
import mpmath
import torch

import hypgeo
from hypgeo import poincare as P
from hypgeo.distributions import RiemannianNormal, WrappedNormal

from benchmarks import timing_cli  # options, report head, printing and writing

F32, F64 = torch.float32, torch.float64
RADII = (0.5, 1.0, 2.0, 4.0, 8.0, 12.0, 15.0)
S_VALUES = (1e-4, 1e-3, 0.01, 0.03, 0.1, 0.3, 1.0, 2.0, 4.0)


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    per_radius: int = 24
    dims_log_z: tuple[int, ...] = (2, 3, 5, 10, 20, 64)
    sampler_cases: tuple[tuple[int, float], ...] = ((2, 0.01), (2, 1.0), (5, 0.05), (5, 1.0), (10, 0.3), (32, 0.5))
    sampler_draws: int = 200
    cost_batch: int = 256
    cost_dim: int = 16
    cost_samples: tuple[int, ...] = (1, 64)
    setup_dims: tuple[int, ...] = (16, 64, 256, 1024)
    repeats: int = 5
    mp_digits: int = 40


PRESETS = {
    "full": BenchConfig(),
    "quick": BenchConfig(
        per_radius=2, dims_log_z=(2, 5), sampler_cases=((3, 0.5),), sampler_draws=5, cost_batch=8,
        cost_samples=(1,), repeats=1, setup_dims=(16,),
    ),
}


# ------------------------------------------------------------------------------------------- mpmath references
def _mobius_add(x, y, c):
    xy = mpmath.fsum(a * b for a, b in zip(x, y))
    x2, y2 = mpmath.fsum(a * a for a in x), mpmath.fsum(b * b for b in y)
    den = 1 + 2 * c * xy + c * c * x2 * y2
    return [((1 + 2 * c * xy + c * y2) * a + (1 - c * x2) * b) / den for a, b in zip(x, y)]


def _normal_coordinates(mu, z, c):
    """``lambda_mu log_mu(z)`` and ``d(mu, z)`` from float tensors, in mpmath."""
    c = mpmath.mpf(c)
    w = _mobius_add([-mpmath.mpf(float(a)) for a in mu], [mpmath.mpf(float(b)) for b in z], c)
    nw = mpmath.sqrt(mpmath.fsum(a * a for a in w))
    r = 2 / mpmath.sqrt(c) * mpmath.atanh(mpmath.sqrt(c) * nw)
    return [r * a / nw for a in w], r


def _radial_density(d, sigma, c):
    """``x -> exp(-x^2/2) (sinh(sqrt(c) sigma x)/sqrt(c))^(d-1)`` (``x = r / sigma``) and its mode, in mpmath."""
    n, sc = d - 1, mpmath.sqrt(mpmath.mpf(c))
    s = sc * mpmath.mpf(sigma)
    if n == 0:
        return (lambda x: mpmath.exp(-x * x / 2)), mpmath.mpf(0)
    xm = mpmath.findroot(lambda x: x - n * s * mpmath.coth(s * x), max(math.sqrt(n), n * float(s)) + 0.1)
    return (lambda x: mpmath.exp(-x * x / 2 + n * mpmath.log(mpmath.sinh(s * x) / sc))), xm


def _breaks(xm, upto=None):
    pts = sorted({max(xm - k, mpmath.mpf(0)) for k in (40, 12, 6, 3, 1)} | {xm + k for k in (0, 1, 3, 6, 12, 40)})
    pts = ([mpmath.mpf(0)] if pts[0] > 0 else []) + pts
    return pts if upto is None else [p for p in pts if p < upto] + [mpmath.mpf(upto)]


def ref_log_z(d, sigma, c):
    f, xm = _radial_density(d, sigma, c)
    integral = mpmath.quad(f, _breaks(xm)) * mpmath.mpf(sigma)
    return mpmath.log(2 * mpmath.pi ** (mpmath.mpf(d) / 2) / mpmath.gamma(mpmath.mpf(d) / 2) * integral)


def ref_wrapped(mu, z, scale, c):
    u, r = _normal_coordinates(mu, z, c)
    s = [mpmath.mpf(float(v)) for v in scale]
    d = len(u)
    scr = mpmath.sqrt(mpmath.mpf(c)) * r
    g = -mpmath.fsum((a / b) ** 2 for a, b in zip(u, s)) / 2 - mpmath.fsum(mpmath.log(b) for b in s)
    return g - d * mpmath.log(2 * mpmath.pi) / 2 - (d - 1) * mpmath.log(mpmath.sinh(scr) / scr)


def _err(ours: float, ref) -> float:
    return abs(ours - float(ref)) / max(1.0, abs(float(ref)))


# ------------------------------------------------------------------------------------------------------ tables
def _points(n, d, radii, seed):
    """float32 ``loc`` (origin or distance 1 from it, alternating) and float32 points at ``radii`` from it."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(n, d, generator=g, dtype=F64)
    loc = u / u.norm(dim=-1, keepdim=True) * math.tanh(0.5) * (torch.arange(n) % 2)[:, None]
    v = torch.randn(n, d, generator=g, dtype=F64)
    v = v / v.norm(dim=-1, keepdim=True) * radii[:, None]
    z = P.expmap(loc, v / P.conformal_factor(loc, keepdim=True))
    return loc.to(F32), z.to(F32)


def log_prob_table(cfg: BenchConfig) -> list[dict]:
    rows = []
    for r in RADII:
        radii = torch.full((cfg.per_radius,), r, dtype=F64)
        loc, z = _points(cfg.per_radius, 6, radii, seed=int(100 * r))
        scale = (0.3 + 2.7 * torch.rand(cfg.per_radius, 6, generator=torch.Generator().manual_seed(1))).to(F32)
        lp = WrappedNormal(loc, scale).log_prob(z)
        wn = max(_err(float(lp[i]), ref_wrapped(loc[i], z[i], scale[i], 1.0)) for i in range(cfg.per_radius))
        loc5, z5 = _points(cfg.per_radius, 5, radii, seed=int(100 * r) + 1)
        sig = torch.tensor([0.05, 0.3, 1.0, 2.5], dtype=F32).repeat(cfg.per_radius)[: cfg.per_radius]
        lp5 = RiemannianNormal(loc5, sig).log_prob(z5)
        log_zs = {float(s): ref_log_z(5, float(s), 1.0) for s in sig.unique()}
        rn = 0.0
        for i in range(cfg.per_radius):
            _, dd = _normal_coordinates(loc5[i], z5[i], 1.0)
            ref = -(dd**2) / (2 * mpmath.mpf(float(sig[i])) ** 2) - log_zs[float(sig[i])]
            rn = max(rn, _err(float(lp5[i]), ref))
        rows.append({"r": r, "wrapped": wn, "riemannian": rn})
    return rows


def _naive_closed_form(d, s):
    """Mathieu et al.'s alternating sum for log Z, float64, alone (c = 1, sigma = s)."""
    n = d - 1
    k = torch.arange(n + 1, dtype=F64)
    a = n - 2.0 * k
    log_b = math.lgamma(n + 1) - torch.lgamma(k + 1) - torch.lgamma(n - k + 1)
    terms = (1 - 2 * (k % 2)) * torch.exp(log_b + (a * s) ** 2 / 2) * (1 + torch.erf(a * s / math.sqrt(2)))
    log_sphere = math.log(2.0) + 0.5 * d * math.log(math.pi) - math.lgamma(0.5 * d)
    return log_sphere - n * math.log(2.0) + math.log(s) + 0.5 * math.log(math.pi / 2) + math.log(float(terms.sum()))


def log_z_table(cfg: BenchConfig) -> list[dict]:
    rows = []
    for d in cfg.dims_log_z:
        ours, naive = 0.0, 0.0
        for s in S_VALUES:
            ref = ref_log_z(d, s, 1.0)
            log_z = RiemannianNormal(torch.zeros(d, dtype=F64), s).log_normalizer()
            ours = max(ours, _err(float(log_z), ref))
            try:
                naive = max(naive, _err(_naive_closed_form(d, s), ref))
            except ValueError:  # log of a sum that cancelled to <= 0
                naive = float("inf")
        s_star, terms = RiemannianNormal.normalizer_plan(d)
        rows.append({"d": d, "s_star": s_star, "terms": terms, "hypgeo": ours, "naive": naive})
    return rows


def sampler_table(cfg: BenchConfig) -> list[dict]:
    rows = []
    gen = torch.Generator().manual_seed(0)
    for d, s in cfg.sampler_cases:
        # half uniform, half in the tails (u or 1 - u log-uniform in [1e-6, 1])
        half = cfg.sampler_draws // 2
        tail = 10 ** (-6 * torch.rand(half, generator=gen, dtype=F64))
        tail = torch.where(torch.arange(half) % 2 == 0, tail, 1 - tail)
        u = torch.cat([torch.rand(cfg.sampler_draws - half, generator=gen, dtype=F64), tail])[:, None]
        # x = r / sigma: the radii the sampler gives these uniforms (c = 1, so sigma = s)
        x = RiemannianNormal(torch.zeros(d, dtype=F64), s).radius_icdf(u[:, 0]) / s
        f, xm = _radial_density(d, s, 1.0)
        total = mpmath.quad(f, _breaks(xm))
        errs = [
            (abs(float(mpmath.quad(f, _breaks(xm, upto=mpmath.mpf(float(x[i])))) / total) - float(u[i, 0])),
             min(float(u[i, 0]), 1 - float(u[i, 0])))
            for i in range(cfg.sampler_draws)
        ]
        rows.append({"d": d, "s": s, "err": max(e for e, _ in errs), "rel": max(e / t for e, t in errs)})
    return rows


def setup_table(cfg: BenchConfig) -> list[dict]:
    """The once-per-dimension set-up of the normaliser (the switch and the series coefficients), uncached."""
    rows = []
    for d in cfg.setup_dims:
        t0 = time.perf_counter()
        s_star, terms = RiemannianNormal.normalizer_plan(d, cached=False)
        rows.append({"d": d, "s_star": s_star, "terms": terms, "seconds": time.perf_counter() - t0})
    return rows


def _median_time(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def cost_table(cfg: BenchConfig) -> list[dict]:
    b, d = cfg.cost_batch, cfg.cost_dim
    torch.manual_seed(0)
    loc = P.expmap0(torch.randn(b, d) * 0.3)
    ball = geoopt.PoincareBall(c=1.0)
    rows = []
    for n in cfg.cost_samples:
        row = {"samples": n}
        for name, make in (
            ("wrapped", lambda lc, sc: WrappedNormal(lc, sc[:, None].expand(b, d))),
            ("riemannian", lambda lc, sc: RiemannianNormal(lc, sc)),
        ):
            lc = loc.clone().requires_grad_()
            sc = torch.full((b,), 0.5, requires_grad=True)
            row[name] = _median_time(lambda: make(lc, sc).rsample((n,)), cfg.repeats)
            row[name + "_bwd"] = _median_time(lambda: make(lc, sc).rsample((n,)).sum().backward(), cfg.repeats)
        row["geoopt"] = _median_time(lambda: ball.wrapped_normal(n, b, d, mean=loc, std=0.5), cfg.repeats)
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------------------------ report
def render(cfg, lp, lz, setup, smp, cost, command, started, machine) -> str:
    lines = timing_cli.report_head("hypgeo.distributions: accuracy and cost", command, started, machine) + [
        f"## float32 log_prob against {cfg.mp_digits}-digit mpmath (c = 1, {cfg.per_radius} points per distance)",
        "",
        "Largest `|lp - ref| / max(1, |ref|)`; r = distance of the point from `loc`.",
        "",
        "| r | WrappedNormal (D = 6) | RiemannianNormal (D = 5) |",
        "|---|---|---|",
    ]
    lines += [f"| {row['r']:g} | {row['wrapped']:.1e} | {row['riemannian']:.1e} |" for row in lp]
    lines += [
        "",
        f"## Riemannian normal: float64 log Z against mpmath quadrature, sqrt(c) sigma in {list(S_VALUES)}",
        "",
        "Largest `|logZ - ref| / max(1, |ref|)`. `s*`: switch from the power series to the closed form; `terms`: "
        "series terms. `closed form alone`: Mathieu et al.'s alternating sum evaluated in float64 for every s "
        "(inf: it cancelled to a non-positive number).",
        "",
        "| D | s* | terms | hypgeo | closed form alone |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['d']} | {r['s_star']:.3g} | {r['terms']} | {r['hypgeo']:.1e} | {r['naive']:.1e} |" for r in lz
    ]
    lines += [
        "",
        "## Riemannian normal: set-up per dimension (once, then cached)",
        "",
        "| D | s* | terms | seconds |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r['d']} | {r['s_star']:.3g} | {r['terms']} | {r['seconds']:.2f} |" for r in setup]
    lines += [
        "",
        f"## Radial sampler: largest |F(x) - u| over {cfg.sampler_draws} draws (F by mpmath quadrature, c = 1)",
        "",
        "Half the u uniform, half in the tails (u or 1 - u log-uniform in [1e-6, 1]); the last column divides the "
        "error by min(u, 1 - u), the tail mass.",
        "",
        "| D | sqrt(c) sigma | max abs(F(x) - u) | max abs(F(x) - u) / min(u, 1 - u) |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r['d']} | {r['s']:g} | {r['err']:.1e} | {r['rel']:.1e} |" for r in smp]
    lines += [
        "",
        f"## rsample cost (float32, B = {cfg.cost_batch} distributions, D = {cfg.cost_dim}, median of "
        f"{cfg.repeats} after one warm-up call)",
        "",
        "| samples per distribution | WrappedNormal ms | + backward ms | RiemannianNormal ms | + backward ms "
        "| geoopt wrapped_normal ms |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['samples']} | {1e3 * r['wrapped']:.2f} | {1e3 * r['wrapped_bwd']:.2f} | {1e3 * r['riemannian']:.2f} "
        f"| {1e3 * r['riemannian_bwd']:.2f} | {1e3 * r['geoopt']:.2f} |"
        for r in cost
    ]
    return "\n".join(lines) + "\n"


def run(cfg: BenchConfig, command: str) -> str:
    started = timing_cli.now()
    machine = timing_cli.machine(geoopt, hypgeo)
    with mpmath.workdps(cfg.mp_digits):
        lp, lz, smp = log_prob_table(cfg), log_z_table(cfg), sampler_table(cfg)
    return render(cfg, lp, lz, setup_table(cfg), smp, cost_table(cfg), command, started, machine)


def main(argv: Sequence[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    timing_cli.add_options(parser, repeats_help="timing repeats (median reported)")
    args = timing_cli.parse(parser, argv)
    report = run(timing_cli.preset(PRESETS, args), timing_cli.command(__file__, argv))
    return timing_cli.publish(report, args.out)


if __name__ == "__main__":
    main()

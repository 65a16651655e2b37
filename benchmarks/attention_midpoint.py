"""Forward + backward time of DualSpaceAttention's geodesic branch, with the gyromidpoint by matrix products
(``poincare.attention_midpoint``, what ``HyperbolicAttention`` uses) and by the broadcast formula it replaced
(``poincare.weighted_midpoint(v.unsqueeze(-3), weights)``, a ``(B, H, N, N, d)`` product), beside the paper branch.

For each size the script builds one ``DualSpaceAttention(hyperbolic="ball_coordinates")`` (the paper branch) and one
``DualSpaceAttention(hyperbolic="geodesic")`` (c = 0.1, the published curvature, and the preset's attention
style) and times ``layer(x).square().sum().backward()`` on l2-normalised float32 nodes ``x: (B, N, C)``, three
variants: paper; geodesic with the old formula (``poincare.attention_midpoint`` swapped, for the duration of the
call, for a function that evaluates the old broadcast, the same layer and weights); geodesic as shipped. The
variants alternate within every repeat (rotating the order) so they see the same machine load; reported: the
median of ``--repeats`` after two warm-up calls, the ratios, and the largest difference between the two geodesic
outputs (a check that the swap computed the same function).

Sizes (``--sizes``): ``paper`` is the paper preset's fusion layer (batch 8, 89 fused nodes, C = 512, 8 heads,
style "plain", the paper's), ``tiny`` the tiny preset's (batch 16, 46 nodes, C = 128, 4 heads, style "layernorm_relu",
the published code's).

Usage::

    python -m benchmarks.attention_midpoint [--sizes paper tiny] [--repeats N] [--threads N] [--device cpu]
        [--out PATH] [--quick]

``--quick`` uses tiny sizes and two repeats (a smoke test, its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import statistics
import time
from typing import Callable, Iterator, Sequence

import torch

import hypgeo
from hypgeo import poincare
from hypgeo.nn import DualSpaceAttention

from benchmarks import timing_cli  # options, report head, printing and writing

WARMUP = 2
VARIANTS = ("paper", "geodesic_old", "geodesic_new")


@dataclasses.dataclass(frozen=True)
class Size:
    """One fusion-layer size."""

    batch: int
    nodes: int
    dim: int
    heads: int
    style: str


SIZES = {
    "paper": Size(batch=8, nodes=89, dim=512, heads=8, style="plain"),
    "tiny": Size(batch=16, nodes=46, dim=128, heads=4, style="layernorm_relu"),
}
QUICK = Size(batch=2, nodes=10, dim=16, heads=2, style="plain")


def _old_midpoint(x: torch.Tensor, weights: torch.Tensor, *, c: float | torch.Tensor = 1.0) -> torch.Tensor:
    """The aggregation HyperbolicAttention used before attention_midpoint: one (..., M, N, D) broadcast."""
    _old_midpoint.calls += 1
    return poincare.weighted_midpoint(x.unsqueeze(-3), weights, c=c)


_old_midpoint.calls = 0


@contextlib.contextmanager
def old_formula() -> Iterator[None]:
    """Within the block, ``poincare.attention_midpoint`` (looked up by HyperbolicAttention at call time) is the old
    broadcast formula."""
    new = poincare.attention_midpoint
    poincare.attention_midpoint = _old_midpoint
    try:
        yield
    finally:
        poincare.attention_midpoint = new


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn: Callable[[], torch.Tensor], params: Sequence[torch.nn.Parameter], device: torch.device) -> float:
    for p in params:
        p.grad = None
    _sync(device)
    start = time.perf_counter()
    fn().square().sum().backward()
    _sync(device)
    return time.perf_counter() - start


def measure(name: str, size: Size, repeats: int, device: torch.device, seed: int = 0) -> dict:
    """Median forward+backward seconds of the three variants at ``size``, their ratios, the old/new output gap."""
    torch.manual_seed(seed)
    common = dict(heads=size.heads, c=0.1, style=size.style)
    paper = DualSpaceAttention(size.dim, hyperbolic="ball_coordinates", **common).to(device)
    geodesic = DualSpaceAttention(size.dim, hyperbolic="geodesic", **common).to(device)
    gen = torch.Generator().manual_seed(seed + 1)
    x = torch.nn.functional.normalize(torch.randn(size.batch, size.nodes, size.dim, generator=gen), dim=-1).to(device)

    def run_old() -> torch.Tensor:
        with old_formula():
            return geodesic(x)

    calls = {"paper": lambda: paper(x), "geodesic_old": run_old, "geodesic_new": lambda: geodesic(x)}
    params = {"paper": list(paper.parameters()), "geodesic_old": list(geodesic.parameters())}
    params["geodesic_new"] = params["geodesic_old"]
    before = _old_midpoint.calls
    with torch.no_grad():
        gap = (run_old() - geodesic(x)).abs().max().item()
    if _old_midpoint.calls == before:
        raise RuntimeError("the old formula was not called: HyperbolicAttention no longer uses poincare.attention_midpoint")
    times: dict[str, list[float]] = {v: [] for v in VARIANTS}
    for rep in range(WARMUP + repeats):
        k = rep % len(VARIANTS)
        for v in VARIANTS[k:] + VARIANTS[:k]:
            t = _time(calls[v], params[v], device)
            if rep >= WARMUP:
                times[v].append(t)
    med = {v: statistics.median(ts) for v, ts in times.items()}
    return {"name": name, "size": size, **med, "max_gap": gap}


def render(rows: list[dict], repeats: int, command: str, started: str, machine: str) -> str:
    title = "DualSpaceAttention: geodesic branch (gyromidpoint by matmul vs broadcast) beside the paper branch"
    lines = timing_cli.report_head(title, command, started, machine) + [
        f"Forward + backward of the whole layer, float32, median of {repeats} after {WARMUP} warm-up calls, the "
        "variants alternating in one process. `old`: the geodesic branch with the broadcast "
        "`weighted_midpoint(v.unsqueeze(-3), w)`; `new`: with `attention_midpoint` (shipped).",
        "",
        "| size | B | N | C | heads | paper ms | geodesic old ms | geodesic new ms | old / paper | new / paper "
        "| old / new | max abs(old - new) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["size"]
        p, o, n = r["paper"], r["geodesic_old"], r["geodesic_new"]
        lines.append(
            f"| {r['name']} | {s.batch} | {s.nodes} | {s.dim} | {s.heads} | {1e3 * p:.1f} | {1e3 * o:.1f} | "
            f"{1e3 * n:.1f} | {o / p:.2f}x | {n / p:.2f}x | {o / n:.2f}x | {r['max_gap']:.1e} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", choices=sorted(SIZES), default=["paper", "tiny"])
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    timing_cli.add_options(parser, repeats_help="timed repeats (median reported); default 7 (2 with --quick)")
    args = timing_cli.parse(parser, argv)
    repeats = args.repeats if args.repeats is not None else (2 if args.quick else 7)
    device = torch.device(args.device)
    sizes = {"quick": QUICK} if args.quick else {k: SIZES[k] for k in args.sizes}
    command = timing_cli.command(__file__, argv)
    started, machine = timing_cli.now(), timing_cli.machine(hypgeo, device=device)
    rows = [measure(name, size, repeats, device) for name, size in sizes.items()]
    return timing_cli.publish(render(rows, repeats, command, started, machine), args.out)


if __name__ == "__main__":
    main()

"""What composing with PyTorch costs: each op of the geometry table in eager code, under ``torch.func.vjp`` and
compiled, forward + backward.

In plain eager code hypgeo's row-wise ops run their fast autograd Functions; under ``torch.func`` transforms,
``torch.compile``, ``torch.export`` and ``torch.jit.trace`` they run the reference form (plain differentiable torch
ops, no read of tensor values on the host; docs/numerics.md, "Composing with PyTorch, as tested"). This script
times, on the geometry benchmark's inputs (262,144 x 64 float32 points at hyperbolic radii spread over [0, 5]):

- ``eager``: ``op(*inputs)``, then ``backward`` of ``(out * w).sum()`` (the fast form);
- ``vjp``: ``torch.func.vjp(op, *inputs)`` and its pullback of ``w`` (the reference form, as every ``torch.func``
  transform runs it);
- ``compile``: ``torch.compile(op, fullgraph=True)`` (inductor), then backward as in ``eager``; the first call,
  which compiles, is timed apart (``compile s``);
- ``geoopt``: geoopt's ``PoincareBall`` method, eager, for scale.

Medians of ``--repeats`` after two warm-up calls, the modes alternating in order within every repeat so they see the
same machine load.

Usage::

    python -m benchmarks.transform_cost [--threads N] [--repeats 5] [--rows 262144] [--no-compile] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from typing import Callable

import geoopt
import torch

from hypgeo import poincare

from benchmarks import timing_cli  # options, report head, printing and writing

OPS: dict[str, tuple[tuple[str, ...], Callable, Callable]] = {
    # name -> (inputs, hypgeo op, geoopt method of a ball)
    "mobius_add": (("x", "y"), lambda x, y: poincare.mobius_add(x, y), lambda b, x, y: b.mobius_add(x, y)),
    "expmap": (("x", "u"), lambda x, u: poincare.expmap(x, u), lambda b, x, u: b.expmap(x, u)),
    "expmap0": (("u",), lambda u: poincare.expmap0(u), lambda b, u: b.expmap0(u)),
    "logmap0": (("x",), lambda x: poincare.logmap0(x), lambda b, x: b.logmap0(x)),
    "dist": (("x", "y"), lambda x, y: poincare.dist(x, y), lambda b, x, y: b.dist(x, y)),
}
WARMUP = 2


def inputs(rows: int, dim: int, seed: int = 2) -> dict[str, torch.Tensor]:
    """Float32 points at hyperbolic radii uniform in [0, 5] and tangent vectors of scale 0.5, ``(rows, dim)``."""
    gen = torch.Generator().manual_seed(seed)

    def point() -> torch.Tensor:
        v = torch.randn(rows, dim, generator=gen)
        r = torch.rand(rows, 1, generator=gen) * 5.0
        return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True) * torch.tanh(r / 2)

    return {"x": point(), "y": point(), "u": torch.randn(rows, dim, generator=gen) * 0.5}


def _timed(fn: Callable[[], None]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def mode_calls(name: str, t: dict[str, torch.Tensor], compile_: bool) -> tuple[dict[str, Callable[[], None]], float | None]:
    """One forward + backward per mode for op ``name``, and the seconds the compiling call took (None without
    ``compile_``)."""
    names, op, geo = OPS[name]
    leaves = [t[k].clone().requires_grad_(True) for k in names]
    plain = [t[k] for k in names]
    w = torch.randn(op(*plain).shape, generator=torch.Generator().manual_seed(5))
    ball = geoopt.PoincareBall()

    def backward(fn: Callable) -> None:
        for leaf in leaves:
            leaf.grad = None
        (fn(*leaves) * w).sum().backward()

    def vjp() -> None:
        _, pullback = torch.func.vjp(op, *plain)
        pullback(w)

    calls = {"eager": lambda: backward(op), "vjp": vjp, "geoopt": lambda: backward(lambda *a: geo(ball, *a))}
    compile_s = None
    if compile_:
        compiled = torch.compile(op, fullgraph=True)
        compile_s = _timed(lambda: backward(compiled))
        calls["compile"] = lambda: backward(compiled)
    return calls, compile_s


def measure(rows: int, dim: int, repeats: int, compile_: bool) -> list[dict]:
    """``[{"op", mode: median seconds, ..., "compile_s"}]`` for every op."""
    t = inputs(rows, dim)
    results = []
    for name in OPS:
        calls, compile_s = mode_calls(name, t, compile_)
        times: dict[str, list[float]] = {m: [] for m in calls}
        order = list(calls)
        for rep in range(WARMUP + repeats):
            for mode in order if rep % 2 == 0 else reversed(order):
                seconds = _timed(calls[mode])
                if rep >= WARMUP:
                    times[mode].append(seconds)
        results.append({"op": name, **{m: statistics.median(v) for m, v in times.items()}, "compile_s": compile_s})
    return results


def render(results: list[dict], command: str, rows: int, dim: int, repeats: int) -> str:
    modes = [m for m in ("eager", "vjp", "compile", "geoopt") if m in results[0]]
    load = f"{os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else "n/a"
    machine = (
        f"{platform.processor() or platform.machine()}, torch {torch.__version__} (intra-op threads: "
        f"{torch.get_num_threads()}), geoopt {geoopt.__version__}; 1-minute load average at the end: {load}"
    )
    title = "What composing with PyTorch costs: hypgeo's ops eager, under torch.func.vjp and compiled"
    lines = timing_cli.report_head(title, command, timing_cli.now(), machine) + [
        f"Forward + backward, {rows:,} x {dim} float32, median of {repeats} after {WARMUP} warm-up calls (ms); "
        "`x / eager` is the mode's time over the eager fast form's.",
        "",
        "| op | " + " | ".join(f"{m} ms" for m in modes) + " | "
        + " | ".join(f"{m} / eager" for m in modes if m != "eager")
        + (" | compile s |" if "compile" in modes else " |"),
        "|---|" + "---:|" * (2 * len(modes) - 1 + ("compile" in modes)),
    ]
    for r in results:
        cells = [f"{1e3 * r[m]:.1f}" for m in modes] + [f"{r[m] / r['eager']:.2f}x" for m in modes if m != "eager"]
        if "compile" in modes:
            cells.append(f"{r['compile_s']:.1f}")
        lines.append(f"| {r['op']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=262_144)
    parser.add_argument("--dim", type=int, default=64)
    parser.add_argument("--no-compile", action="store_true", help="leave out the compiled mode")
    timing_cli.add_options(parser, quick=False, repeats=5, repeats_help="timed repeats per mode (median reported)")
    args = timing_cli.parse(parser, argv, "rows", "dim")
    results = measure(args.rows, args.dim, args.repeats, not args.no_compile)
    return timing_cli.publish(render(results, timing_cli.command(__file__, argv), args.rows, args.dim, args.repeats),
                              args.out)


if __name__ == "__main__":
    main()

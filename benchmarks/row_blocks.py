"""hypgeo's row blocks against the one-piece evaluation of the same ops, beside geoopt, interleaved in one process.

With more than one intra-op thread, hypgeo evaluates the per-row float64 sections of an op on more than 32,768
rows in row blocks (``hypgeo._rowwise._row_blocks``: each per-row op then runs on the calling thread instead of
being an ATen parallel region). This script times forward + backward of the speed table's ops
(``benchmarks/geometry.py``: same inputs, same timer) three ways, rotating the order within every repeat so all
three see the same machine load: geoopt, hypgeo with blocks, and hypgeo in one piece (the block size raised
beyond the row count for those calls). It reports medians, the ratios geoopt / hypgeo for both variants, and how
many per-row float64 calls above ATen's grain size each hypgeo variant makes (counted with a dispatch mode).

Usage::

    python -m benchmarks.row_blocks [--threads 2] [--rows 262144] [--repeats 5] [--out PATH]

With ``--threads 1`` no op is blocked and the two hypgeo variants are the same code.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
from typing import Sequence

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from hypgeo.poincare import row_block_size

from benchmarks import geometry  # its inputs, calls and timer
from benchmarks import timing_cli  # options, printing and writing


def _one_piece():
    """The block size raised beyond any row count: each op evaluated in one piece."""
    return row_block_size(1 << 62)


class _RowOpCounter(TorchDispatchMode):
    """Counts the ATen calls that compute a float64 per-row tensor ``(..., 1)`` of more than 32,768 elements (ATen's
    grain size: each such call is a parallel region when there is more than one thread); views and calls writing
    into an input are not counted."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if (
            isinstance(out, torch.Tensor)
            and out.dtype == torch.float64
            and out.dim() > 0
            and out.shape[-1] == 1
            and out.numel() > 32_768
            and not any(isinstance(a, torch.Tensor) and a.untyped_storage().data_ptr() == out.untyped_storage().data_ptr() for a in args)
        ):
            self.count += 1
        return out


def count_row_ops(rows: int) -> dict[str, dict[str, int]]:
    """Per op: how many per-row float64 calls above the grain size one forward + backward makes, in blocks and in
    one piece (the same inputs as :func:`measure`)."""
    geo = geometry
    cfg = geo.BenchConfig(speed_rows=rows)
    ball = geo.make_balls(torch.float32)["hypgeo"]
    inputs = {k: v.requires_grad_(True) for k, v in geo._speed_inputs(cfg).items()}
    counts: dict[str, dict[str, int]] = {}
    for op in geo.CORE_OPS:
        counts[op] = {}
        for name, sizing in (("blocks", contextlib.nullcontext), ("one piece", _one_piece)):
            with sizing(), _RowOpCounter() as counter:
                geo._speed_call(ball, op, inputs)().sum().backward()
            counts[op][name] = counter.count
    return counts


def measure(rows: int, repeats: int) -> list[dict]:
    """Median forward+backward seconds per op for geoopt, hypgeo in blocks and hypgeo in one piece."""
    geo = geometry
    cfg = geo.BenchConfig(speed_rows=rows, repeats=repeats)
    balls = geo.make_balls(torch.float32)
    inputs = {k: v.requires_grad_(True) for k, v in geo._speed_inputs(cfg).items()}
    leaves = list(inputs.values())
    variants = [("geoopt", balls["geoopt"], contextlib.nullcontext), ("blocks", balls["hypgeo"], contextlib.nullcontext),
                ("one piece", balls["hypgeo"], _one_piece)]
    results = []
    for op in geo.CORE_OPS:
        times: dict[str, list[float]] = {name: [] for name, _, _ in variants}
        for rep in range(geo.WARMUP + repeats):
            for name, ball, sizing in variants[rep % 3 :] + variants[: rep % 3]:
                with sizing():
                    t = geo._time_forward_backward(geo._speed_call(ball, op, inputs), leaves)
                if rep >= geo.WARMUP:
                    times[name].append(t)
        results.append({"op": op, **{name: statistics.median(ts) for name, ts in times.items()}})
    return results


def render(
    results: list[dict], counts: dict, command: str, started: str, load_start: float, load_end: float, rows: int, repeats: int
) -> str:
    lines = [
        "# hypgeo row blocks vs one piece, beside geoopt",
        "",
        f"Command: `{command}`  ",
        f"Started: {started}; torch {torch.__version__}, intra-op threads: {torch.get_num_threads()}, "
        f"{os.cpu_count()} logical cores; 1-minute load average {load_start:.1f} at the start, {load_end:.1f} at the end",
        "",
        f"Forward + backward, {rows:,} x 64 float32, median of {repeats} after 2 warm-up calls, the three variants "
        "rotating within every repeat.",
        "",
        "Per-row calls: ATen calls of one forward + backward that compute a float64 `(..., 1)` tensor of more than "
        "32,768 elements (each a parallel region with more than one thread), in blocks / in one piece.",
        "",
        "| op | geoopt ms | hypgeo blocks ms | hypgeo one piece ms | geoopt / blocks | geoopt / one piece | per-row calls |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        g, b, o = r["geoopt"], r["blocks"], r["one piece"]
        n = counts[r["op"]]
        lines.append(
            f"| {r['op']} | {1e3 * g:.1f} | {1e3 * b:.1f} | {1e3 * o:.1f} | {g / b:.2f}x | {g / o:.2f}x "
            f"| {n['blocks']} / {n['one piece']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=262_144, help="rows of the (rows, 64) inputs")
    timing_cli.add_options(parser, quick=False, repeats=5, repeats_help="timed repeats per variant (median reported)")
    args = timing_cli.parse(parser, argv, "rows")
    started = timing_cli.now()
    load_start = os.getloadavg()[0]
    results = measure(args.rows, args.repeats)
    counts = count_row_ops(args.rows)
    command = timing_cli.command(__file__, argv)
    report = render(results, counts, command, started, load_start, os.getloadavg()[0], args.rows, args.repeats)
    return timing_cli.publish(report, args.out)


if __name__ == "__main__":
    main()

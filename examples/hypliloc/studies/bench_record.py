"""The committed record of ``hypliloc bench`` on one machine: the paper preset's batch-1 inference in float32
and under bfloat16 autocast, which the README's FPS line quotes.

Runs ``hypliloc bench --preset PRESET --json --amp none`` and then the same with ``--amp bf16`` (each measures in
fresh subprocesses, see hypliloc.bench), and writes ``OUT/bench.json``: the commit, the environment variables
given, the two commands and their results (every result names the CPU model, the ATen capability, the threads and
whether bfloat16 is native there). :func:`describe` is the sentence the README gives for a record; tests/docs
ties the two.

Usage::

    python -m examples.hypliloc.studies.bench_record --out docs/runs/bench/LABEL [--runs 30] [--warmup 5] [--preset paper]

Run it on a quiet machine: other jobs on the cores change the latency.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from hypliloc.provenance import git_state

#: environment variables that change which kernels run; kept in the record when set
KERNEL_ENV = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "OMP_NUM_THREADS")


def measure(preset: str, amp: str, runs: int, warmup: int) -> tuple[list[str], dict]:
    """``hypliloc bench`` of ``preset`` under ``amp``: the command (without the interpreter) and its JSON."""
    args = ["-m", "hypliloc", "bench", "--preset", preset, "--json", "--amp", amp, "--runs", str(runs),
            "--warmup", str(warmup)]
    proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"hypliloc bench --amp {amp} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return ["python", *args], json.loads(proc.stdout.strip().splitlines()[-1])


def describe(record: dict) -> str:
    """The README's sentence for a record: CPU, capability, threads, float32 and bfloat16 FPS and latency.

    E.g. ``AMD EPYC (ATen AVX512, bfloat16 native, 2 threads): 21.3 FPS in float32 (47.0 ms), 28.1 FPS under
    bfloat16 autocast (35.6 ms)``.
    """
    f, b = record["float32"], record["bf16"]
    env = " ".join(f"{k}={v}" for k, v in sorted(record.get("env", {}).items()))
    env = f", env {env}" if env else ""
    native = "bfloat16 native" if b["bf16_native"] else "bfloat16 emulated"
    return (f"{f['cpu_model']} (ATen {f['cpu_capability']}, {native}, {f['threads']} threads{env}): "
            f"{f['fps']:.1f} FPS in float32 ({f['latency_ms']:.1f} ms), {b['fps']:.1f} FPS under bfloat16 "
            f"autocast ({b['latency_ms']:.1f} ms)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m examples.hypliloc.studies.bench_record",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="the record directory, e.g. docs/runs/bench/LABEL")
    parser.add_argument("--preset", default="paper", help="model preset (default: paper)")
    parser.add_argument("--runs", type=int, default=30, help="timed forward passes per measurement (default: 30)")
    parser.add_argument("--warmup", type=int, default=5, help="untimed forward passes first (default: 5)")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.warmup < 0:
        parser.error(f"--runs must be >= 1 and --warmup >= 0, got {args.runs} and {args.warmup}")
    record = {"commit": git_state(), "preset": args.preset,
              "env": {k: os.environ[k] for k in KERNEL_ENV if k in os.environ}}
    for key, amp in (("float32", "none"), ("bf16", "bf16")):
        command, result = measure(args.preset, amp, args.runs, args.warmup)
        record[key] = result
        record[f"{key}_command"] = command
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(record, indent=2) + "\n")
    print(describe(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())

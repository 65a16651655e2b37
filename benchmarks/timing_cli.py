"""The command line and report plumbing the timing benchmarks share (distributions.py, geometry.py,
attention_midpoint.py, row_blocks.py, transform_cost.py).

Their common options (``--out``, ``--quick``, ``--repeats``, ``--threads``), the check that counts are at least 1
(``error: --NAME must be >= 1, got V`` and exit code 2, through ``parser.error``), the choice of a preset, the
``Command:`` / ``Started:`` / ``Machine:`` lines that head a report, and printing and writing the report.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import sys
from pathlib import Path
from types import ModuleType
from typing import Mapping, Sequence, TypeVar

import torch

Config = TypeVar("Config")


def add_options(
    parser: argparse.ArgumentParser,
    *,
    quick: bool = True,
    repeats: int | None = None,
    repeats_help: str = "timed repeats (median reported)",
) -> None:
    """Add ``--out``, ``--quick`` (unless ``quick`` is false), ``--repeats`` (default ``repeats``) and ``--threads``
    to ``parser``."""
    parser.add_argument("--out", type=Path, help="also write the markdown report here (parents are created)")
    if quick:
        parser.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test, not a measurement")
    parser.add_argument("--repeats", type=int, default=repeats, help=repeats_help)
    parser.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's own choice)")


def parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None, *counts: str) -> argparse.Namespace:
    """The arguments ``argv`` (None: the process's) parsed by ``parser``; torch's intra-op thread count is then set
    to ``--threads`` if given.

    ``--threads``, ``--repeats`` and the options named in ``counts`` (by destination, e.g. ``"rows"``) must be at
    least 1 where given; they are checked in that order, before any thread count is set. Raises SystemExit (code 2,
    through ``parser.error``: ``error: --NAME must be >= 1, got V``) for the first one below 1."""
    args = parser.parse_args(argv)
    for name in ("threads", "repeats", *counts):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")
    if args.threads is not None:
        torch.set_num_threads(args.threads)  # a benchmark script's own process, not the library
    return args


def preset(presets: Mapping[str, Config], args: argparse.Namespace) -> Config:
    """``presets["quick"]`` with ``--quick``, else ``presets["full"]``, its ``repeats`` field replaced by
    ``--repeats`` if given (the presets are dataclasses)."""
    cfg = presets["quick" if args.quick else "full"]
    return cfg if args.repeats is None else dataclasses.replace(cfg, repeats=args.repeats)


def command(script: str, argv: Sequence[str] | None) -> str:
    """The command line a report quotes: ``python -m benchmarks.<file stem of script>`` and the arguments ``argv``
    (None: the process's), joined by single spaces."""
    return " ".join(["python", "-m", f"benchmarks.{Path(script).stem}", *(sys.argv[1:] if argv is None else argv)])


def now() -> str:
    """The current time in UTC to the minute, ``YYYY-MM-DD HH:MM UTC``."""
    return f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC"


def cpu_capability() -> str:
    """The kernels torch's CPU code runs here and the CPU's bfloat16 units, e.g. ``ATen AVX512, AVX512-BF16`` or
    ``ATen AVX2, no AMX/AVX512-BF16``: ``torch.backends.cpu.get_cpu_capability()`` (which
    ``ATEN_CPU_CAPABILITY=avx2`` lowers) and the ``amx_tile`` / ``avx512_bf16`` flags of /proc/cpuinfo (absent on
    other platforms: reported as none)."""
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo") as f:
            flags = set(next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), []))
    except OSError:
        pass
    units = [name for flag, name in (("amx_tile", "AMX"), ("avx512_bf16", "AVX512-BF16")) if flag in flags]
    return f"ATen {torch.backends.cpu.get_cpu_capability()}, " + (" + ".join(units) if units else "no AMX/AVX512-BF16")


def machine(*libraries: ModuleType, device: torch.device | None = None) -> str:
    """What the run measures on, for a report's ``Machine:`` line: the CPU model (from /proc/cpuinfo where there is
    one), its logical cores, the kernels torch runs on it (:func:`cpu_capability`) (behind the GPU's name when ``device`` is a CUDA device), the versions of torch
    (with its intra-op thread count), of each of ``libraries`` and of Python, and the 1-minute load average now
    (NaN where the platform has none), which the line calls the load "at the start"."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    where = f"{cpu}, {os.cpu_count()} logical cores, {cpu_capability()}"
    if device is not None and device.type == "cuda":
        where = f"{torch.cuda.get_device_name(device)} (host: {where})"
    versions = "".join(f"{lib.__name__} {lib.__version__}, " for lib in libraries)
    return (
        f"{where}, torch {torch.__version__} (intra-op threads: {torch.get_num_threads()}), {versions}"
        f"Python {platform.python_version()}; 1-minute load average at the start: {load:.2f}"
    )


def report_head(title: str, command_line: str, started: str, machine_line: str) -> list[str]:
    """The first lines of a report: the ``# title``, then ``Command:``, ``Started:`` and ``Machine:`` lines (markdown
    line breaks between them) and a blank line."""
    return ["# " + title, "", f"Command: `{command_line}`  ", f"Started: {started}  ", f"Machine: {machine_line}", ""]


def publish(report: str, out: Path | None) -> str:
    """Print ``report`` as it is and, if ``out`` is given, write it there (parents created); returns ``report``."""
    print(report, end="")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(report)
    return report

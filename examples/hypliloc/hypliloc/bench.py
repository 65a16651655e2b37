"""``hypliloc bench``: batch-1 inference latency, FPS and peak memory of a model preset and of its base model.

The paper reports 48 FPS and 6 GB of runtime memory on an RTX 3090 (Table "Runtime and memory"). Here each model
is measured in a fresh subprocess (so one measurement's allocations and threads do not leak into the other):

* the network: the preset's, set up by ``HypLiLoc.fuse_for_inference()`` (its fast kernels, the point branch's
  batch norms folded, the trimmed kernels cached: :mod:`hypliloc.model.speedups`), as ``hypliloc evaluate`` runs it;
* inputs: one scan of the preset's shape, points drawn around the sensor in metres, a random range image;
* ``warmup`` forward passes, then ``runs`` timed ones under ``torch.inference_mode()`` (optionally bfloat16
  autocast and channels-last images); latency = the median, FPS = 1000 / median latency. With bfloat16 all the
  forwards run in one autocast region under ``torch.no_grad()`` instead: autocast then casts each weight to
  bfloat16 once and reuses the copy (its weight cache, which ``inference_mode`` switches off), as a deployment
  holds its weights in bfloat16 (the copies count in the peak memory); the outputs are the same;
* peak memory: on CPU the kernel's peak resident set size ``VmHWM`` of the subprocess (``/proc/self/status``),
  reset just before the timed loop by writing 5 to ``/proc/self/clear_refs``; ``peak_memory_mb`` is that peak
  (weights, interpreter and torch libraries included, as a GPU's "runtime memory" includes its context) and
  ``inference_memory_mb`` the peak above the resident size just before the loop. On CUDA:
  ``torch.cuda.max_memory_allocated``.

The base model is the preset's ``base`` ablation (PointNet++ only, no graph attention, no projection branch: the
first row of the paper's Table 3). ``--compile`` runs both through ``torch.compile`` (inductor, weights frozen)
and reports the compile time; with ``sampling="fps"`` the unrolled sampling loops make that compile long.
``--profile`` adds, on stderr, the time per top-level module and the top operators by self CPU time
(``torch.profiler``) of the eager model.

Precision: ``--amp auto`` (the default) is bfloat16 autocast where the device computes bfloat16 natively and
float32 elsewhere (:func:`hypliloc.precision.resolve_amp`); ``--amp none`` is float32, ``--amp bf16`` (or its
shorthand ``--bf16``) bfloat16 wherever it runs. The decision is printed on stderr and kept in the result
(``"precision"``, ``"bf16"``). Each result names the machine it was measured on: ``cpu_model``
(:func:`hypliloc.provenance.cpu_model`), ``cpu_capability``
(``torch.backends.cpu.get_cpu_capability()``, the ATen kernels in use), ``threads``, and ``bf16_native`` with
``bf16_native_reason`` (:func:`hypliloc.precision.bf16_native`); bfloat16 asked for where it is not native prints
one warning line with the slowdown measured on such a CPU. ``--device`` is ``cpu``, ``cuda``, ``cuda:K`` or ``auto``; a
CUDA device on a machine without CUDA, or a name that is none of these, is refused in one line before any model is
built (:func:`hypliloc.distributed.resolve_device`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from hypliloc.config import AMP_MODES
from hypliloc.distributed import resolve_device
from hypliloc.precision import announce, bf16_native, precision_record
from hypliloc.provenance import cpu_model


def _status_kb(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def inference_context(device_type: str, bf16: bool) -> contextlib.ExitStack:
    """The region the timed forwards run in: ``inference_mode``, or for bfloat16 ``no_grad`` + one autocast region.

    Autocast keeps its bfloat16 copies of the weights until its outermost region exits, and only outside
    ``inference_mode``; so with ``bf16`` every forward inside the region reuses the weights cast by the first.
    """
    stack = contextlib.ExitStack()
    stack.enter_context(torch.no_grad() if bf16 else torch.inference_mode())
    if bf16:
        stack.enter_context(torch.autocast(device_type, dtype=torch.bfloat16))
    return stack


def build_bench_model(preset: str, variant: str | None = None, overrides: dict | None = None):
    """The preset's model with ModelConfig field ``overrides`` and then the ablation ``variant`` applied."""
    from hypliloc.model import HypLiLoc, get_config

    cfg = get_config(preset, **(overrides or {}))
    if variant:
        cfg = cfg.variant(variant)
    return HypLiLoc(cfg)


def make_inputs(config, device: torch.device, channels_last: bool = False, seed: int = 0) -> tuple:
    """One scan ``(points (1, N, 3), image (1, C, H, W) or None, bev or None)`` of the model's input shapes.

    Points lie around the sensor out to about 50 m (as in a street scan, metres), images are uniform in [0, 1].
    """
    g = torch.Generator().manual_seed(seed)
    n = config.num_points
    xy = torch.randn(n, 2, generator=g) * 20.0
    z = torch.rand(n, 1, generator=g) * 6.0 - 2.0
    points = torch.cat([xy, z], dim=1)[None].to(device)
    fmt = torch.channels_last if channels_last else torch.contiguous_format

    def image(shape):
        return torch.rand(1, *shape, generator=g).to(device).contiguous(memory_format=fmt)

    return (
        points if config.use_3d else None,
        image(config.image_shape) if config.use_sph else None,
        image(config.bev_shape) if config.use_bev else None,
    )


def measure(
    preset: str,
    variant: str | None = None,
    *,
    runs: int = 50,
    warmup: int = 10,
    bf16: bool = False,
    channels_last: bool = False,
    threads: int | None = None,
    device: str = "cpu",
    overrides: dict | None = None,
    compile: bool = False,
) -> dict:
    """Latency / FPS / memory of one model in *this* process (call :func:`bench` for fresh subprocesses).

    Besides wall-clock latency it reports ``cpu_time_ms``, the process CPU time per forward: with one thread it is
    the work itself and stays meaningful on a machine that other jobs share (wall time does not).

    ``compile``: ``torch.compile`` (inductor) with inductor's weight freezing (parameters folded in as constants,
    convolution weights prepacked); ``compile_s`` is the wall time of the first, compiling forward, which is not
    among the warmup or timed ones. None without ``compile``.
    """
    if runs < 1 or warmup < 0:
        raise ValueError(f"runs must be >= 1 and warmup >= 0, got runs={runs}, warmup={warmup}")
    if threads is not None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)
    dev = torch.device(device)
    torch.manual_seed(0)
    model = build_bench_model(preset, variant, overrides).to(dev)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.fuse_for_inference()
    points, image, bev = make_inputs(model.config, dev, channels_last)
    params = sum(p.numel() for p in model.parameters())
    cuda = dev.type == "cuda"
    run_model = torch.compile(model) if compile else model

    def forward():
        return run_model(points, image, bev=bev)

    times = []
    compile_s = None
    with inference_context(dev.type, bf16), contextlib.ExitStack() as options:
        if compile:
            import torch._inductor.config as inductor_config

            options.enter_context(inductor_config.patch(freezing=True))
            t0 = time.perf_counter()
            forward()
            if cuda:
                torch.cuda.synchronize()
            compile_s = time.perf_counter() - t0
        for _ in range(warmup):
            forward()
        if cuda:
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        rss_before = _status_kb("VmRSS")
        reset = _reset_peak_rss()
        cpu0 = time.process_time()
        for _ in range(runs):
            t0 = time.perf_counter()
            forward()
            if cuda:
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
        cpu_ms = (time.process_time() - cpu0) / runs * 1000
    if cuda:
        peak_mb = torch.cuda.max_memory_allocated() / 2**20
        method = "torch.cuda.max_memory_allocated"
        extra_mb = None
    else:
        hwm = _status_kb("VmHWM")
        peak_mb = None if hwm is None else hwm / 1024
        extra_mb = None if hwm is None or rss_before is None else (hwm - rss_before) / 1024
        method = "VmHWM after clear_refs reset" if reset else "VmHWM of the process (no reset possible)"
    latency = statistics.median(times) * 1000
    native, why = bf16_native(dev)
    return {
        "preset": preset,
        "variant": variant or "full",
        "latency_ms": latency,
        "latency_p90_ms": sorted(times)[math.ceil(0.9 * len(times)) - 1] * 1000,  # nearest-rank percentile
        "fps": 1000.0 / latency,
        "cpu_time_ms": cpu_ms,
        "peak_memory_mb": peak_mb,
        "inference_memory_mb": extra_mb,
        "memory_method": method,
        "params_m": params / 1e6,
        "compile_s": compile_s,
        "threads": torch.get_num_threads(),
        "device": str(dev) if cuda else f"cpu ({os.cpu_count()} cores)",
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "bf16_native": native,
        "bf16_native_reason": why,
    }


def _measure_in_subprocess(preset: str, variant: str | None, opts: dict) -> dict:
    cmd = [sys.executable, "-m", "hypliloc", "bench", "--worker", "--preset", preset, "--runs", str(opts["runs"]),
           "--warmup", str(opts["warmup"]), "--device", opts["device"]]
    if variant:
        cmd += ["--variant", variant]
    if opts["bf16"]:
        cmd.append("--bf16")
    if opts["channels_last"]:
        cmd.append("--channels-last")
    if opts["compile"]:
        cmd.append("--compile")
    if opts["threads"]:
        cmd += ["--threads", str(opts["threads"])]
    for key, value in (opts["overrides"] or {}).items():
        cmd += ["--override", f"{key}={value!r}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench(
    preset: str = "paper",
    *,
    runs: int = 50,
    warmup: int = 10,
    amp: str = "auto",
    channels_last: bool = False,
    threads: int | None = None,
    device: str = "cpu",
    overrides: dict | None = None,
    compile: bool = False,
    base_variant: str = "base",
) -> dict:
    """The preset and its base model, each in a fresh subprocess; one flat result dict (see the module doc).

    The preset, its overrides, the counts and the device are checked here first, so a mistake is one error, not a
    failed subprocess; then ``amp`` is decided for the device (``"auto"``: bfloat16 where native, else float32) and
    the precision line (and for bfloat16 where it is not native, the warning) goes to stderr
    (:func:`hypliloc.precision.announce`).

    Raises:
        ValueError: an unknown preset or override, ``runs < 1``, ``warmup < 0``, an ``amp`` outside ``AMP_MODES``,
            or a device this machine lacks (named).
    """
    from hypliloc.model import get_config

    get_config(preset, **(overrides or {}))
    if runs < 1 or warmup < 0:
        raise ValueError(f"--runs must be >= 1 and --warmup >= 0; got {runs} and {warmup}")
    if threads is not None and threads < 1:
        raise ValueError(f"--threads must be >= 1, got {threads}")
    device = str(resolve_device(device))  # "auto" -> "cuda:0" or "cpu", the name the subprocesses are given
    precision = precision_record(amp, device)
    announce(precision)
    bf16 = precision["resolved"] == "bf16"
    opts = dict(runs=runs, warmup=warmup, bf16=bf16, channels_last=channels_last, threads=threads, device=device,
                overrides=overrides, compile=compile)
    full = _measure_in_subprocess(preset, None, opts)
    base = _measure_in_subprocess(preset, base_variant, opts)
    result = dict(full)
    result.update({f"base_{k}": base[k] for k in ("fps", "latency_ms", "cpu_time_ms", "peak_memory_mb", "params_m",
                                                  "compile_s")})
    result.update({"bf16": bf16, "precision": precision, "channels_last": channels_last, "compile": compile, "overrides": overrides or {},
                   "runs": runs, "warmup": warmup})
    return result


def module_times(model, inputs: tuple, runs: int = 10, bf16: bool = False) -> list[tuple[str, float, float]]:
    """Per forward, the wall time and the process CPU time (ms) of each module two levels below the root
    (``backbones.3d``, ``blocks.0``, ...), measured with forward hooks: rows ``(name, wall_ms, cpu_ms)``, the whole
    forward first, then largest wall time first. With one thread the CPU time is the work itself, unaffected by
    other jobs on the machine."""
    totals: dict[str, list[float]] = {}
    starts: dict[str, tuple[float, float]] = {}

    def now() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    def stop(name: str) -> None:
        (w0, c0), (w1, c1) = starts[name], now()
        acc = totals.setdefault(name, [0.0, 0.0])
        acc[0] += w1 - w0
        acc[1] += c1 - c0

    hooks = []
    targets = []
    for name, child in model.named_children():
        kids = list(child.named_children()) if isinstance(child, (torch.nn.ModuleDict, torch.nn.ModuleList)) else []
        targets += [(f"{name}.{k}", m) for k, m in kids] if kids else [(name, child)]
    for name, mod in targets:
        hooks.append(mod.register_forward_pre_hook(lambda m, a, n=name: starts.__setitem__(n, now())))
        hooks.append(mod.register_forward_hook(lambda m, a, o, n=name: stop(n)))
    points, image, bev = inputs
    try:
        with inference_context("cpu", bf16):
            model(points, image, bev=bev)
            totals.clear()
            w0, c0 = now()
            for _ in range(runs):
                model(points, image, bev=bev)
            w1, c1 = now()
    finally:
        for h in hooks:
            h.remove()
    rows = sorted(((n, w / runs * 1000, c / runs * 1000) for n, (w, c) in totals.items()), key=lambda r: -r[1])
    return [("(whole forward)", (w1 - w0) / runs * 1000, (c1 - c0) / runs * 1000), *rows]


def profile_report(preset: str, *, runs: int = 10, bf16: bool = False, channels_last: bool = False,
                   threads: int | None = None, overrides: dict | None = None, row_limit: int = 15) -> str:
    """Markdown: time per top-level module, then torch.profiler's top operators by self CPU time."""
    from torch.profiler import ProfilerActivity, profile

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_bench_model(preset, overrides=overrides)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.fuse_for_inference()
    inputs = make_inputs(model.config, torch.device("cpu"), channels_last)
    rows = module_times(model, inputs, runs=runs, bf16=bf16)
    whole_cpu = rows[0][2]
    lines = [
        f"### Time per module ({preset}, batch 1, {torch.get_num_threads()} threads, mean of {runs})",
        "",
        "| module | wall ms | CPU ms | CPU share |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {n} | {w:.2f} | {c:.2f} | {100 * c / whole_cpu:.0f}% |" for n, w, c in rows]
    points, image, bev = inputs
    with inference_context("cpu", bf16):
        model(points, image, bev=bev)  # the weights' bfloat16 copies are made outside the profile, as in measure
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(runs):
                model(points, image, bev=bev)
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=row_limit)
    lines += ["", f"### Top operators by self CPU time ({runs} forwards)", "", "```", table, "```"]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="tiny",
                        help="model preset (default: tiny, the model hypliloc train trains by default; paper: the "
                             "paper's network)")
    parser.add_argument("--runs", type=int, default=50, help="timed forward passes (default: 50)")
    parser.add_argument("--warmup", type=int, default=10, help="untimed forward passes first (default: 10)")
    parser.add_argument("--amp", choices=AMP_MODES, default=None,
                        help="auto: torch.autocast bfloat16 where the device computes it natively (a CPU with AVX-512 "
                             "kernels and AMX or AVX512-BF16, a GPU of compute capability 8.0+), float32 elsewhere; "
                             "none: float32; bf16: bfloat16 wherever (default: auto; the JSON's bf16_native says)")
    parser.add_argument("--bf16", action="store_true", help="shorthand for --amp bf16")
    parser.add_argument("--channels-last", action="store_true", help="channels-last weights and images")
    parser.add_argument("--compile", action="store_true",
                        help="torch.compile (inductor, weights frozen); the JSON gives the compile time compile_s")
    parser.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's, the core count)")
    parser.add_argument("--device", default="cpu",
                        help="cpu, cuda, cuda:K or auto (cuda where there is one) (default: cpu)")
    parser.add_argument("--override", action="append", metavar="KEY=VALUE",
                        help="ModelConfig field override, repeatable (e.g. sampling='prefix')")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument("--profile", action="store_true", help="also print where the time goes (stderr)")
    parser.add_argument("--variant", help=argparse.SUPPRESS)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)


def requested_amp(args: argparse.Namespace) -> str:
    """The ``--amp`` mode the flags ask for: ``--bf16`` is ``bf16``, nothing is ``auto``.

    Raises:
        ValueError: ``--bf16`` together with an ``--amp`` other than ``bf16``.
    """
    if args.bf16 and args.amp not in (None, "bf16"):
        raise ValueError(f"--bf16 is --amp bf16; it contradicts --amp {args.amp}")
    return "bf16" if args.bf16 else (args.amp or "auto")


def run(args: argparse.Namespace) -> int:
    from hypliloc.config import parse_key_values

    common = dict(runs=args.runs, warmup=args.warmup, channels_last=args.channels_last, threads=args.threads,
                  device=args.device, overrides=parse_key_values(args.override, "--override"), compile=args.compile)
    amp = requested_amp(args)
    if args.worker:  # the parent decided: the worker gets --bf16 or nothing
        print(json.dumps(measure(args.preset, args.variant, bf16=amp == "bf16", **common)))
        return 0
    result = bench(args.preset, amp=amp, **common)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{args.preset}: {result['fps']:.1f} FPS ({result['latency_ms']:.2f} ms median), peak memory "
            f"{result['peak_memory_mb']:.0f} MB, {result['params_m']:.2f} M parameters, on {result['device']}\n"
            f"base model: {result['base_fps']:.1f} FPS ({result['base_latency_ms']:.2f} ms), "
            f"{result['base_params_m']:.2f} M parameters\n"
            f"{'bfloat16 autocast' if result['bf16'] else 'float32'}, {result['threads']} threads, on {result['cpu_model']} "
            f"(ATen {result['cpu_capability']}); bfloat16 native: {'yes' if result['bf16_native'] else 'no'} "
            f"({result['bf16_native_reason']})"
        )
    if args.profile:  # the eager model (a compiled one's operators are inductor's kernels)
        print(profile_report(args.preset, bf16=result["bf16"], channels_last=args.channels_last, threads=args.threads,
                             overrides=common["overrides"]), file=sys.stderr)
    return 0


if __name__ == "__main__":  # python -m hypliloc.bench is the hypliloc bench command
    from hypliloc.cli import main

    sys.exit(main(["bench", *sys.argv[1:]]))

"""The device check: what only a CUDA machine can show, run in one go within a time budget and written to one JSON.

Parts (``--parts``, a comma list; default all four, run in this order):

* ``tests``: pytest of the tests that run on CUDA or change with it (``TEST_TARGETS``: the layers forward and
  backward on the GPU against the CPU, the ops off the CPU, the training command's device error);
* ``geometry``: ``python -m benchmarks.geometry --device cuda``, its speed table (hypgeo beside geoopt, forward +
  backward) once in float32 and once in bfloat16 (``--speed-dtype``); the accuracy and range tables stay on the CPU;
* ``bench``: ``hypliloc bench --json --device cuda`` of the ``paper`` and ``tiny`` presets, float32 (``--amp none``:
  bench's default ``auto`` would pick bfloat16 on a GPU that has it) and bfloat16 (``--amp bf16``);
* ``train``: ``hypliloc simulate`` of a small city (``--sim-preset``, default ``small``) under ``--work``, then
  ``hypliloc train`` of the ``tiny`` preset for 2 epochs on it on the GPU (one process; preprocessing included).

Every command runs as a subprocess of its own, its output captured; a part's time is a share of what is left of
``--budget-s`` (``SHARES``, the unspent time of earlier parts passed on), split between its commands by weight,
and a command still running at its limit is killed (with its process group) and recorded as timed out. A part
whose share is below its minimum is skipped, the reason recorded. The JSON (``--out``) is rewritten after every
part, so an interrupted check leaves what it measured.

The JSON: ``cuda`` (true/false), ``reason`` (why not, when false), ``device`` (GPU name, compute capability,
memory, bf16 support, torch and its CUDA and cuDNN versions, CPU model, capability and cores, Python), ``budget_s``,
``started``, ``elapsed_s``, ``status`` (``passed``: every part ran and passed; ``failed``; ``no_cuda``) and
``parts``: per part ``status`` (passed, failed, timed_out, skipped; a skipped part has only its ``reason``
besides), ``rc`` (the first non-zero exit status, else 0; null when timed out), ``seconds``, ``limit_s``, ``steps``
(per command: ``argv``, ``rc``, ``seconds``, ``limit_s``, ``timed_out``, ``stdout_tail``, ``stderr_tail``) and
``results`` (per command, what it measured: pytest's counts, the speed tables, bench's JSON objects, the epochs of
log.jsonl).

Without CUDA it prints ``error: no CUDA device: ...`` on stderr, writes the JSON with ``"cuda": false`` and exits 2.
``--allow-cpu`` runs the parts on the CPU instead, at small sizes (a check of this script, not of a device).
Exit status: 0 when every part passed, 1 when one failed, timed out or was skipped, 2 without CUDA and for a
mistake on the command line (one ``error:`` line).

Usage (normally through ``benchmarks/device_check.sh``)::

    python benchmarks/device_check.py [--out runs/device_check.json] [--budget-s 540] [--parts tests,bench]
                                      [--work runs/device_check] [--sim-preset small] [--allow-cpu]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("tests", "geometry", "bench", "train")
#: each part's share of the budget (normalised over the parts still to run, so unspent time is passed on)
SHARES = {"tests": 0.25, "geometry": 0.15, "bench": 0.25, "train": 0.35}
#: least seconds a part needs to be worth starting, on CUDA and on the CPU (--allow-cpu, small sizes)
MIN_S = {"cuda": {"tests": 30, "geometry": 30, "bench": 40, "train": 60},
         "cpu": {"tests": 5, "geometry": 5, "bench": 10, "train": 20}}
#: tests that run on CUDA or whose cases change when CUDA is present (tests/benchmarks/test_device_check.py checks
#: that every test module calling torch.cuda.is_available() is here or in TESTS_LEFT_OUT)
TEST_TARGETS = (
    "tests/hypgeo/nn/test_devices.py",
    "tests/hypgeo/test_poincare_devices.py",
    "tests/hypliloc/test_cli_errors.py::test_train_errors",
    "tests/hypliloc/test_devices_cli.py",  # on CUDA: an index the machine lacks, bench --device auto on the GPU
)
#: test modules that ask whether CUDA is present but run nothing on the GPU, and why they are left out
TESTS_LEFT_OUT = {
    "tests/hypliloc/test_bench.py": "drops its CPU-only '--device cuda is an error' case on CUDA; no GPU work",
    "tests/hypliloc/test_evaluate.py": "drops its CPU-only '--device cuda is an error' case on CUDA; no GPU work",
}
#: the CPU run (--allow-cpu) takes only the CUDA tests of one module: collected, then skipped
CPU_TESTS = ("tests/hypgeo/nn/test_devices.py", "-k", "cuda or mixing")
BENCH_PRESETS = {"cuda": ("paper", "tiny"), "cpu": ("tiny",)}
STDOUT_TAIL, STDERR_TAIL = 4000, 2000
SIM_PRESETS = ("tiny", "small", "default")  # hypliloc.sim.simulator.PRESETS (not imported: this script is light)


@dataclasses.dataclass(frozen=True)
class Step:
    """One command of a part: its ``argv``, its weight in the part's time, and what it measured (``read``: a
    function of the step's record, once the command has ended by itself, and the work directory, returning
    something JSON-ready, or None)."""

    argv: list[str]
    weight: float = 1.0
    read: Callable[[dict, Path], object] | None = None


# ------------------------------------------------------------------------------------------------ what is run
def _pytest_counts(record: dict, work: Path) -> dict | None:
    """pytest's final counts (passed, failed, skipped, errors, ...) from the last summary line of its output, read
    whatever its exit status (failures are what the part is for)."""
    summary = re.compile(r"\d+ (passed|failed|skipped|error)")
    lines = [line for line in record["stdout_tail"].splitlines() if summary.search(line)]
    if not lines:
        return None
    counts = {word: int(n) for n, word in re.findall(r"(\d+) (\w+)", lines[-1])}
    seconds = re.search(r" in ([\d.]+)s", lines[-1])
    return {**counts, "seconds": float(seconds.group(1))} if seconds else counts


def _speed_rows(report: Path) -> Callable[[dict, Path], list | None]:
    def read(record: dict, work: Path) -> list | None:
        if record["rc"] != 0 or not report.is_file():  # a failed run may leave an earlier run's report
            return None
        section = report.read_text().split("## Speed", 1)[-1]
        rows = [line.strip("|").split("|") for line in section.splitlines() if line.startswith("| ")][1:]
        # the first four columns (op, geoopt ms, hypgeo ms, their ratio); the compiled naive formula's follow
        return [{"op": op.strip(), "geoopt_ms": float(g), "hypgeo_ms": float(h), "geoopt_over_hypgeo":
                 float(r.strip().rstrip("x"))} for op, g, h, r, *_ in rows]
    return read


def _bench_json(record: dict, work: Path) -> dict | None:
    """The JSON object ``hypliloc bench --json`` printed (its last line that parses as one)."""
    if record["rc"] != 0:
        return None
    for line in reversed(record["stdout_tail"].splitlines()):
        try:
            value = json.loads(line)
        except ValueError:
            continue
        if isinstance(value, dict):
            return value
    return None


def _train_epochs(record: dict, work: Path) -> list | None:
    """The epochs of the training run's log.jsonl (losses, samples/s, epoch time, validation errors)."""
    log = work / "train" / "log.jsonl"
    if record["rc"] != 0 or not log.is_file():
        return None
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def plan(part: str, device: str, work: Path, sim_preset: str, python: str = sys.executable) -> list[Step]:
    """The commands of ``part`` on ``device`` (``cuda``, or ``cpu`` for the small sizes of ``--allow-cpu``), their
    files under ``work``."""
    cpu = device == "cpu"
    if part == "tests":
        targets = CPU_TESTS if cpu else TEST_TARGETS
        return [Step([python, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", *targets], read=_pytest_counts)]
    if part == "geometry":
        steps = []
        for dtype in ("float32", "bfloat16"):
            report = work / f"geometry-{dtype}.md"
            argv = [python, "-m", "benchmarks.geometry", "--device", device, "--speed-dtype", dtype,
                    "--out", str(report)]
            steps.append(Step(argv + (["--quick"] if cpu else []), read=_speed_rows(report)))
        return steps
    if part == "bench":
        sizes = ["--runs", "2", "--warmup", "1"] if cpu else []
        # the paper preset's forward costs several times the tiny one's
        return [Step([python, "-m", "hypliloc", "bench", "--preset", preset, "--device", device, "--json", *sizes,
                      "--amp", amp], weight=2.0 if preset == "paper" else 1.0, read=_bench_json)
                for preset in BENCH_PRESETS[device] for amp in ("none", "bf16")]
    if part == "train":
        sim = work / "sim"
        simulate = [python, "-m", "hypliloc", "simulate", "--out", str(sim), "--preset", sim_preset, "--overwrite",
                    "--no-progress"]
        train = [python, "-m", "hypliloc", "train", "--dataset", "sim", "--root", str(sim), "--cache",
                 str(sim / "hypliloc_cache"), "--out", str(work / "train"), "--overwrite", "--no-progress",
                 "--preset", "tiny", "--device", device, "--processes", "1"]
        train += ["--epochs", "1", "--batch-size", "4", "--eval-every", "1"] if cpu else ["--epochs", "2"]
        return [Step(simulate, weight=1.0), Step(train, weight=2.0, read=_train_epochs)]
    raise ValueError(f"unknown part {part!r}; choose from {', '.join(PARTS)}")


# ---------------------------------------------------------------------------------------------- how it is run
def _tail(raw: bytes, n: int) -> str:
    return raw.decode(errors="replace")[-n:]


def run_step(argv: Sequence[str], limit_s: float, cwd: Path = ROOT) -> dict:
    """Run ``argv`` for at most ``limit_s`` seconds in a session of its own (so that on timeout the whole process
    group is killed, the workers it started included); its exit status, seconds and output tails."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        proc = subprocess.Popen(list(argv), cwd=cwd, env=env, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            rc, timed_out = proc.wait(timeout=limit_s), False
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            rc, timed_out = None, True
        seconds = time.perf_counter() - start
        out.seek(0), err.seek(0)
        return {"argv": list(argv), "rc": rc, "seconds": round(seconds, 2), "limit_s": round(limit_s, 1),
                "timed_out": timed_out, "stdout_tail": _tail(out.read(), STDOUT_TAIL),
                "stderr_tail": _tail(err.read(), STDERR_TAIL)}


def run_part(steps: Sequence[Step], limit_s: float, work: Path, runner=run_step) -> dict:
    """Run ``steps`` in order within ``limit_s`` seconds, each limited to its weight's share of the time left; stop
    at the first step that fails or times out. The part's record (see the module docstring)."""
    start = time.perf_counter()
    records, results = [], []
    for k, step in enumerate(steps):
        left = limit_s - (time.perf_counter() - start)
        share = left * step.weight / sum(s.weight for s in steps[k:])
        record = runner(step.argv, max(share, 1.0))
        records.append(record)
        results.append(step.read(record, work) if step.read is not None and not record["timed_out"] else None)
        if record["rc"] != 0:
            break
    last = records[-1]
    status = "timed_out" if last["timed_out"] else "failed" if last["rc"] != 0 else "passed"
    return {"status": status, "rc": last["rc"], "seconds": round(time.perf_counter() - start, 2),
            "limit_s": round(limit_s, 1), "steps": records, "results": results}


# ------------------------------------------------------------------------------------------------ the machine
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe_device(torch, cuda: bool) -> dict:
    """What the check ran on: the GPU (when ``cuda``), torch and its CUDA build, the host CPU."""
    info = {"name": None, "capability": None, "memory_gb": None, "bf16_supported": None,
            "torch": torch.__version__, "cuda": torch.version.cuda, "cudnn": None}
    if cuda:
        props = torch.cuda.get_device_properties(0)
        info.update(name=torch.cuda.get_device_name(0), capability="%d.%d" % torch.cuda.get_device_capability(0),
                    memory_gb=round(props.total_memory / 2**30, 1), bf16_supported=torch.cuda.is_bf16_supported(),
                    cudnn=torch.backends.cudnn.version(), device_count=torch.cuda.device_count())
    info.update(cpu_model=_cpu_model(), cpu_capability=torch.backends.cpu.get_cpu_capability(),
                cpu_count=os.cpu_count(), python=platform.python_version(), platform=platform.platform())
    return info


# -------------------------------------------------------------------------------------------------- the driver
def _now() -> str:
    return f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M:%S} UTC"


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` through a temporary file beside it (a reader never sees half a file)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _parts(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",")]
    unknown = [name for name in names if name not in PARTS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown part {', '.join(map(repr, unknown))}; choose from {','.join(PARTS)}")
    return list(dict.fromkeys(names))


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="benchmarks/device_check.sh", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/device_check.json"),
                        help="the JSON written (default runs/device_check.json; parents are created)")
    parser.add_argument("--budget-s", type=float, default=540.0,
                        help="seconds the whole check may take (default 540, under ten minutes)")
    parser.add_argument("--parts", type=_parts, default=list(PARTS),
                        help=f"comma list of parts to run, in the order {','.join(PARTS)} (default all)")
    parser.add_argument("--work", type=Path, default=Path("runs/device_check"),
                        help="directory of the parts' files: geometry reports, the simulated city, the training run "
                             "(default runs/device_check)")
    parser.add_argument("--sim-preset", choices=SIM_PRESETS, default="small",
                        help="the city the train part simulates (default small)")
    parser.add_argument("--allow-cpu", action="store_true",
                        help="without CUDA, run the parts on the CPU at small sizes (a test of this script)")
    args = parser.parse_args(argv)
    args.out, args.work = args.out.absolute(), args.work.absolute()  # the commands run in the repository root
    if not args.budget_s > 0:  # also NaN
        parser.error(f"--budget-s must be > 0, got {args.budget_s:g}")
    for flag, directory in (("--out", args.out.parent), ("--work", args.work)):
        blocking = next((d for d in (directory, *directory.parents) if d.exists() and not d.is_dir()), None)
        if blocking is not None:
            parser.error(f"{flag}: cannot create directory {str(directory)!r}: {str(blocking)!r} is a file")
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            parser.error(f"{flag}: cannot create directory {str(directory)!r}: {err.strerror or err}")
        if not os.access(directory, os.W_OK):
            parser.error(f"{flag}: directory {str(directory)!r} is not writable")
    if args.out.is_dir():
        parser.error(f"--out: {str(args.out)!r} is a directory")
    args.parts = [p for p in PARTS if p in args.parts]  # always in the documented order
    return args


def main(argv: Sequence[str] | None = None, runner=run_step) -> int:
    """Run the check (see the module docstring) and return its exit status; ``runner`` runs one command
    (:func:`run_step`; tests pass a fake)."""
    args = parse_args(argv)
    import torch  # after the arguments: a mistake on the command line is reported without loading torch

    start = time.perf_counter()
    cuda = torch.cuda.is_available()
    report = {"schema": 1, "command": ["benchmarks/device_check.sh", *(sys.argv[1:] if argv is None else argv)],
              "started": _now(), "cuda": cuda, "reason": None, "allow_cpu": args.allow_cpu,
              "device": describe_device(torch, cuda), "budget_s": args.budget_s, "work": str(args.work),
              "elapsed_s": None, "status": None, "parts": {}}
    if not cuda:
        report["reason"] = (f"torch.cuda.is_available() is False (torch {torch.__version__}, built with CUDA "
                            f"{torch.version.cuda or 'none'})")
    if not cuda and not args.allow_cpu:
        print(f"error: no CUDA device: {report['reason']}", file=sys.stderr)
        report["status"] = "no_cuda"
        report["parts"] = {p: {"status": "skipped", "reason": "no CUDA device"} for p in args.parts}
        report["elapsed_s"] = round(time.perf_counter() - start, 2)
        write_json(args.out, report)
        return 2
    device = "cuda" if cuda else "cpu"
    for k, part in enumerate(args.parts):
        left = args.budget_s - (time.perf_counter() - start)
        limit = left * SHARES[part] / sum(SHARES[p] for p in args.parts[k:])
        if limit < MIN_S[device][part]:
            record = {"status": "skipped", "reason": f"budget: {max(left, 0):.0f} s of {args.budget_s:g} s left, "
                      f"this part's share {limit:.0f} s is under the {MIN_S[device][part]} s it needs"}
        else:
            print(f"device check: {part} (at most {limit:.0f} s)", file=sys.stderr, flush=True)
            record = run_part(plan(part, device, args.work, args.sim_preset), limit, args.work, runner)
            print(f"device check: {part}: {record['status']} in {record['seconds']:.0f} s", file=sys.stderr,
                  flush=True)
        report["parts"][part] = record
        report["elapsed_s"] = round(time.perf_counter() - start, 2)
        write_json(args.out, report)
    passed = all(r["status"] == "passed" for r in report["parts"].values())
    report["status"] = "passed" if passed else "failed"
    write_json(args.out, report)
    print(f"device check: {report['status']} on {report['device']['name'] or 'the CPU'}; wrote {args.out}",
          file=sys.stderr)
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())

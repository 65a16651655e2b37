"""``run.json``: what produced a run directory, so a result can be traced back to its code, data and settings.

``run_record`` gathers::

    {"command": [argv...], "started": ISO time (UTC), "git": {"commit", "dirty"} or "not a git checkout",
     "versions": {"python", "torch", "numpy", "hypgeo", "hypliloc"}, "host", "device",
     "data": {"cache", "cache_key", "root", "dataset"}, "configs": {...}}

``command`` is the command line as typed (:func:`typed_command`) unless the caller passes one (the ``hypliloc``
entry point passes ``["hypliloc", ...]``). ``configs`` holds the resolved settings (the TrainConfig, the model's ModelConfig, the cache's PreprocessConfig).
A resumed run appends a shorter record (command, time, commit, the epoch and step it continued from) to
``"resumes"`` instead of replacing the first. :func:`record_precision` adds ``"precision": {"requested",
"resolved", "reason", "bf16_native"}`` (:func:`hypliloc.precision.precision_record`) to the latest of these: the
autocast precision asked for (``"auto"`` as configured) and what it became on the machine that ran it. Both
replace ``run.json`` whole (:func:`hypliloc.atomic.write_text`).
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from hypliloc import atomic

#: where the package lives: the git checkout asked for its commit
_HERE = Path(__file__).resolve().parent


def git_state() -> dict | str:
    """``{"commit": sha, "dirty": bool}`` of the checkout holding this package, or "not a git checkout"."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_HERE, capture_output=True, text=True, timeout=10)
        if commit.returncode != 0:
            return "not a git checkout"
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=_HERE,
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def versions() -> dict:
    """Versions of python, torch, numpy and the two packages (None for one not installed)."""
    out = {"python": platform.python_version()}
    for name in ("torch", "numpy", "hypgeo", "hypliloc"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def cache_identity(cache) -> dict:
    """``{"cache", "cache_key", "root", "dataset", "preprocess"}`` of a preprocessing cache (Nones for no cache)."""
    if cache is None or not (Path(cache) / "config.json").is_file():
        return {"cache": None if cache is None else str(cache), "cache_key": None, "root": None, "dataset": None,
                "preprocess": None}
    from hypliloc.data.preprocess import cache_key

    settings = json.loads((Path(cache) / "config.json").read_text())
    return {"cache": str(Path(cache).resolve()), "cache_key": cache_key(cache), "root": settings.get("root"),
            "dataset": settings.get("dataset"), "preprocess": settings.get("config")}


def cpu_model() -> str:
    """The CPU's name: the first "model name" of ``/proc/cpuinfo``, else ``platform.processor()``, else
    "unknown"."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict:
    """What a time was measured on: ``{"cpu_model", "cpu_capability", "cores", "threads"}``: the CPU's name
    (:func:`cpu_model`), the ATen kernels in use (``torch.backends.cpu.get_cpu_capability()``: ``AVX2``,
    ``AVX512``, ...; ``ATEN_CPU_CAPABILITY`` lowers it), ``os.cpu_count()`` and torch's intra-op threads."""
    import torch

    return {"cpu_model": cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cores": os.cpu_count(), "threads": torch.get_num_threads()}


def typed_command() -> list[str]:
    """The command line that started this process, as typed: ``sys.orig_argv`` (the interpreter as invoked, its
    options, then ``-m MODULE`` or the script, then the arguments), e.g. ``["python", "-m",
    "examples.hypliloc.studies.ablation", "--record", "docs/runs/ablation"]``. ``sys.argv`` would hold the
    module's file path (an absolute path of this machine) in place of ``-m MODULE``. ``sys.argv`` where
    ``sys.orig_argv`` is empty (an interpreter embedded in another program)."""
    return list(sys.orig_argv or sys.argv)


def now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def run_record(command: list[str] | None, device, cache, configs: dict) -> dict:
    """The ``run.json`` content of a run started by ``command`` (default :func:`typed_command`) on ``device`` with
    the cache ``cache`` (None for in-memory data) and the resolved ``configs`` (JSON-ready dicts)."""
    data = cache_identity(cache)
    return {
        "command": typed_command() if command is None else list(command),
        "started": now(),
        "git": git_state(),
        "versions": versions(),
        "host": platform.node(),
        "device": str(device),
        "machine": machine(),
        "data": {k: data[k] for k in ("cache", "cache_key", "root", "dataset")},
        "configs": {**configs, "preprocess": data["preprocess"]},
    }


def write_run_json(out_dir, record: dict, resumed: dict | None = None) -> Path:
    """Write ``out_dir/run.json``; with ``resumed`` (``{"epoch", "step", ...}``) append a resume entry to the
    existing file instead (a missing file is written whole)."""
    path = Path(out_dir) / "run.json"
    if resumed is not None and path.is_file():
        existing = json.loads(path.read_text())
        existing.setdefault("resumes", []).append(
            {"command": record["command"], "started": record["started"], "git": record["git"], **resumed}
        )
        record = existing
    return atomic.write_text(path, json.dumps(record, indent=2) + "\n")


def record_precision(out_dir, precision: dict) -> Path:
    """Add ``"precision"`` (:func:`hypliloc.precision.precision_record`) to ``out_dir/run.json``: at its top level,
    or when the run has been resumed, to its latest ``"resumes"`` entry (a resume decides again on its machine).

    Raises:
        FileNotFoundError: there is no run.json in ``out_dir`` yet (:func:`write_run_json` first).
    """
    path = Path(out_dir) / "run.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no run.json to record the precision in")
    record = json.loads(path.read_text())
    (record["resumes"][-1] if record.get("resumes") else record)["precision"] = precision
    return atomic.write_text(path, json.dumps(record, indent=2) + "\n")

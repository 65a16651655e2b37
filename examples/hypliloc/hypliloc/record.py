"""The small committed record of a finished run, which a number in the docs comes from.

A record is a directory (under ``docs/runs/<study>/<run>/`` of the repository) holding, for the demo
(:func:`write_demo_record`)::

    metrics.json   the evaluation of best.pt on the test runs (hypliloc.evaluate), every head included
    run.json       the training's provenance (hypliloc.provenance: commit, versions, machine, precision, configs)
    epochs.csv     one row per epoch: the training loss terms, samples/s, the validation errors
    config.toml    the training configuration as resolved, a file for ``hypliloc train --config``
    timings.json   the demo's seconds per step, and the wall seconds of the install and of ``make demo``
                   when a fresh-clone script measured them (examples/hypliloc/studies/fresh_demo.sh)
    trajectory.png the test runs' map view (hypliloc.plots): ground truth and predictions
    record.json    the summary the docs quote: the machine, the seconds, the test errors of every head and
                   of the baselines

Never a checkpoint. Each file is replaced whole (:mod:`hypliloc.atomic`), so a record is never left with half a
file. Paths inside the copied text files are made relative to the run's root (the clone the run was made
in), so no record names a directory of the machine it ran on: an absolute path outside that root keeps only its
last two parts, behind ``.../``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hypliloc import atomic

__all__ = ["relative_paths", "write_demo_record", "write_run_record", "describe_demo", "DEMO_FILES", "RUN_FILES"]

#: record file name -> where it lies in the demo's output directory
DEMO_FILES = {
    "metrics.json": "metrics.json",
    "run.json": "train/run.json",
    "epochs.csv": "train/epochs.csv",
    "config.toml": "train/config.toml",
    "timings.json": "timings.json",
    "trajectory.png": "trajectory.png",
}


#: a training run's record (:func:`write_run_record`): record file name -> where it lies in the run's output
RUN_FILES = {
    "metrics.json": "metrics.json",
    "run.json": "train/run.json",
    "epochs.csv": "train/epochs.csv",
    "config.toml": "train/config.toml",
}


def relative_paths(value, root: Path):
    """``value`` (JSON data) with every string that is an absolute path made relative to ``root`` (``"."`` for the
    root itself); absolute paths elsewhere become ``".../PARENT/NAME"``. Other strings are kept."""
    if isinstance(value, dict):
        return {k: relative_paths(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [relative_paths(v, root) for v in value]
    if isinstance(value, str) and value.startswith("/"):
        path = Path(value)
        try:
            return str(path.relative_to(root)) or "."
        except ValueError:
            return ".../" + "/".join(path.parts[-2:])
    return value


def _relative_text(text: str, root: Path) -> str:
    """A text file's absolute mentions of ``root`` made relative (config.toml names its cache)."""
    return text.replace(str(root) + "/", "").replace(str(root), ".")


def _copy_record(files: dict, out: Path, dest: Path, root: Path, what: str = "run") -> None:
    """Copy ``files`` (record name -> path under ``out``) into ``dest``, paths made relative to ``root``; refused
    (FileNotFoundError naming the missing files, ``dest`` not created) when ``out`` is not a finished ``what``."""
    missing = [str(out / src) for src in files.values() if not (out / src).is_file()]
    if missing:
        raise FileNotFoundError(f"not a finished {what}: missing {', '.join(missing)}")
    dest.mkdir(parents=True, exist_ok=True)
    for name, src in files.items():
        if name.endswith(".png"):  # a figure: copied as it is
            data = (out / src).read_bytes()
            atomic.write(dest / name, lambda f: f.write(data), binary=True)
            continue
        text = (out / src).read_text()
        if name.endswith(".json"):
            text = json.dumps(relative_paths(json.loads(text), root), indent=2) + "\n"
        elif name.endswith(".toml"):
            text = _relative_text(text, root)
        atomic.write_text(dest / name, text)


def write_run_record(run_out, dest, *, root, metrics: str = "metrics.json") -> None:
    """Copy the record of a trained and evaluated run into ``dest``: :data:`RUN_FILES` from ``run_out`` (which
    holds train/ and the evaluation at ``metrics``: ``metrics.json`` for ``examples/hypliloc/studies/cache_variant.py --record``,
    ``eval/metrics.json`` in a study's run directory), paths made relative to ``root``.

    Raises:
        FileNotFoundError: a file of :data:`RUN_FILES` is missing from ``run_out`` (named).
    """
    files = {**RUN_FILES, "metrics.json": metrics}
    _copy_record(files, Path(run_out), Path(dest), Path(root).resolve())


def write_demo_record(demo_out, dest, *, root, wall_s: dict | None = None, env: dict | None = None) -> dict:
    """Copy the record of the demo in ``demo_out`` (``python -m hypliloc.demo --out DEMO_OUT``) into ``dest`` and
    write ``dest/record.json``; returns the summary.

    Args:
        demo_out: the demo's output directory, holding metrics.json, timings.json and train/.
        dest: the record directory (created; files of an earlier record there are replaced).
        root: the directory the run's paths are made relative to (the clone the demo ran in).
        wall_s: wall seconds measured around the demo, e.g. ``{"install": 95.0, "demo": 640.2}``; kept in
            timings.json and record.json, with their sum as ``"total"``.
        env: environment variables the run was made under (``{"ATEN_CPU_CAPABILITY": "avx2"}``), kept as
            ``"env"`` in timings.json and record.json.

    Raises:
        FileNotFoundError: a file of :data:`DEMO_FILES` is missing from ``demo_out`` (named): the demo did not finish.
    """
    demo_out, dest, root = Path(demo_out), Path(dest), Path(root).resolve()
    _copy_record(DEMO_FILES, demo_out, dest, root, what="demo")
    timings = json.loads((dest / "timings.json").read_text())
    if wall_s:
        timings["wall_s"] = {**wall_s, "total": sum(wall_s.values())}
    timings["env"] = dict(env or {})
    atomic.write_text(dest / "timings.json", json.dumps(timings, indent=2) + "\n")
    metrics = json.loads((dest / "metrics.json").read_text())
    run = json.loads((dest / "run.json").read_text())
    timings = json.loads((dest / "timings.json").read_text())
    summary = {
        "commit": run.get("git"),
        "versions": run.get("versions"),
        "machine": run.get("machine"),
        "precision": run.get("precision"),
        "env": timings["env"],
        "seconds": {**{k: v for k, v in timings.items() if k not in ("wall_s", "env")},
                    **({"wall": timings["wall_s"]} if "wall_s" in timings else {})},
        "epoch": metrics.get("epoch"),
        "test": {k: metrics[k] for k in ("mean", "baseline", "retrieval") if k in metrics},
        "heads": metrics.get("heads", {}),
    }
    atomic.write_text(dest / "record.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _minutes(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s} s" if m else f"{s} s"


def describe_demo(summary: dict) -> str:
    """The sentence the README gives for a demo record (``record.json``'s summary): the commit, the CPU, its ATen
    capability, the precision, the environment, the wall time of install and demo with the demo's steps, the fused
    head's test errors beside the constant-pose baseline, every head's mean translation error. tests/docs ties the README to every committed record with it.

    E.g. ``commit 1cccd69, AMD EPYC (ATen AVX2, float32), 2 cores, env ATEN_CPU_CAPABILITY=avx2: 14 min 2 s in all
    (install 40 s, demo 802 s: simulate 110 s, preprocess 25 s, train 640 s, evaluate 6 s); test mean 11.00 m /
    9.00 deg (median 8.00 m / 2.00 deg) against the constant pose's 140.18 m / 89.36 deg; heads 3d 150.00 m, sph
    20.00 m, fused 11.00 m``.
    """
    machine, precision, sec = summary["machine"], summary["precision"], summary["seconds"]
    amp = "bfloat16 autocast" if precision["resolved"] == "bf16" else "float32"
    env = " ".join(f"{k}={v}" for k, v in sorted(summary.get("env", {}).items()))
    env = f", env {env}" if env else ""
    steps = ", ".join(f"{k[:-2]} {sec[k]:.0f} s" for k in ("simulate_s", "preprocess_s", "train_s", "evaluate_s")
                      if k in sec)
    wall = sec.get("wall")
    if wall:
        time = f"{_minutes(wall['total'])} in all (install {wall['install']:.0f} s, demo {wall['demo']:.0f} s: {steps})"
    else:
        time = steps
    m, b = summary["test"]["mean"], summary["test"]["baseline"]
    heads = ", ".join(f"{name} {summary['heads'][name]['t_mean']:.2f} m" for name in ("3d", "sph", "fused")
                      if name in summary.get("heads", {}))
    commit = (summary.get("commit") or {}).get("commit", "")[:7]
    return (f"commit {commit}, {machine['cpu_model']} (ATen {machine['cpu_capability']}, {amp}), {machine['cores']} "
            f"cores{env}: {time}; test mean {m['t_mean']:.2f} m / {m['r_mean']:.2f} deg (median {m['t_median']:.2f} m / "
            f"{m['r_median']:.2f} deg) against the constant pose's {b['t_mean']:.2f} m / {b['r_mean']:.2f} deg"
            + (f"; heads {heads}" if heads else ""))


def main(argv: list[str] | None = None) -> int:
    from hypliloc.cli import guarded

    parser = argparse.ArgumentParser(prog="python -m hypliloc.record",
                                     description="copy a finished demo's record into a directory of the repository")
    parser.add_argument("--demo", required=True, help="the demo's output directory (make demo: runs/demo)")
    parser.add_argument("--out", required=True, help="the record directory, e.g. docs/runs/demo/amd-epyc-avx2")
    parser.add_argument("--root", default=".", help="the clone the demo ran in: paths become relative to it")
    parser.add_argument("--wall", action="append", default=[], metavar="NAME=SECONDS",
                        help="a wall time measured around the demo, repeatable (install=95 demo=640)")
    parser.add_argument("--env", action="append", default=[], metavar="VAR=VALUE",
                        help="an environment variable the run was made under, repeatable")
    args = parser.parse_args(argv)

    def pairs(items: list[str], flag: str, want: str) -> dict[str, str]:
        out = {}
        for item in items:
            name, sep, value = item.partition("=")
            if not sep or not name:
                raise ValueError(f"{flag} wants {want}, got {item!r}")
            out[name] = value
        return out

    def run(args) -> int:
        wall = pairs(args.wall, "--wall", "NAME=SECONDS")
        for name, value in wall.items():
            try:
                wall[name] = float(value)
            except ValueError:
                raise ValueError(f"--wall wants NAME=SECONDS, got {name}={value!r}") from None
        summary = write_demo_record(args.demo, args.out, root=args.root, wall_s=wall or None,
                                    env=pairs(args.env, "--env", "VAR=VALUE"))
        print(json.dumps(summary["test"]["mean"]))
        return 0

    return guarded("python -m hypliloc.record", run, args)


if __name__ == "__main__":
    sys.exit(main())

"""The ``paper`` model preset trained with the demo's recipe, beside ``tiny`` at equal epochs and equal wall time.

Every run uses the ``tiny`` training preset (the demo's recipe: batch 32, Adam 1e-3, cosine schedule, bfloat16
autocast, two local processes, ``sq_init = 2``) with the epochs of its spec and validation after every epoch, so
each run's ``log.jsonl`` holds the per-head validation errors of every epoch (the learning curve). A run is named
by a spec ``MODEL:EPOCHS`` with ``MODEL`` one of

- ``paper``: the paper's architecture as the ``paper`` model preset has it (4096 points, 32 x 720 range image,
  ResNet34, width 512, ``fusion_layout="paper"``, 35.5 M parameters);
- ``paper-published``: the same with ``fusion_layout="published"`` (the published code's layout, 30.0 M), the
  flag docs/hypliloc.md names against the fused head's rotation stall of the paper layout;
- ``tiny``: the demo's model.

The default specs ``paper:4 tiny:4 paper:1 tiny:11`` give the two comparisons: ``paper:4`` against ``tiny:4``
(equal epochs) and ``paper:1`` against ``tiny:11`` (the demo's epochs; one paper epoch takes about as long as the
demo's eleven: the table shows each run's training seconds, so the match is visible). Each model size reads its
own cache of the same simulated city (the point count and image size follow the model).

Each run is ``OUT/<model>-e<epochs>/train`` (``hypliloc train``) and ``.../eval/metrics.json`` (``best.pt`` on the
test runs). Resumable as ``benchmarks/ablation.py``'s studies: a run with ``metrics.json`` is never retrained, one
with a ``last.pt`` short of its epochs resumes exactly, and a run directory of another configuration is refused.

Writes ``OUT/results.md`` (test errors per run, training seconds and samples per second, and per head the
validation rotation error of every epoch beside the constant pose's), ``OUT/summary.json`` and
``OUT/rotation-curves.png`` (validation r mean per epoch, one panel per head, every run).

Usage::

    python benchmarks/paper_preset.py [--data data/sim] [--out runs/paper-preset] [--runs paper:4 tiny:4 ...]
                                      [--sim-preset default] [--override KEY=VALUE ...] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hypliloc.config import TrainConfig, get_preset, parse_key_values
from hypliloc.study import run_state, stamped, timed_run

#: ``MODEL`` of a spec -> (model preset, ModelConfig overrides)
MODELS = {
    "paper": ("paper", {}),
    "paper-published": ("paper", {"fusion_layout": "published"}),
    "tiny": ("tiny", None),  # None: the tiny training preset's own model overrides
}
DEFAULT_RUNS = ("paper:4", "tiny:4", "paper:1", "tiny:11")
HEADS = ("3d", "sph", "fused")


def parse_spec(spec: str) -> tuple[str, int]:
    """``"paper:4"`` -> ``("paper", 4)``.

    Raises:
        ValueError: an unknown model or an epoch count that is not a positive integer (the spec named).
    """
    model, sep, epochs = spec.partition(":")
    if not sep or model not in MODELS or not epochs.isdigit() or int(epochs) < 1:
        raise ValueError(f"run spec {spec!r}: expected MODEL:EPOCHS with MODEL one of {sorted(MODELS)} and "
                         "EPOCHS a positive integer")
    return model, int(epochs)


def run_config(model: str, epochs: int, overrides: dict | None = None) -> TrainConfig:
    """The tiny training preset with ``overrides`` (TrainConfig fields), ``model``'s network, ``epochs`` and
    validation after every epoch."""
    preset = get_preset("tiny")
    name, model_overrides = MODELS[model]
    model_overrides = preset.model_overrides if model_overrides is None else model_overrides
    return get_preset("tiny", **{**(overrides or {}), "model": name, "model_overrides": dict(model_overrides),
                                 "epochs": epochs, "eval_every": 1})


def run_name(model: str, epochs: int) -> str:
    return f"{model}-e{epochs}"


def epoch_records(directory: Path) -> list[dict]:
    """The epoch records of ``directory/train/log.jsonl`` (the last record of each epoch, as a resumed run may
    repeat one)."""
    path = directory / "train" / "log.jsonl"
    if not path.is_file():
        return []
    by_epoch: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            if "epoch" in record and "train" in record:
                by_epoch[int(record["epoch"])] = record
    return [by_epoch[e] for e in sorted(by_epoch)]


def collect(out: Path, specs: list[tuple[str, int]]) -> dict:
    """``{run name: {"model", "epochs", "metrics", "timing", "epochs_log"}}`` of the finished runs."""
    runs = {}
    for model, epochs in specs:
        directory = out / run_name(model, epochs)
        metrics = directory / "eval" / "metrics.json"
        if not metrics.is_file():
            continue
        timing = directory / "timing.json"
        runs[run_name(model, epochs)] = {
            "model": model, "epochs": epochs, "metrics": json.loads(metrics.read_text()),
            "timing": json.loads(timing.read_text()) if timing.is_file() else {},
            "epochs_log": epoch_records(directory), "parameters": parameter_count(model),
        }
    return runs


def parameter_count(model: str) -> int:
    """Parameters of ``model``'s network (built on the CPU, untrained)."""
    from hypliloc.model import build_model

    config = run_config(model, 1)
    return sum(p.numel() for p in build_model(config.model, **config.model_overrides).parameters())


def _training_seconds(run: dict) -> float:
    return sum(r.get("epoch_time_s", 0.0) for r in run["epochs_log"])


def _samples_per_s(run: dict) -> str:
    rates = [r["samples_per_s"] for r in run["epochs_log"] if r.get("samples_per_s")]
    return f"{min(rates):.0f}-{max(rates):.0f}" if rates else ""


def report(runs: dict, command: str) -> str:
    """The markdown of ``OUT/results.md``."""
    lines = [
        "# The paper preset beside tiny, with the demo's training recipe",
        "",
        f"Command: `{command}`. One seed (0) per run. Test errors of `best.pt` (the best validation epoch), mean "
        "over the two test runs; training seconds are the sum of the epochs' times (validation excluded).",
        "",
        "| run | parameters | epochs | best epoch | t mean (m) | t median (m) | r mean (deg) | r median (deg) | "
        "t mean per head 3d / sph / fused (m) | training s | samples/s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for name, run in runs.items():
        m, heads = run["metrics"]["mean"], run["metrics"]["heads"]
        per_head = " / ".join(f"{heads[h]['t_mean']:.1f}" for h in HEADS if h in heads)
        lines.append(
            f"| `{name}` | {run['parameters'] / 1e6:.2f} M | {run['epochs']} | {run['metrics']['epoch']} | {m['t_mean']:.2f} | {m['t_median']:.2f} | "
            f"{m['r_mean']:.2f} | {m['r_median']:.2f} | {per_head} | {_training_seconds(run):.0f} | "
            f"{_samples_per_s(run)} |")
    if runs:
        base = next(iter(runs.values()))["metrics"]["baseline"]
        lines += ["", f"Constant-pose baseline on the same test runs: {base['t_mean']:.2f} m / {base['r_mean']:.2f} "
                      f"deg (median {base['t_median']:.2f} m / {base['r_median']:.2f} deg)."]
    lines += ["", "Validation rotation error (r mean, deg) per epoch and head (3d / sph / fused):", "",
              "| run | " + " | ".join(f"epoch {e}" for e in range(1, 1 + max((r["epochs"] for r in runs.values()),
                                                                             default=0))) + " |",
              "|---|" + "---|" * max((r["epochs"] for r in runs.values()), default=0)]
    for name, run in runs.items():
        cells = []
        for record in run["epochs_log"]:
            heads = record.get("val", {}).get("heads", {})
            cells.append(" / ".join(f"{heads[h]['r_mean']:.1f}" for h in HEADS if h in heads))
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def rotation_figure(runs: dict, path: Path) -> Path:
    """Validation r mean per epoch, one panel per head, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(HEADS), figsize=(13, 4), sharey=True)
    for ax, head in zip(axes, HEADS):
        for name, run in runs.items():
            points = [(r["epoch"], r["val"]["heads"][head]["r_mean"]) for r in run["epochs_log"]
                      if head in r.get("val", {}).get("heads", {})]
            if points:
                ax.plot(*zip(*points), "o-", label=name)
        ax.set_title(f"{head} head")
        ax.set_xlabel("epoch")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("validation r mean (deg)")
    axes[-1].legend(fontsize=8)
    fig.suptitle("paper vs tiny model, the demo's recipe: validation rotation error per head")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/sim", help="simulated city (the demo's; simulated when missing)")
    parser.add_argument("--out", default="runs/paper-preset", help="output directory")
    parser.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), metavar="MODEL:EPOCHS",
                        help=f"runs, in order (default {' '.join(DEFAULT_RUNS)}); MODEL in {sorted(MODELS)}")
    parser.add_argument("--sim-preset", default="default", help="city preset when --data must be simulated")
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                        help="TrainConfig fields on top of the tiny preset (not model, model_overrides, epochs, "
                             "eval_every)")
    parser.add_argument("--dry-run", action="store_true", help="list the runs left and stop")
    args = parser.parse_args(argv)
    from hypliloc.sim.simulator import PRESETS

    if args.sim_preset not in PRESETS:
        parser.error(f"--sim-preset {args.sim_preset!r}: expected one of {sorted(PRESETS)}")
    out = Path(args.out)
    try:
        specs = [parse_spec(s) for s in args.runs]
        overrides = parse_key_values(args.override, "--override")
        bad = sorted({"model", "model_overrides", "epochs", "eval_every"} & set(overrides))
        if bad:
            raise ValueError(f"--override may not set {bad}: the run specs set them")
        states = {spec: run_state(out / run_name(*spec), run_config(*spec, overrides)) for spec in specs}
    except ValueError as e:
        parser.error(str(e))
    todo = [spec for spec in specs if states[spec] != "done"]
    stamped(f"{len(todo)} runs to do: " + ", ".join(f"{run_name(*s)} ({states[s]})" for s in todo))
    if todo and not args.dry_run:
        from hypliloc.sim.simulator import simulate
        from hypliloc.train import prepare_data

        data = Path(args.data)
        simulate(data, config=PRESETS[args.sim_preset], progress=False)
        caches: dict[str, Path] = {}
        for spec in todo:
            config = run_config(*spec, overrides)
            if config.model not in caches:
                stamped(f"preprocessing for the {config.model} model (reused when cached)")
                caches[config.model] = Path(prepare_data("sim", str(data), config,
                                                         cache=str(data / "hypliloc_cache"), progress=False))
            directory = out / run_name(*spec)
            stamped(f"training {run_name(*spec)} into {directory}")
            timed_run(config, caches[config.model], directory, run_name(*spec))
    if args.dry_run:
        return 0
    runs = collect(out, specs)
    command = " ".join(["python benchmarks/paper_preset.py", f"--data {args.data}", f"--out {args.out}",
                        f"--runs {' '.join(args.runs)}"]
                       + ([f"--sim-preset {args.sim_preset}"] if args.sim_preset != "default" else [])
                       + (["--override " + " ".join(args.override)] if args.override else []))
    text = report(runs, command)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    (out / "summary.json").write_text(json.dumps(
        {name: {k: run[k] for k in ("model", "epochs", "timing", "parameters")} | {"mean": run["metrics"]["mean"],
                                                                      "heads": run["metrics"]["heads"]}
         for name, run in runs.items()}, indent=2) + "\n")
    if runs:
        rotation_figure(runs, out / "rotation-curves.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

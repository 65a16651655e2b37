"""The ``paper`` model preset trained with the demo's recipe, beside ``tiny`` at equal epochs and equal wall time.

Every run uses one training preset, ``--recipe``: ``tiny`` (the default: the demo's recipe, batch 32, Adam 1e-3,
cosine schedule, ``amp = "auto"``, two local processes, ``sq_init = 2``) or ``paper`` (``TrainConfig``'s ``paper``
preset as ``hypliloc train --preset paper`` runs it: Adam 1e-3, weight decay 5e-4, StepLR 20 / 0.5, ``sq_init =
-3``, one process, two loader workers), with the epochs of its spec and validation after every epoch, so each
run's ``log.jsonl`` holds the per-head validation errors of every epoch (the learning curve). A run is named
by a spec ``MODEL:EPOCHS`` with ``MODEL`` one of

- ``paper``: the paper's architecture as the ``paper`` model preset has it (4096 points, 32 x 720 range image,
  ResNet34, width 512, with the printed ``fusion_layout="paper"``, 35.5 M parameters);
- ``paper-published``: the same with ``fusion_layout="published"`` (the published code's layout, 30.0 M: the
  preset's own, chosen against the fused head's rotation stall of the paper layout, docs/hypliloc.md);
- ``tiny``: the demo's model.

The default specs ``paper:4 tiny:4 paper:1 tiny:11`` give the two comparisons: ``paper:4`` against ``tiny:4``
(equal epochs) and ``paper:1`` against ``tiny:11`` (the demo's epochs; one paper epoch takes about as long as the
demo's eleven: the table shows each run's training seconds, so the match is visible). Each model size reads its
own cache of the same simulated city (the point count and image size follow the model).

Each run is ``OUT/<name>/train`` (``hypliloc train``) and ``.../eval/metrics.json`` (``best.pt`` on the test runs),
``<name>`` ``<model>-e<epochs>`` with the ``tiny`` recipe and ``<model>-<recipe>-recipe-e<epochs>`` with another.
Resumable as ``examples/hypliloc/studies/ablation.py``'s studies: a run with ``metrics.json`` is never retrained, one with a
``last.pt`` short of its epochs resumes exactly, and a run directory of another configuration is refused.
``--record DIR`` also writes each finished run's committed record to ``DIR/<name>`` (``hypliloc.study.write_record``:
metrics.json, run.json, epochs.csv, config.toml, timing.json) and skips a run whose record is there, so a study
continues on a machine whose ``OUT`` is empty; the report then reads every run from its record.

Writes ``OUT/results.md`` (test errors per run, training seconds and samples per second, and per head the
validation rotation error of every epoch beside the constant pose's), ``OUT/summary.json`` and
``OUT/rotation-curves.png`` (validation r mean per epoch, one panel per head, every run).

Usage::

    python -m examples.hypliloc.studies.paper_preset [--data data/sim] [--out runs/paper-preset] [--runs paper:4 tiny:4 ...]
                                      [--recipe tiny|paper] [--record DIR] [--sim-preset default]
                                      [--override KEY=VALUE ...] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hypliloc.config import TrainConfig, get_preset, parse_key_values
from hypliloc.study import TIMING_FILE, record_state, run_state, stamped, timed_run, write_record

#: ``MODEL`` of a spec -> (model preset, ModelConfig overrides)
MODELS = {
    "paper": ("paper", {"fusion_layout": "paper"}),
    "paper-published": ("paper", {"fusion_layout": "published"}),
    "tiny": ("tiny", None),  # None: the tiny training preset's own model overrides
}
DEFAULT_RUNS = ("paper:4", "tiny:4", "paper:1", "tiny:11")
HEADS = ("3d", "sph", "fused")
#: the training presets a study may start from (``--recipe``)
RECIPES = ("tiny", "paper")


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


def run_config(model: str, epochs: int, overrides: dict | None = None, recipe: str = "tiny") -> TrainConfig:
    """The training preset ``recipe`` with ``overrides`` (TrainConfig fields), ``model``'s network, ``epochs`` and
    validation after every epoch."""
    name, model_overrides = MODELS[model]
    model_overrides = get_preset("tiny").model_overrides if model_overrides is None else model_overrides
    return get_preset(recipe, **{**(overrides or {}), "model": name, "model_overrides": dict(model_overrides),
                                 "epochs": epochs, "eval_every": 1})


def run_name(model: str, epochs: int, recipe: str = "tiny") -> str:
    return f"{model}-e{epochs}" if recipe == "tiny" else f"{model}-{recipe}-recipe-e{epochs}"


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


def csv_epoch_records(path: Path) -> list[dict]:
    """A record's ``epochs.csv`` as :func:`epoch_records` gives ``log.jsonl``: per epoch ``{"epoch",
    "epoch_time_s", "samples_per_s", "val": {"heads": {head: {"r_mean", ...}}}}`` (the validation columns present)."""
    import csv

    records = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            record: dict = {"epoch": int(float(row["epoch"])), "val": {"heads": {}}}
            for key in ("epoch_time_s", "samples_per_s"):
                if row.get(key):
                    record[key] = float(row[key])
            for column, value in row.items():
                parts = column.split("/")
                if value and len(parts) == 4 and parts[:2] == ["val", "heads"]:
                    record["val"]["heads"].setdefault(parts[2], {})[parts[3]] = float(value)
            records.append(record)
    return records


def collect(out: Path, specs: list[tuple[str, int]], recipe: str = "tiny", record: Path | None = None) -> dict:
    """``{run name: {"model", "epochs", "metrics", "timing", "epochs_log"}}`` of the finished runs: from their
    records under ``record`` when given, else from their run directories under ``out``."""
    runs = {}
    for model, epochs in specs:
        name = run_name(model, epochs, recipe)
        if record is not None:
            directory = record / name
            metrics, timing = directory / "metrics.json", directory / TIMING_FILE
            log = csv_epoch_records(directory / "epochs.csv") if metrics.is_file() else []
        else:
            directory = out / name
            metrics, timing = directory / "eval" / "metrics.json", directory / "timing.json"
            log = epoch_records(directory)
        if not metrics.is_file():
            continue
        runs[name] = {
            "model": model, "epochs": epochs, "metrics": json.loads(metrics.read_text()),
            "timing": json.loads(timing.read_text()) if timing.is_file() else {},
            "epochs_log": log, "parameters": parameter_count(model),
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


def _recipe_words(recipe: str) -> str:
    return "the demo's training recipe" if recipe == "tiny" else f"the {recipe} preset's training recipe"


def report(runs: dict, command: str, recipe: str = "tiny") -> str:
    """The markdown of ``OUT/results.md``."""
    lines = [
        f"# The paper preset beside tiny, with {_recipe_words(recipe)}",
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


def rotation_figure(runs: dict, path: Path, recipe: str = "tiny") -> Path:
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
    fig.suptitle(f"paper vs tiny model, {_recipe_words(recipe)}: validation rotation error per head")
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
    parser.add_argument("--recipe", default="tiny", choices=RECIPES,
                        help="the training preset every run starts from (default tiny, the demo's)")
    parser.add_argument("--record", type=Path, metavar="DIR",
                        help="write each finished run's record to DIR/<name> and skip runs recorded there")
    parser.add_argument("--sim-preset", default="default", help="city preset when --data must be simulated")
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                        help="TrainConfig fields on top of the recipe (not model, model_overrides, epochs, "
                             "eval_every)")
    parser.add_argument("--dry-run", action="store_true", help="list the runs left and stop")
    args = parser.parse_args(argv)
    from hypliloc.sim.simulator import PRESETS

    if args.sim_preset not in PRESETS:
        parser.error(f"--sim-preset {args.sim_preset!r}: expected one of {sorted(PRESETS)}")
    out, recipe = Path(args.out), args.recipe
    try:
        specs = [parse_spec(s) for s in args.runs]
        overrides = parse_key_values(args.override, "--override")
        bad = sorted({"model", "model_overrides", "epochs", "eval_every"} & set(overrides))
        if bad:
            raise ValueError(f"--override may not set {bad}: the run specs set them")
        configs = {spec: run_config(*spec, overrides, recipe) for spec in specs}
        states = {}
        for spec, config in configs.items():
            name = run_name(*spec, recipe)
            recorded = args.record is not None and record_state(args.record / name, config) == "done"
            states[spec] = "recorded" if recorded else run_state(out / name, config)
    except ValueError as e:
        parser.error(str(e))
    todo = [spec for spec in specs if states[spec] not in ("done", "recorded")]
    unrecorded = [spec for spec in specs if args.record is not None and states[spec] == "done"]
    stamped(f"{len(todo)} runs to do: " + ", ".join(f"{run_name(*s, recipe)} ({states[s]})" for s in todo))
    if args.dry_run:
        return 0
    root = Path.cwd()
    for spec in unrecorded:  # finished in OUT, not yet recorded
        write_record(out / run_name(*spec, recipe), args.record / run_name(*spec, recipe), root,
                     _timing(out / run_name(*spec, recipe)))
    if todo:
        from hypliloc.sim.simulator import simulate
        from hypliloc.prepare import prepare_data

        data = Path(args.data)
        simulate(data, config=PRESETS[args.sim_preset], progress=False)
        caches: dict[str, Path] = {}
        for spec in todo:
            config = configs[spec]
            if config.model not in caches:
                stamped(f"preprocessing for the {config.model} model (reused when cached)")
                caches[config.model] = Path(prepare_data("sim", str(data), config,
                                                         cache=str(data / "hypliloc_cache"), progress=False))
            name = run_name(*spec, recipe)
            stamped(f"training {name} into {out / name}")
            timed_run(config, caches[config.model], out / name, name)
            if args.record is not None:
                write_record(out / name, args.record / name, root, _timing(out / name))
    runs = collect(out, specs, recipe, args.record)
    command = " ".join(["python -m examples.hypliloc.studies.paper_preset", f"--data {args.data}",
                        f"--out {args.out}", f"--runs {' '.join(args.runs)}"]
                       + ([f"--recipe {recipe}"] if recipe != "tiny" else [])
                       + ([f"--record {args.record}"] if args.record is not None else [])
                       + ([f"--sim-preset {args.sim_preset}"] if args.sim_preset != "default" else [])
                       + (["--override " + " ".join(args.override)] if args.override else []))
    text = report(runs, command, recipe)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    (out / "summary.json").write_text(json.dumps(
        {name: {k: run[k] for k in ("model", "epochs", "timing", "parameters")} | {"mean": run["metrics"]["mean"],
                                                                      "heads": run["metrics"]["heads"]}
         for name, run in runs.items()}, indent=2) + "\n")
    if runs:
        rotation_figure(runs, out / "rotation-curves.png", recipe)
    print(text)
    return 0


def _timing(directory: Path) -> dict | None:
    path = directory / "timing.json"
    return json.loads(path.read_text()) if path.is_file() else None


if __name__ == "__main__":
    sys.exit(main())

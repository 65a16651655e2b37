"""The hyperbolic branch of the fusion blocks, measured: four forms of it, several seeds, Welch's t-tests.

On the demo's recipe (the ``tiny`` training preset on the default simulated city, the demo's cache) this trains,
for each seed, four networks that differ only in the hyperbolic branch of the space-specific interaction
(``hypgeo.nn.DualSpaceAttention``):

- ``paper``: the preset as it is (the published code): ``exp_0^c`` of the block's input, c = 0.1 fixed, then the
  same metric attention as the Euclidean branch on the ball coordinates;
- ``geodesic``: ``hyperbolic="geodesic"``: hyperbolic attention (distance scores, gyromidpoint) and ``log_0^c`` back;
- ``none``: ``hyperbolic_branch=False``, the Euclidean branch alone (the paper's "w/o hyperbolic");
- ``raw_learnable_c``: ``ball_input="raw"`` and ``learnable_curvature=True``: exp_0 maps the nodes before eq.
  merge's l2 normalisation (so it sees their norms) at a curvature learnt per block, starting at 0.1.

Each run is ``OUT/<variant>/seed<k>/train`` (``hypliloc train``) and ``OUT/<variant>/seed<k>/eval/metrics.json``
(its ``best.pt``, chosen on the validation run, on the test runs). Resumable as ``examples/hypliloc/studies/ablation.py``: a run
with ``metrics.json`` is never retrained, one with a ``last.pt`` short of its epochs resumes exactly, and a run
directory of another configuration is refused. A run whose loss turns NaN/Inf (``NonFiniteLossError``) is recorded
in ``failed.json``, reported as diverged and not retried (the same seed diverges again); the study goes on.

Writes ``OUT/results.md``: per variant the test errors (mean over the test runs, then mean +- sample std over the
seeds, and every seed's t mean), the learnt curvatures, and Welch's two-sided t-test of each variant against
``paper`` on the t mean and the r mean; and ``OUT/summary.json`` with every run's numbers and wall time.

Usage::

    python -m examples.hypliloc.studies.hyperbolic_branch [--data data/sim | --cache CACHE]
        [--out runs/hyperbolic-branch] [--seeds 3] [--epochs 8] [--variants paper geodesic ...]
        [--override KEY=VALUE ...] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hypliloc.config import TrainConfig, get_preset, parse_key_values
from hypliloc.model.config import ModelConfig
from hypliloc.record import relative_paths
from hypliloc.study import format_mean_std, mean_std, run_state, stamped, timed_run
from hypliloc.train import NonFiniteLossError

# Welch's test: a public tool of the repository (benchmarks/__init__.py), importable from the repository root,
# where this study runs
from benchmarks import significance

from . import recipe

#: the study's recipe, committed beside this script: the training preset, epochs and seeds unless ``--epochs`` /
#: ``--seeds`` are given, and each form's ModelConfig overrides (a ``[variants.NAME]`` table)
RECIPE_FILE = recipe.RECIPES / "hyperbolic_branch.toml"
#: the recipe's keys and their TOML types
RECIPE_KEYS = {"preset": str, "epochs": int, "seeds": int, "variants": dict}


def load_recipe(path: str | Path = RECIPE_FILE) -> dict:
    """The recipe in the TOML file ``path``: ``{"preset", "epochs", "seeds", "variants"}`` (``recipe.load``), each
    variant a table of ModelConfig fields.

    Raises:
        ValueError: what ``recipe.load`` raises, a variant that is not a table, or one naming a field that
            ``ModelConfig`` lacks (naming the file, the variant and the value).
    """
    data = recipe.load(path, RECIPE_KEYS)
    if not data["variants"]:
        raise ValueError(f"{path}: [variants] names no form")
    for name, overrides in data["variants"].items():
        if not isinstance(overrides, dict):
            raise ValueError(f"{path}: variants.{name} must be a table of ModelConfig fields, got {overrides!r}")
        recipe.check_fields(path, f"variants.{name}", overrides, ModelConfig)
    return data


RECIPE = load_recipe()
TRAIN_PRESET = RECIPE["preset"]
#: ModelConfig overrides of each variant, on top of the training preset's own
VARIANTS = RECIPE["variants"]
DEFAULT_EPOCHS = RECIPE["epochs"]
DEFAULT_SEEDS = RECIPE["seeds"]
STATS = ("t_mean", "t_median", "r_mean", "r_median")


def run_config(variant: str, seed: int, epochs: int, overrides: dict | None = None) -> TrainConfig:
    """The recipe's training preset with ``overrides`` (TrainConfig fields), ``epochs``, ``seed`` and the variant's
    model overrides."""
    preset = get_preset(TRAIN_PRESET)
    return get_preset(TRAIN_PRESET, **{**(overrides or {}), "epochs": epochs, "seed": seed,
                                 "model_overrides": {**preset.model_overrides, **VARIANTS[variant]}})


def learnt_curvatures(checkpoint: Path) -> list[float]:
    """The learnt curvature ``c`` of every fusion block of a checkpoint, in the model's order (empty for a fixed one):
    ``softplus(isp_c)`` (``...to_ball.curvature.isp_c``, hypgeo's and geoopt's parametrisation); a checkpoint of
    the earlier form (``...to_ball.curvature.log_c``) is converted first by ``hypgeo.nn.maps.migrate_log_c``."""
    import torch

    from hypgeo.nn.maps import migrate_log_c
    from hypliloc.checkpoint import load_checkpoint

    state = load_checkpoint(checkpoint)["model"]
    migrate_log_c(state)
    return [float(torch.nn.functional.softplus(state[k].double())) for k in state
            if k.endswith("to_ball.curvature.isp_c")]


def collect(out: Path, variants: list[str], seeds: list[int]) -> dict:
    """``{variant: {"seeds": {seed: {"metrics": metrics.json, "c": [...], "wall_s": ...}}, "failed": {seed:
    error}}}`` of the finished runs (a run that diverged, ``failed.json``, is listed apart)."""
    runs: dict = {v: {"seeds": {}, "failed": {}} for v in variants}
    for v in variants:
        for s in seeds:
            directory = out / v / f"seed{s}"
            metrics = directory / "eval" / "metrics.json"
            if (directory / "failed.json").is_file():
                runs[v]["failed"][s] = json.loads((directory / "failed.json").read_text())["error"]
                continue
            if not metrics.is_file():
                continue
            entry = {"metrics": json.loads(metrics.read_text()), "c": learnt_curvatures(directory / "train" / "best.pt")}
            timing = directory / "timing.json"
            if timing.is_file():
                entry["wall_s"] = json.loads(timing.read_text())["wall_s"]
            runs[v]["seeds"][s] = entry
    return runs


def _summary(values: list[float]) -> tuple[float, float, int] | None:
    if len(values) < 2:
        return None
    m, s = mean_std(values)
    return m, s, len(values)


def report(runs: dict, variants: list[str], seeds: list[int], command: str) -> str:
    """The markdown of ``OUT/results.md``."""
    lines = [
        "# The hyperbolic branch: four forms, " + f"{len(seeds)} seeds each",
        "",
        f"Command: `{command}`. Test errors of `best.pt` (chosen on the validation run): the mean over the test runs "
        "of each run's statistic, then mean ± sample std over the seeds.",
        "",
        "| variant | seeds | t mean (m) | t median (m) | r mean (deg) | r median (deg) | t mean per seed | learnt c per block |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v in variants:
        per_seed = runs.get(v, {}).get("seeds", {})
        failed = runs.get(v, {}).get("failed", {})
        done = sorted(per_seed)
        cells = [format_mean_std([per_seed[s]["metrics"]["mean"][k] for s in done]) for k in STATS]
        seed_t = ", ".join(f"{per_seed[s]['metrics']['mean']['t_mean']:.2f}" for s in done) or "not yet run"
        cs = "; ".join(", ".join(f"{c:.3g}" for c in per_seed[s]["c"]) for s in done if per_seed[s]["c"]) or "fixed 0.1"
        if failed:
            seed_t += "; diverged: " + ", ".join(f"seed {s}" for s in sorted(failed))
        lines.append(f"| `{v}` | {len(done)}/{len(seeds)} | " + " | ".join(cells) + f" | {seed_t} | {cs} |")
    baselines = [e["metrics"]["baseline"]["t_mean"] for per in runs.values() for e in per["seeds"].values()]
    if baselines:
        lines += ["", f"Constant-pose baseline on the same test runs: {baselines[0]:.2f} m."]
    lines += ["", "Welch's two-sided t-test against `paper` (`benchmarks/significance.py`'s formula):", "",
              "| comparison | statistic | paper | variant | t | df | p |", "|---|---|---|---|---:|---:|---:|"]
    def seeds_of(v: str) -> dict:
        return runs.get(v, {}).get("seeds", {})

    paper = seeds_of("paper")
    for v in variants:
        if v == "paper":
            continue
        for key in ("t_mean", "r_mean"):
            a = _summary([paper[s]["metrics"]["mean"][key] for s in sorted(paper)])
            b = _summary([seeds_of(v)[s]["metrics"]["mean"][key] for s in sorted(seeds_of(v))])
            if a is None or b is None:
                lines.append(f"| paper -> {v} | {key} | | | | | fewer than 2 seeds |")
                continue
            t, nu, p = significance.welch(a, b)
            lines.append(f"| paper -> {v} | {key} | {a[0]:.2f} ± {a[1]:.2f} | {b[0]:.2f} ± {b[1]:.2f} | "
                         f"{t:.2f} | {nu:.1f} | {p:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/sim", help="simulated city (the demo's; simulated when missing)")
    parser.add_argument("--cache", help="an existing preprocessing cache of the city to train on (instead of --data)")
    parser.add_argument("--sim-preset", default="default", help="city preset when --data must be simulated")
    parser.add_argument("--out", default="runs/hyperbolic-branch", help="output directory")
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help=f"seeds 0..N-1 (default {DEFAULT_SEEDS})")
    parser.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS, help=f"epochs per run (default {DEFAULT_EPOCHS})")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), help="which forms")
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                        help="TrainConfig fields on top of the tiny preset (not epochs, seed, model_overrides)")
    parser.add_argument("--dry-run", action="store_true", help="list the runs left and stop")
    args = parser.parse_args(argv)
    if args.cache and not Path(args.cache, "manifest.json").is_file():
        parser.error(f"--cache {args.cache}: not a preprocessing cache (no manifest.json)")
    if args.seeds < 1 or args.epochs < 1:
        parser.error(f"--seeds and --epochs must be >= 1; got {args.seeds}, {args.epochs}")
    try:
        overrides = parse_key_values(args.override, "--override")
        bad = sorted({"epochs", "seed", "model_overrides"} & set(overrides))
        if bad:
            raise ValueError(f"--override may not set {bad}: the study sets them")
        run_config("paper", 0, args.epochs, overrides)
    except ValueError as e:
        parser.error(str(e))
    from hypliloc.sim.simulator import PRESETS

    if args.sim_preset not in PRESETS:
        parser.error(f"--sim-preset {args.sim_preset!r}: expected one of {sorted(PRESETS)}")
    out, seeds = Path(args.out), list(range(args.seeds))

    todo = []
    for seed in seeds:  # seed-major: every variant gets its first seed before any gets a second
        for v in args.variants:
            directory = out / v / f"seed{seed}"
            state = run_state(directory, run_config(v, seed, args.epochs, overrides))
            if state != "done" and not (directory / "failed.json").is_file():
                todo.append((v, seed, state))
    stamped(f"{len(todo)} runs to do: " + ", ".join(f"{v}/seed{s} ({st})" for v, s, st in todo))
    if todo and not args.dry_run:
        from hypliloc.sim.simulator import PRESETS, simulate
        from hypliloc.prepare import prepare_data

        if args.cache:
            cache = args.cache
        else:
            data = Path(args.data)
            simulate(data, config=PRESETS[args.sim_preset], progress=False)
            cache = prepare_data("sim", str(data), run_config("paper", 0, args.epochs, overrides),
                                 cache=str(data / "hypliloc_cache"), progress=False)
        for v, seed, _ in todo:
            directory = out / v / f"seed{seed}"
            stamped(f"training {v} seed {seed} into {directory}")
            try:
                timed_run(run_config(v, seed, args.epochs, overrides), Path(cache), directory, f"{v} seed {seed}")
            except (NonFiniteLossError, RuntimeError) as e:  # RuntimeError: a training process's, re-raised
                if not isinstance(e, NonFiniteLossError) and "NonFiniteLossError" not in str(e):
                    raise
                directory.mkdir(parents=True, exist_ok=True)
                (directory / "failed.json").write_text(json.dumps({"error": str(e)}, indent=2) + "\n")
                stamped(f"{v} seed {seed} diverged (recorded in {directory / 'failed.json'}): {e}")
                continue
    if args.dry_run:
        return 0
    runs = collect(out, args.variants, seeds)
    def shown(path) -> str:  # the report is committed: no directory of this machine in it
        return relative_paths(str(Path(path).resolve()), Path.cwd().resolve())

    command = "python -m examples.hypliloc.studies.hyperbolic_branch " + " ".join(
        [f"--cache {shown(args.cache)}" if args.cache else f"--data {shown(args.data)}", f"--out {shown(args.out)}",
         f"--seeds {args.seeds}", f"--epochs {args.epochs}"]
        + (["--variants " + " ".join(args.variants)] if args.variants != list(VARIANTS) else [])
        + (["--override " + " ".join(args.override)] if args.override else []))
    text = report(runs, args.variants, seeds, command)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    (out / "summary.json").write_text(json.dumps(
        {v: {"seeds": {str(s): {"mean": e["metrics"]["mean"], "baseline": e["metrics"]["baseline"], "c": e["c"],
                                "wall_s": e.get("wall_s")} for s, e in per["seeds"].items()},
             "failed": {str(s): err for s, err in per["failed"].items()}} for v, per in runs.items()},
        indent=2) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A short training run of the ``tiny`` preset on an existing cache, evaluated on its test runs: one probe of a recipe.

It trains on a cache that is already there, so probes of the training recipe share one cache. The configuration
is the ``tiny`` training preset with ``--epochs``, validation only after the last epoch, data loaded in the
training process (``num_workers=0``), one intra-op thread, and on top the ``--override KEY=VALUE`` TrainConfig
fields (which may change any of those, e.g. ``eval_every=4``) and ``--model KEY=VALUE`` ModelConfig fields. Trains
into ``OUT/NAME/train``, evaluates ``best.pt`` on the test split into ``OUT/NAME`` and prints (and
appends to ``OUT/results.txt``) one line::

    RESULT NAME: t MEAN/MEDIAN m r MEAN/MEDIAN deg heads 3d: ..., sph: ..., fused: ... train SECONDS s

``--record DIR`` also writes the run's committed record to ``DIR/NAME`` and skips a run whose record is there.

The 2-epoch probes of docs/changelog.md (2026-12-15, "How the demo's recipe was found", third table) ran on the 16-run default city's full-FPS caches
(``hypliloc preprocess --dataset sim --root data/sim --preset paper --num-points 1024 --height 32 --width 360``:
FPS sampling, add ``--rotation-frame world`` for the world-frame one), with the preset of that time pinned by
``--override processes=1 batch_size=16 --model "sa_neighbours=(16,16)"``, e.g.::

    python -m examples.hypliloc.studies.cache_variant lr2e3 --cache data/sim/hypliloc_cache/sim-329ca34341 --epochs 2 \\
        --override processes=1 batch_size=16 lr=0.002 --model "sa_neighbours=(16,16)"
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from hypliloc.config import get_preset, parse_key_values
from hypliloc.evaluate import evaluate
from hypliloc.record import write_run_record
from hypliloc.train import train


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", help="run name: the output goes to OUT/NAME")
    parser.add_argument("--cache", required=True, help="a preprocessing cache for the tiny model")
    parser.add_argument("--out", default="runs/cache-variants", help="output base directory")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE", help="TrainConfig fields")
    parser.add_argument("--model", nargs="*", default=[], metavar="KEY=VALUE", help="ModelConfig fields")
    parser.add_argument("--record", type=Path, metavar="DIR",
                        help="also write the run's committed record to DIR/NAME (hypliloc.record.write_run_record: "
                             "metrics.json, run.json, epochs.csv, config.toml); a run whose record exists is skipped")
    args = parser.parse_args(argv)
    if args.record is not None and (args.record / args.name / "metrics.json").is_file():
        print(f"{args.record / args.name}: recorded already, skipped")
        return

    base = get_preset("tiny")
    settings = {"epochs": args.epochs, "preprocess": {}, "threads": 1, "num_workers": 0, "eval_every": args.epochs}
    try:
        config = dataclasses.replace(base, **{
            **settings, **parse_key_values(args.override, "--override"),  # an --override wins over the probe's
            "model_overrides": {**base.model_overrides, **parse_key_values(args.model, "--model")},
        })
    except (TypeError, ValueError) as e:
        parser.error(str(e))
    out = Path(args.out) / args.name
    t0 = time.perf_counter()
    train(config, args.cache, out / "train", progress=False)
    seconds = time.perf_counter() - t0
    result = evaluate(out / "train" / "best.pt", args.cache, out, split="test", batch_size=config.eval_batch_size)
    m = result["mean"]
    heads = ", ".join(f"{k}: {v['t_mean']:.1f}" for k, v in result["heads"].items())
    line = (f"RESULT {args.name}: t {m['t_mean']:.1f}/{m['t_median']:.1f} m r {m['r_mean']:.1f}/{m['r_median']:.2f} "
            f"deg heads {heads} train {seconds:.0f} s")
    print(line)
    with open(Path(args.out) / "results.txt", "a") as f:
        f.write(line + "\n")
    if args.record is not None:
        write_run_record(out, args.record / args.name, root=Path.cwd())


if __name__ == "__main__":
    main()

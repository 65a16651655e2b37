"""One training recipe on a simulated city, end to end: the experiments behind the ``tiny`` preset and the default city.

Simulates the city (``--train-runs``, ``--scan-interval``; reused when already there), preprocesses it for the model
(``--preprocess KEY=VALUE`` overrides of ``PreprocessConfig``), trains the ``tiny`` training preset with
``--override KEY=VALUE`` (``TrainConfig`` fields) and ``--model KEY=VALUE`` (``ModelConfig`` fields), evaluates
``best.pt`` (chosen on the validation run) on the test runs: the demo's pipeline (``hypliloc.demo.run_demo``) with
that recipe, so a finished step is reused. Then prints the per-epoch log and one line::

    RESULT NAME: test t MEAN/MEDIAN m r MEAN/MEDIAN deg; baseline B m; ratio MEAN/B; ...

Examples (the rows of the table in docs/hypliloc.md, "The demo")::

    python -m examples.hypliloc.studies.train_variant crop --data /tmp/sim4 --train-runs 4 --epochs 12 \\
        --preprocess height=64 crop_bottom_half=True
    python -m examples.hypliloc.studies.train_variant runs8 --data /tmp/sim8 --train-runs 8 --epochs 12
    python -m examples.hypliloc.studies.train_variant yaw30 --data /tmp/sim4 --train-runs 4 --epochs 12 --override yaw_jitter_deg=30
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from hypliloc.config import get_preset, parse_key_values
from hypliloc.sim.simulator import PRESETS as SIM_PRESETS
from hypliloc.sim.simulator import SimConfig
from hypliloc.demo import run_demo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", help="run name: the output goes to OUT/NAME")
    parser.add_argument("--out", default="runs/variants", help="output base directory (default runs/variants)")
    parser.add_argument("--data", required=True, help="simulated city directory (simulated there when missing)")
    parser.add_argument("--sim-preset", default="default", choices=sorted(SIM_PRESETS), help="city preset")
    parser.add_argument("--train-runs", type=int, help="training runs of the city (default: the preset's)")
    parser.add_argument("--scan-interval", type=float, help="seconds between scans (default: the preset's)")
    parser.add_argument("--epochs", type=int, default=get_preset("tiny").epochs, help="training epochs")
    parser.add_argument("--preprocess", nargs="*", default=[], metavar="KEY=VALUE", help="PreprocessConfig overrides")
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE", help="TrainConfig overrides")
    parser.add_argument("--model", nargs="*", default=[], metavar="KEY=VALUE", help="ModelConfig overrides")
    args = parser.parse_args()

    sim: SimConfig = SIM_PRESETS[args.sim_preset]
    if args.train_runs is not None:
        sim = dataclasses.replace(sim, runs=(args.train_runs, *sim.runs[1:]))
    if args.scan_interval is not None:
        sim = dataclasses.replace(sim, scan_interval_s=args.scan_interval)
    preset = get_preset("tiny")
    overrides = {
        "epochs": args.epochs,
        # on top of the preset's own (the tiny preset's FPS pool stays unless --preprocess or
        # --override preprocess=... replaces it)
        "preprocess": {**preset.preprocess, **parse_key_values(args.preprocess, "--preprocess")},
        "model_overrides": {**preset.model_overrides, **parse_key_values(args.model, "--model")},
    }
    overrides.update(parse_key_values(args.override, "--override"))
    out = Path(args.out) / args.name
    # the demo's pipeline (simulate, preprocess, train, evaluate; finished steps reused) with this recipe
    result = run_demo(str(out), args.data, sim_config=sim, overrides=overrides, progress=False)
    timings = json.loads((out / "timings.json").read_text())
    for line in (out / "train" / "log.jsonl").read_text().splitlines():
        record = json.loads(line)
        fused = {k: v for k, v in record["train"].items() if k.endswith("/fused")}
        val = record.get("val", {})
        val_text = f" | val t_mean {val['t_mean']:.1f} m r_mean {val['r_mean']:.1f} deg" if val else ""
        print(f"epoch {record['epoch']}: " + " ".join(f"{k} {v:.3f}" for k, v in fused.items()) + val_text)
    m, b = result["mean"], result["baseline"]
    print(
        f"RESULT {args.name}: test t {m['t_mean']:.1f}/{m['t_median']:.1f} m r {m['r_mean']:.1f}/{m['r_median']:.1f} deg;"
        f" baseline {b['t_mean']:.1f} m; ratio {m['t_mean'] / b['t_mean']:.2f};"
        f" simulate {timings['simulate_s']:.0f} s, preprocess {timings['preprocess_s']:.0f} s,"
        f" train {timings['train_s']:.0f} s"
    )


if __name__ == "__main__":
    main()

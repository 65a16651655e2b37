"""The main job (``make demo``): simulate the default city, preprocess it, train the ``tiny`` preset, evaluate.

Steps, each reused when already done (so a second run only re-evaluates):

1. ``hypliloc.sim.simulator.simulate``: the default city and its runs (16 train, 1 val, 2 test) into ``data``;
2. preprocessing for the tiny model (1024 points, a 32 x 360 range image) into ``data/hypliloc_cache``;
3. ``hypliloc.train.train`` with the ``tiny`` training preset into ``out/train`` (two training processes, see
   :mod:`hypliloc.launch`; resumed from ``last.pt`` if an earlier demo was interrupted; best epoch by the
   *validation* run); the preset's ``amp="auto"`` trains in bfloat16 where this machine computes it natively and
   in float32 elsewhere, said in one ``precision:`` line by the training (:mod:`hypliloc.precision`);
4. ``hypliloc.evaluate.evaluate`` of ``best.pt`` on the two held-out test runs, in the precision ``amp="auto"``
   gives here (its line printed only when the training was reused, so a demo prints one):
   ``out/metrics.json`` and ``out/trajectory.png``;

then prints the model's mean errors beside the constant-mean-pose baseline's.

``python -m hypliloc.demo [--out runs/demo] [--data data/sim] [--epochs N] [--workers N] [--debug]``: a
mistake (a bad value, a --data that is a file) is one ``error:`` line and exit status 2, Ctrl-C exit status 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from hypliloc.config import get_preset


def _log(msg: str) -> None:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def run_demo(
    out: str = "runs/demo",
    data: str = "data/sim",
    *,
    epochs: int | None = None,
    workers: int | None = None,
    progress: bool = True,
    sim_config=None,
    overrides: dict | None = None,
) -> dict:
    """Run the demo (see the module docstring); returns the metrics dict written to ``out/metrics.json``.

    ``sim_config`` (a ``SimConfig``; default: the default city) and ``overrides`` (TrainConfig fields on top of the
    tiny preset) exist for tests and experiments; ``make demo`` uses neither.
    """
    from hypliloc.sim.simulator import simulate
    from hypliloc.evaluate import evaluate
    from hypliloc.study import training_progress
    from hypliloc.prepare import prepare_data
    from hypliloc.train import train

    out_dir, data_dir = Path(out), Path(data)
    config = get_preset("tiny", **(overrides or {}))
    if epochs is not None:
        config = dataclasses.replace(config, epochs=epochs)
    timings = {}

    t0 = time.perf_counter()
    _log(f"1/4 simulating the default city into {data_dir} (reused when complete)")
    simulate(data_dir, config=sim_config, workers=workers, progress=progress)
    timings["simulate_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    _log("2/4 preprocessing (1024 points, 32 x 360 range image; reused when cached)")
    cache = prepare_data("sim", str(data_dir), config, cache=str(data_dir / "hypliloc_cache"), progress=progress)
    timings["preprocess_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    train_dir = out_dir / "train"
    state = training_progress(train_dir, config)
    if state == "done":
        _log(f"3/4 training: {train_dir / 'last.pt'} is complete, reused")
    else:
        _log(f"3/4 training the tiny preset for {config.epochs} epochs into {train_dir}"
             + (" (resuming)" if state == "partial" else ""))
        train(config, cache, train_dir, resume=state == "partial", progress=progress)
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    _log("4/4 evaluating best.pt (chosen on the validation run) on the test runs")
    result = evaluate(train_dir / "best.pt", cache, out_dir, split="test", batch_size=config.eval_batch_size,
                      amp=config.amp, announce_precision=state == "done")
    timings["evaluate_s"] = time.perf_counter() - t0
    (out_dir / "timings.json").write_text(json.dumps(timings, indent=2) + "\n")

    m, b = result["mean"], result["baseline"]
    print()
    print(f"model    (mean over test runs): {m['t_mean']:.2f} m / {m['r_mean']:.2f} deg "
          f"(median {m['t_median']:.2f} m / {m['r_median']:.2f} deg)")
    print(f"baseline (constant mean pose):  {b['t_mean']:.2f} m / {b['r_mean']:.2f} deg "
          f"(median {b['t_median']:.2f} m / {b['r_median']:.2f} deg)")
    r = result["retrieval"]
    print(f"retrieval (nearest training range image): {r['t_mean']:.2f} m / {r['r_mean']:.2f} deg "
          f"(median {r['t_median']:.2f} m / {r['r_median']:.2f} deg)")
    print(f"translation error: {m['t_mean'] / b['t_mean']:.1%} of the baseline's; "
          f"wrote {out_dir / 'metrics.json'} and {out_dir / 'trajectory.png'}")
    print("time: " + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in timings.items()))
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hypliloc.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/demo", help="output directory (default: runs/demo)")
    parser.add_argument("--data", default="data/sim", help="simulated dataset directory (default: data/sim)")
    parser.add_argument("--epochs", type=int, help="training epochs (default: the tiny preset's)")
    parser.add_argument("--workers", type=int, help="simulator processes (default: all cores)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--debug", action="store_true", help="let an error's traceback through")
    args = parser.parse_args(argv)
    for name in ("epochs", "workers"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name} must be a positive integer, got {getattr(args, name)}")
    from hypliloc.cli import guarded

    def run(a: argparse.Namespace) -> int:
        run_demo(a.out, a.data, epochs=a.epochs, workers=a.workers, progress=not a.no_progress)
        return 0

    return guarded(parser.prog, run, args)


if __name__ == "__main__":
    sys.exit(main())

"""Memory of one training step of a preset against the batch size, on CPU: the basis of the GPU batch guidance.

For each batch size a fresh subprocess builds the preset's network and loss with Adam (``hypliloc.train``'s
``TrainStep``), takes one warm-up step, resets the kernel's peak resident set (``/proc/self/clear_refs``), takes one
more step (forward, loss, backward, optimizer step) on synthetic scans of the preset's shapes and reports the peak
resident set above the resident set just before that step: the step's own memory (activations kept for the backward
pass, gradients, temporaries), weights and optimizer state excluded. The slope over the batch sizes is the memory
per sample. On a GPU the same float32 tensors are kept, so the slope estimates the activation memory per sample
there (cuDNN workspaces and the allocator's caching come on top; not measured here).

``python -m examples.hypliloc.studies.train_memory [--preset paper] [--batches 1 2 4]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np
import torch


def _worker(preset: str, batch: int) -> dict:
    from hypliloc.bench import _reset_peak_rss, _status_kb, make_inputs
    from hypliloc.config import get_preset
    from hypliloc.train import TrainStep, build_loss_from_config, build_model_from_config, make_optimizer

    torch.set_num_threads(1)
    config = get_preset(preset)
    step = TrainStep(build_model_from_config(config), build_loss_from_config(config))
    optimizer = make_optimizer(step.parameters(), config)
    scans = [make_inputs(step.model.config, torch.device("cpu"), seed=i) for i in range(batch)]
    points, image, bev = (None if x[0] is None else torch.cat(x) for x in zip(*scans))
    t, q = torch.zeros(batch, 3), torch.zeros(batch, 3)

    def one_step():
        optimizer.zero_grad(set_to_none=True)
        loss, _ = step(points, image, bev, t, q)
        loss.backward()
        optimizer.step()

    one_step()
    before = _status_kb("VmRSS")
    if not _reset_peak_rss():
        raise RuntimeError("cannot reset the peak resident set (/proc/self/clear_refs)")
    one_step()
    return {"batch": batch, "step_mb": (_status_kb("VmHWM") - before) / 1024, "resident_mb": before / 1024}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", help="training preset (default: paper)")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4], help="batch sizes (default: 1 2 4)")
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(_worker(args.preset, args.worker)))
        return
    rows = []
    for b in args.batches:
        out = subprocess.run([sys.executable, "-m", __spec__.name, "--preset", args.preset, "--worker", str(b)],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"| batch | step memory (MB) | resident before the step (MB) |  ({args.preset}, CPU, float32)")
    print("|---:|---:|---:|")
    for r in rows:
        print(f"| {r['batch']} | {r['step_mb']:.0f} | {r['resident_mb']:.0f} |")
    slope, intercept = np.polyfit([r["batch"] for r in rows], [r["step_mb"] for r in rows], 1)
    print(f"\nper sample: {slope:.0f} MB (+ {intercept:.0f} MB per step)")


if __name__ == "__main__":
    main()

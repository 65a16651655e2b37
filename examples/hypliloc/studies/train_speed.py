"""Training throughput of a model preset on this machine: one optimiser step per batch, several ways of running it.

Each variant trains the same network (fresh copy, same seed) on the same real batches of a cache for ``--steps``
steps; variants take turns, ``--rounds`` times, so a machine whose load changes meanwhile slows them alike. Printed
per variant: the median step time and samples/s, and the ratio to the first variant. Variants:

* ``fp32``: float32, as ``hypliloc train`` runs where bfloat16 is not native (``amp="auto"``): the network as
  ``hypliloc train`` builds it (``model.use_fast_kernels()``: trimmed 3x3 kernels, ResNet trunks in channels-last
  layout, :mod:`hypliloc.model.speedups`) and the fused Adam of :func:`hypliloc.train.make_optimizer`;
* ``fp32-nchw``: fp32 with the trimmed kernels only (``speedups.trim_kernels``), the trunks in the default (NCHW)
  layout;
* ``fp32-adam-loop``: fp32 with ``torch.optim.Adam``'s per-parameter loop instead of its fused kernel;
* ``bf16``: ``torch.autocast("cpu", dtype=torch.bfloat16)`` around the forward pass (``--amp bf16``);
* ``bf16+cl``: bf16 with the images and the whole network in channels-last memory format;
* ``prefix``: fp32 with ``sampling="prefix"`` (the first K points as centroids instead of farthest point sampling;
  with the training augmentation's random point order that is random sampling);
* ``bf16+prefix``: both;
* ``bf16+n16``: bf16 with the 3D branch's neighbour counts 16 / 16 (the tiny model's before they became 8 / 4);
* ``fp32+c128``, ``bf16+c128``: fp32 or bf16 with the 3D branch's centroids 128 / 32 (the tiny model's before
  they became 64 / 16);
* ``bf16+compile``: bf16 with the network under ``torch.compile`` (inductor; the loss and the optimiser step stay
  eager). Its warm-up step is the compilation: printed as "first step", compiled into an empty inductor cache (a
  fresh temporary ``TORCHINDUCTOR_CACHE_DIR``, as on a new machine) unless ``--warm-cache``.

``--threads`` sets torch's intra-op threads for all of them. Each step's CPU time is measured beside its wall time
(with one thread it is the work itself, which other jobs on the machine change less); the header names the CPU
(model, ATen capability, whether bfloat16 is native) and the thread count.

``python -m examples.hypliloc.studies.train_speed --cache CACHE [--preset tiny] [--batch 16] [--threads 1] [--steps 6 --rounds 3]
[--variants ...] [--warm-cache]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import torch

from hypliloc.config import TrainConfig
from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.loss import PoseLoss
from hypliloc.model import build_model
from hypliloc.model.speedups import trim_kernels
from hypliloc.precision import bf16_native
from hypliloc.provenance import cpu_model
from hypliloc.train import make_optimizer


VARIANTS = {
    "fp32": dict(amp=False, channels_last=False, model={}),
    "fp32-nchw": dict(amp=False, channels_last=False, model={}, nchw=True),
    "fp32-adam-loop": dict(amp=False, channels_last=False, model={}, adam_loop=True),
    "bf16": dict(amp=True, channels_last=False, model={}),
    "bf16+cl": dict(amp=True, channels_last=True, model={}),
    "prefix": dict(amp=False, channels_last=False, model={"sampling": "prefix"}),
    "bf16+prefix": dict(amp=True, channels_last=False, model={"sampling": "prefix"}),
    "bf16+n16": dict(amp=True, channels_last=False, model={"sa_neighbours": (16, 16)}),
    "fp32+c128": dict(amp=False, channels_last=False, model={"sa_centroids": (128, 32)}),
    "bf16+c128": dict(amp=True, channels_last=False, model={"sa_centroids": (128, 32)}),
    "bf16+compile": dict(amp=True, channels_last=False, model={}, compile=True),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", required=True, help="a preprocessing cache for the preset")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=6, help="timed steps per variant and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--warm-cache", action="store_true", help="compile with the user's inductor cache")
    args = parser.parse_args()
    if not args.warm_cache and any(VARIANTS[n].get("compile") for n in args.variants):
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="train-speed-inductor-")
    torch.set_num_threads(args.threads)

    ds = LidarPoseDataset(args.cache, "train", augment=True)
    g = torch.Generator().manual_seed(0)
    loader = torch.utils.data.DataLoader(ds, batch_size=args.batch, shuffle=True, generator=g, drop_last=True)
    batches = []
    for batch in loader:
        batches.append(batch)
        if len(batches) == args.steps:
            break

    runners = {}
    for name in args.variants:
        v = VARIANTS[name]
        torch.manual_seed(0)
        model = build_model(args.preset, **v["model"])
        if v.get("nchw"):
            trim_kernels(model)
        else:
            model.use_fast_kernels()
        if v["channels_last"]:
            model = model.to(memory_format=torch.channels_last)
        if v.get("compile"):
            model = torch.compile(model)
        loss_fn = PoseLoss(0.0, 0.0)
        params = [*model.parameters(), *loss_fn.parameters()]
        if v.get("adam_loop"):
            opt = torch.optim.Adam(params, lr=1e-3, foreach=False)
        else:
            opt = make_optimizer(params, TrainConfig(lr=1e-3, weight_decay=0.0))
        runners[name] = (model, loss_fn, opt, v)

    def step(name: str, batch: dict) -> None:
        model, loss_fn, opt, v = runners[name]
        image = batch["image"]
        if v["channels_last"]:
            image = image.contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=v["amp"]):
            out = model(batch["points"], image)
        loss, _ = loss_fn(out, batch["t"], batch["q"])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    first_step = {}
    for name in runners:  # warm-up: first-call allocations, oneDNN kernel selection, the compilation
        t0 = time.perf_counter()
        step(name, batches[0])
        first_step[name] = time.perf_counter() - t0
    times: dict[str, list[float]] = {name: [] for name in runners}
    cpu: dict[str, list[float]] = {name: [] for name in runners}
    for _ in range(args.rounds):
        for name in runners:
            for batch in batches:
                t0, c0 = time.perf_counter(), time.process_time()
                step(name, batch)
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)

    first = statistics.median(times[args.variants[0]])
    first_cpu = statistics.median(cpu[args.variants[0]])
    native, why = bf16_native("cpu")
    print(f"{args.preset}, batch {args.batch}, {args.threads} thread(s), {args.rounds} x {args.steps} steps per variant, "
          f"torch {torch.__version__}, on {cpu_model()} (ATen {torch.backends.cpu.get_cpu_capability()}; bfloat16 "
          f"native: {'yes' if native else 'no'}: {why})\n")
    print(f"| variant | median step (s) | samples/s | speed vs {args.variants[0]} | median step CPU (s) | CPU time vs "
          f"{args.variants[0]} | first step (s) |")
    print("|---|---|---|---|---|---|---|")
    for name, ts in times.items():
        med, med_cpu = statistics.median(ts), statistics.median(cpu[name])
        print(f"| {name} | {med:.3f} | {args.batch / med:.1f} | {first / med:.2f}x | {med_cpu:.3f} | "
              f"{first_cpu / med_cpu:.2f}x | {first_step[name]:.1f} |")


if __name__ == "__main__":
    main()

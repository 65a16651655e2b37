"""Can the 3D branch fit its training scans? The point branch alone on a fixed set of scans, per centroid choice.

The ``tiny`` model's 3D branch (PointNet++ with SAGA layers, ``hypliloc.model.backbone3d``) and its own pose head,
without the projection branch or the fusion (``modalities=("3d",)``), trained with Adam on the first ``--scans``
training scans of a cache (drawn once, seeded) and scored on the same scans: a memorisation test. A network that
cannot bring its training error on a few dozen scans well below the constant pose's is not being given a
consistent input, whatever it would do on new scans. The variants differ only in how the SA layers choose their
centroids and whether the point order is shuffled per step, as the training loader's augmentation does
(``LidarPoseDataset(augment=True)``: a fresh permutation per item):

- ``prefix-shuffled``: centroids are the first K points (``sampling="prefix"``) of a freshly permuted cloud: on a
  cache sampled uniformly at random that is a new random set of centroids at every step;
- ``prefix-fixed``: the first K points of the cloud as cached, the same centroids at every step;
- ``fps-shuffled``: farthest point sampling from the first point of a freshly permuted cloud (``sampling="fps"``):
  a spread-out set, its start drawn at random each step.

Every variant starts from the same initial weights (``--seed``), sees the same batches (indices drawn from one
generator per variant with the same seed) and the same permutations where it shuffles. The score is the mean
absolute error of the normalised translation over the scans and the three coordinates, as the loss's ``t`` term,
with the network in training mode and in eval mode (batch-norm running statistics), beside the constant pose's
(the scans' mean translation). Printed as a table and, with ``--out FILE``, written as JSON (settings, CPU,
versions, per-variant curve).

Usage::

    python -m examples.hypliloc.studies.point_branch_fit --cache data/sim/hypliloc_cache/CACHE [--scans 64] [--steps 400]
        [--batch 32] [--lr 1e-3] [--seed 0] [--threads 2] [--variants prefix-shuffled prefix-fixed fps-shuffled]
        [--out docs/runs/point-branch/fit-64.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

#: variant -> (ModelConfig ``sampling``, shuffle the point order every step)
VARIANTS = {
    "prefix-shuffled": ("prefix", True),
    "prefix-fixed": ("prefix", False),
    "fps-shuffled": ("fps", True),
}


def load_scans(cache: Path, count: int, seed: int) -> dict[str, torch.Tensor]:
    """``count`` training scans of ``cache`` drawn without replacement (seeded): ``points (S, N, 3)``, ``t (S, 3)``,
    ``q (S, 3)`` (normalised translation, log-quaternion)."""
    from hypliloc.data.dataset import LidarPoseDataset

    dataset = LidarPoseDataset(cache, "train", modalities=("points",))
    if not 1 <= count <= len(dataset):
        raise ValueError(f"--scans {count}: the cache's training split has {len(dataset)} scans")
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))[:count].tolist()
    items = [dataset[i] for i in order]
    return {k: torch.stack([item[k] for item in items]) for k in ("points", "t", "q")}


def translation_error(model: torch.nn.Module, scans: dict, train_mode: bool) -> float:
    """Mean absolute error of the normalised translation over ``scans`` (one batch, no gradient)."""
    model.train(train_mode)
    with torch.no_grad():
        t = model(scans["points"], None)["t"]
    model.train()
    return (t - scans["t"]).abs().mean().item()


def fit(variant: str, scans: dict, *, steps: int, batch: int, lr: float, seed: int, checkpoints: int = 4) -> dict:
    """Train the ``tiny`` 3D branch with ``variant``'s centroids on ``scans``; its curve and final errors."""
    from hypliloc.loss import PoseLoss
    from hypliloc.model import build_model

    sampling, shuffle = VARIANTS[variant]
    num_points = scans["points"].shape[1]
    torch.manual_seed(seed)
    model = build_model("tiny", modalities=("3d",), sampling=sampling, num_points=num_points)
    loss_fn = PoseLoss(0.0, 2.0)
    optimiser = torch.optim.Adam([*model.parameters(), *loss_fn.parameters()], lr=lr)
    draws = torch.Generator().manual_seed(seed)
    count = scans["points"].shape[0]
    curve, start = [], time.perf_counter()
    for step in range(1, steps + 1):
        index = torch.randint(0, count, (batch,), generator=draws)
        points = scans["points"][index]
        if shuffle:
            points = points[:, torch.randperm(num_points, generator=draws)]
        loss, _ = loss_fn(model(points, None), scans["t"][index], scans["q"][index])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if step % max(1, steps // checkpoints) == 0 or step == steps:
            curve.append({"step": step, "t_l1_train_mode": translation_error(model, scans, True),
                          "t_l1_eval_mode": translation_error(model, scans, False)})
    return {"sampling": sampling, "shuffled": shuffle, "curve": curve, "seconds": time.perf_counter() - start,
            "t_l1_train_mode": curve[-1]["t_l1_train_mode"], "t_l1_eval_mode": curve[-1]["t_l1_eval_mode"]}


def report(result: dict) -> str:
    """The printed table of a result."""
    lines = [f"{result['scans']} training scans of {result['cache']}, {result['steps']} steps of batch "
             f"{result['batch']}, lr {result['lr']}, seed {result['seed']}; constant pose: t L1 "
             f"{result['constant_t_l1']:.3f}",
             "| variant | t L1, training mode | t L1, eval mode | s |", "|---|---:|---:|---:|"]
    for name, run in result["variants"].items():
        lines.append(f"| {name} | {run['t_l1_train_mode']:.3f} | {run['t_l1_eval_mode']:.3f} | {run['seconds']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", required=True, type=Path, help="a preprocessing cache for the tiny model")
    parser.add_argument("--scans", type=int, default=64, help="training scans to fit (default 64)")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", type=Path, help="write the result as JSON to this file")
    args = parser.parse_args(argv)
    for name in ("steps", "batch", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be a positive integer, got {getattr(args, name)}")
    if not args.lr > 0:
        parser.error(f"--lr must be positive, got {args.lr}")
    if not (args.cache / "manifest.json").is_file():
        parser.error(f"--cache {args.cache}: not a preprocessing cache (no manifest.json)")
    torch.set_num_threads(args.threads)
    try:
        scans = load_scans(args.cache, args.scans, args.seed)
    except ValueError as e:
        parser.error(str(e))
    from hypliloc.provenance import git_state, machine, versions

    result = {
        "command": ["-m", "examples.hypliloc.studies.point_branch_fit", *(argv if argv is not None else sys.argv[1:])],
        "cache": args.cache.name, "scans": args.scans, "steps": args.steps, "batch": args.batch, "lr": args.lr,
        "seed": args.seed, "git": git_state(), "machine": machine(), "versions": versions(),
        "constant_t_l1": (scans["t"] - scans["t"].mean(0)).abs().mean().item(),
        "variants": {v: fit(v, scans, steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed)
                     for v in args.variants},
    }
    print(report(result))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

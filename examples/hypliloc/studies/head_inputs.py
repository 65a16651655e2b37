"""What each pose head of a HypLiLoc network receives: the scale of its pooled input and how far a step can move it.

Every head (``hypliloc.model.heads.PoseHead``) mean-pools its nodes into ``p`` (``(B, C)``) and regresses ``t`` and
``log q`` with MLPs whose first layer is ``W p + b``. Adam moves every weight of ``W`` by about ``lr`` a step
whatever the gradient's scale, so the most one step can move a first-layer unit is ``lr * |p|_1``: a head whose
input is small learns slowly at any learning rate chosen for the others. Runs scans of a cache through a network (a
trained ``best.pt``, or a fresh network of a preset) and prints, per head, over the scans:

* ``mean |p_i|``: the mean absolute input channel;
* ``spread``: the standard deviation of each input channel over the scans, averaged over channels (what the head
  can tell scans apart by);
* ``|p|_2`` and ``|p|_1`` (the latter: first-layer movement per unit ``lr``), means over the scans;
* ``out spread t / q``: the standard deviation over the scans of the head's ``t`` and ``log q`` outputs, averaged
  over the three coordinates (at a fresh network: how different its answers are to begin with).

In the paper's fusion layout (``fusion_layout="paper"``) the last merge l2-normalises every node, so the fused
head's ``p`` is a mean of unit vectors: ``|p|_2 <= 1`` and each channel of the order of ``1 / sqrt(C)``.

``python -m examples.hypliloc.studies.head_inputs --cache CACHE [--checkpoint best.pt | --preset paper --model KEY=VALUE ...]
[--split train] [--scans 64] [--batch-size 16] [--out FILE]`` (scans drawn with seed 0): a fresh network runs in
training mode (the batch-norm statistics of its batches, as its first steps see them), a trained one in evaluation
mode. ``--out FILE`` also writes the statistics as a committed record (:func:`write_record`: the command, the
network's resolved ModelConfig, the cache's name and key, the code commit, machine and versions), so the docs can
quote it; the paths it is given must then be relative (a record holds no directory of the machine it ran on).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from hypliloc.config import parse_key_values
from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.inputs import model_inputs, model_modalities


def load_model(checkpoint: str | None, preset: str, overrides: list[str]) -> torch.nn.Module:
    """A trained network from ``checkpoint``, or a fresh one of ``preset`` with ``overrides`` (seed 0)."""
    if checkpoint:
        from hypliloc.checkpoint import load_checkpoint
        from hypliloc.evaluate import model_from_checkpoint

        return model_from_checkpoint(load_checkpoint(checkpoint))
    from hypliloc.model import build_model

    torch.manual_seed(0)
    return build_model(preset, **parse_key_values(overrides, "--model"))


@torch.no_grad()
def head_statistics(model: torch.nn.Module, batches) -> dict[str, dict[str, float]]:
    """``{head: {"mean_abs", "spread", "l2", "l1", "out_t", "out_q"}}`` over the scans of ``batches`` (dataset
    batches), as the module docstring defines them; ``model`` in the mode it is in (nothing is trained)."""
    pooled: dict[str, list[torch.Tensor]] = {name: [] for name in model.heads}
    outputs: dict[str, dict[str, list[torch.Tensor]]] = {name: {"t": [], "q": []} for name in model.heads}
    # the input of the first layer of each head's translation MLP is the pooled p itself (the rotation MLP reads
    # the same p), so the pooling is the head's own, not repeated here
    hooks = [
        head.translation[0].register_forward_pre_hook(
            lambda m, args, name=name: pooled[name].append(args[0].detach().double()))
        for name, head in model.heads.items()
    ]
    try:
        for batch in batches:
            out = model(*model_inputs(batch))
            for name, head_out in out["heads"].items():
                for key in ("t", "q"):
                    outputs[name][key].append(head_out[key].double())
    finally:
        for h in hooks:
            h.remove()
    stats = {}
    for name, parts in pooled.items():
        p = torch.cat(parts)
        t, q = torch.cat(outputs[name]["t"]), torch.cat(outputs[name]["q"])
        stats[name] = {
            "mean_abs": p.abs().mean().item(),
            "spread": p.std(dim=0).mean().item(),
            "l2": torch.linalg.vector_norm(p, dim=1).mean().item(),
            "l1": p.abs().sum(dim=1).mean().item(),
            "out_t": t.std(dim=0).mean().item(),
            "out_q": q.std(dim=0).mean().item(),
        }
    return stats


def table(stats: dict[str, dict[str, float]]) -> str:
    """The statistics as a markdown table, one row per head."""
    lines = ["| head | mean abs p_i | spread over scans | abs p (l2) | abs p (l1) | out spread t / q |",
             "|---|---:|---:|---:|---:|---|"]
    for name, s in stats.items():
        lines.append(f"| {name} | {s['mean_abs']:.4f} | {s['spread']:.4f} | {s['l2']:.3f} | {s['l1']:.2f} | "
                     f"{s['out_t']:.4f} / {s['out_q']:.4f} |")
    return "\n".join(lines)


def network_arguments(description: str, *, preset: str, split: str) -> argparse.ArgumentParser:
    """A parser of which network runs on which scans: ``--cache``, ``--split``, ``--checkpoint`` (a trained
    network) or ``--preset`` / ``--model`` (a fresh one, :func:`load_model`), ``--scans``, and ``--out`` (a
    record, :func:`write_record`); defaults ``preset`` and ``split``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--cache", required=True, help="a preprocessing cache matching the network's inputs")
    parser.add_argument("--split", default=split, choices=("train", "val", "test"))
    parser.add_argument("--checkpoint", help="a trained best.pt / last.pt (default: a fresh network)")
    parser.add_argument("--preset", default=preset, help=f"model preset of a fresh network (default {preset})")
    parser.add_argument("--model", nargs="*", default=[], metavar="KEY=VALUE", help="ModelConfig overrides")
    parser.add_argument("--scans", type=int, default=64, help="scans to run (default 64)")
    parser.add_argument("--out", type=Path, metavar="FILE",
                        help="also write the result as a committed JSON record to FILE (relative paths only)")
    return parser


def check_record_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """With ``--out``, refuse (``parser.error``) an absolute ``--cache`` or ``--checkpoint``: the record quotes
    its command, and a committed record holds relative paths only."""
    if args.out is None:
        return
    for flag, value in (("--cache", args.cache), ("--checkpoint", args.checkpoint)):
        if value is not None and Path(value).is_absolute():
            parser.error(f"--out writes a committed record, which holds relative paths only: give {flag} relative "
                         f"to the working directory, got {value}")


def write_record(path: Path, module: str, argv: list[str], args: argparse.Namespace, model: torch.nn.Module,
                 settings: dict, results: dict) -> None:
    """Write ``path``: ``{"command": ["-m", module, *argv], "cache": name, "cache_key", "split", **settings,
    "network": {"checkpoint", "preset", "model_overrides", "config"}, "git", "machine", "versions", **results}``,
    where ``config`` is the network's resolved ModelConfig, ``settings`` the scans run and the script's own options,
    ``results`` what it measured."""
    from hypliloc.data.preprocess import cache_key
    from hypliloc.provenance import git_state, machine, versions

    record = {
        "command": ["-m", module, *argv], "cache": Path(args.cache).name, "cache_key": cache_key(args.cache),
        "split": args.split, **settings,
        "network": {"checkpoint": args.checkpoint, "preset": None if args.checkpoint else args.preset,
                    "model_overrides": {} if args.checkpoint else parse_key_values(args.model, "--model"),
                    "config": json.loads(json.dumps(dataclasses.asdict(model.config)))},
        "git": git_state(), "machine": machine(), "versions": versions(), **results,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = network_arguments(__doc__.splitlines()[0], preset="paper", split="train")
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args(argv)
    if args.scans < 2 or args.batch_size < 1:
        parser.error(f"--scans must be >= 2 and --batch-size >= 1; got {args.scans} and {args.batch_size}")
    check_record_paths(parser, args)

    try:
        # a fresh network in training mode (batch-norm statistics of its batches, as its first steps see them); a
        # trained one in evaluation mode (its running statistics)
        model = load_model(args.checkpoint, args.preset, args.model).train(args.checkpoint is None)
        dataset = LidarPoseDataset(args.cache, args.split, modalities=model_modalities(model))
    except (ValueError, FileNotFoundError) as e:
        parser.error(str(e))
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0))[: args.scans].tolist()
    subset = torch.utils.data.Subset(dataset, order)
    loader = torch.utils.data.DataLoader(subset, batch_size=args.batch_size)
    what = args.checkpoint or f"fresh {args.preset} {' '.join(args.model)}".strip()
    print(f"{what}: {len(order)} {args.split} scans of {args.cache}")
    stats = head_statistics(model, loader)
    print(table(stats))
    if args.out is not None:
        settings = {"scans": len(order), "scan_order": "randperm, seed 0", "batch_size": args.batch_size}
        write_record(args.out, __spec__.name, list(sys.argv[1:] if argv is None else argv), args,
                     model, settings, {"heads": stats})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

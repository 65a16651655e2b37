"""What the hyperbolic branch of each fusion block receives, and what exp_0 does to it.

Runs scans of a cache through a HypLiLoc network (a trained ``best.pt``, or a fresh network of a preset) and records,
at the map into the ball of every fusion block's space-specific interaction (``DualSpaceAttention.to_ball``):

* ``|x|``: the Euclidean norms of the nodes going in (median and 5-95 % range over nodes and scans);
* ``|exp_0(x)|``: their norms in the ball, ``tanh(sqrt(c)|x|) / sqrt(c)``, and their hyperbolic distance from the
  origin, ``(2 / sqrt(c)) artanh(sqrt(c) |exp_0(x)|) = 2 |x|`` (the conformal factor at 0 is 2), at each block's
  own c (learnt, with ``learnable_curvature``);
* the spread of the scale ``s = |exp_0(x)| / |x|`` over the nodes (``s_max / s_min - 1``): 0 means exp_0 multiplied
  every node by the same number, i.e. the "hyperbolic" branch saw a rescaled copy of the Euclidean branch's input.

``python -m examples.hypliloc.studies.hyperbolic_inputs --cache CACHE [--checkpoint best.pt | --preset tiny --model KEY=VALUE ...]
[--split val] [--scans 64] [--out FILE]`` (scans evenly spaced over the split, the network in evaluation mode);
``--out FILE`` also writes the statistics as a committed record (``head_inputs.write_record``: the command, the
network's resolved ModelConfig, the cache's name and key, the code commit, machine and versions; relative paths
only).
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.inputs import model_inputs, model_modalities

from .head_inputs import check_record_paths, load_model, network_arguments, write_record

#: the scans of a forward pass
BATCH = 16


@torch.inference_mode()
def ball_statistics(model: torch.nn.Module, dataset: LidarPoseDataset, picks: list[int]) -> dict[str, dict]:
    """``{block: {"c", "norm_median", "norm_p5", "norm_p95", "ball_median", "sqrt_c_ball_max", "radius_median",
    "scale_spread"}}`` (block numbered from 1, as a string) over the nodes of the scans ``picks`` of ``dataset``, at
    every fusion block with a map into the ball, as the module docstring defines them; ``model`` in the mode it is
    in.

    Raises:
        ValueError: the network has no hyperbolic branch (no fusion block maps into the ball).
    """
    norms: dict[int, dict] = {}
    hooks = []
    for k, block in enumerate(model.blocks):
        if block.space.to_ball is None:
            continue
        norms[k] = {"x": [], "y": [], "c": float(torch.as_tensor(block.space.c).detach())}  # learnt or fixed

        def hook(module, inputs, output, k=k):
            norms[k]["x"].append(torch.linalg.vector_norm(inputs[0].double(), dim=-1).flatten().numpy())
            norms[k]["y"].append(torch.linalg.vector_norm(output.double(), dim=-1).flatten().numpy())

        hooks.append(block.space.to_ball.register_forward_hook(hook))
    if not norms:
        raise ValueError("this network has no hyperbolic branch (no fusion block with a map into the ball)")
    try:
        for batch in torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, picks), batch_size=BATCH):
            model(*model_inputs(batch))
    finally:
        for h in hooks:
            h.remove()
    stats = {}
    for k, rec in norms.items():
        x, y, c = np.concatenate(rec["x"]), np.concatenate(rec["y"]), rec["c"]
        s = y / np.maximum(x, 1e-300)
        radius = 2 / np.sqrt(c) * np.arctanh(np.minimum(np.sqrt(c) * y, 1 - 1e-16))
        lo, hi = np.percentile(x, [5, 95])
        stats[str(k + 1)] = {"c": c, "norm_median": float(np.median(x)), "norm_p5": float(lo), "norm_p95": float(hi),
                             "ball_median": float(np.median(y)), "sqrt_c_ball_max": float(np.sqrt(c) * y.max()),
                             "radius_median": float(np.median(radius)), "scale_spread": float(s.max() / s.min() - 1)}
    return stats


def table(stats: dict[str, dict]) -> str:
    """The statistics as a markdown table, one row per block."""
    lines = ["| block | c | node norm |x| median (5-95 %) | ball norm |exp_0 x| median | sqrt(c)|exp_0 x| max | "
             "hyperbolic radius median | scale spread s_max/s_min - 1 |", "|---|---|---|---|---|---|---|"]
    for k, b in stats.items():
        lines.append(f"| {k} | {b['c']:.3g} | {b['norm_median']:.4g} ({b['norm_p5']:.4g}-{b['norm_p95']:.4g}) | "
                     f"{b['ball_median']:.4g} | {b['sqrt_c_ball_max']:.4g} | {b['radius_median']:.3g} | "
                     f"{b['scale_spread']:.3g} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = network_arguments(__doc__.splitlines()[0], preset="tiny", split="val")
    args = parser.parse_args(argv)
    if args.scans < 1:
        parser.error(f"--scans must be >= 1, got {args.scans}")
    check_record_paths(parser, args)
    try:
        model = load_model(args.checkpoint, args.preset, args.model).eval()
        dataset = LidarPoseDataset(args.cache, args.split, modalities=model_modalities(model))
        picks = np.linspace(0, len(dataset) - 1, min(args.scans, len(dataset))).astype(int).tolist()
        stats = ball_statistics(model, dataset, picks)
    except (ValueError, FileNotFoundError) as e:
        parser.error(str(e))
    cfg = model.config
    print(f"{args.checkpoint or f'fresh {args.preset} network'}: fusion_layout={cfg.fusion_layout!r}, "
          f"hyperbolic={cfg.hyperbolic!r}, ball_input={cfg.ball_input!r}, {len(picks)} {args.split} scans\n")
    print(table(stats))
    if args.out is not None:
        settings = {"scans": len(picks), "scan_order": "evenly spaced over the split"}
        write_record(args.out, __spec__.name, list(sys.argv[1:] if argv is None else argv), args,
                     model, settings, {"blocks": stats})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

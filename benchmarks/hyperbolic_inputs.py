"""What the hyperbolic branch of each fusion block receives, and what exp_0 does to it.

Runs scans of a cache through a HypLiLoc network (a trained ``best.pt``, or a fresh network of a preset) and records,
at the map into the ball of every fusion block's space-specific interaction (``DualSpaceAttention.to_ball``):

* ``|x|``: the Euclidean norms of the nodes going in (median and 5-95 % range over nodes and scans);
* ``|exp_0(x)|``: their norms in the ball, ``tanh(sqrt(c)|x|) / sqrt(c)``, and their hyperbolic distance from the
  origin, ``(2 / sqrt(c)) artanh(sqrt(c) |exp_0(x)|) = 2 |x|`` (the conformal factor at 0 is 2), at each block's
  own c (learnt, with ``learnable_curvature``);
* the spread of the scale ``s = |exp_0(x)| / |x|`` over the nodes (``s_max / s_min - 1``): 0 means exp_0 multiplied
  every node by the same number, i.e. the "hyperbolic" branch saw a rescaled copy of the Euclidean branch's input.

``python benchmarks/hyperbolic_inputs.py --cache CACHE [--checkpoint best.pt | --preset tiny --model KEY=VALUE ...]``
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling script below, however this one is loaded

from head_inputs import load_model, network_arguments  # noqa: E402  (a trained network or a fresh one)

from hypliloc.data.dataset import LidarPoseDataset  # noqa: E402


def main() -> None:
    args = network_arguments(__doc__.splitlines()[0], preset="tiny", split="val").parse_args()

    model = load_model(args.checkpoint, args.preset, args.model).eval()
    cfg = model.config
    records: dict[int, dict[str, list[np.ndarray]]] = {}
    hooks = []
    for k, block in enumerate(model.blocks):
        if block.space.to_ball is None:
            continue
        records[k] = {"x": [], "y": [], "c": float(torch.as_tensor(block.space.c).detach())}  # learnt or fixed

        def hook(module, inputs, output, k=k):
            records[k]["x"].append(torch.linalg.vector_norm(inputs[0].double(), dim=-1).flatten().numpy())
            records[k]["y"].append(torch.linalg.vector_norm(output.double(), dim=-1).flatten().numpy())

        hooks.append(block.space.to_ball.register_forward_hook(hook))
    if not records:
        raise SystemExit("this network has no hyperbolic branch (no fusion block with a map into the ball)")
    mods = tuple("points" if m == "3d" else m for m in cfg.modalities)
    ds = LidarPoseDataset(args.cache, args.split, modalities=mods)
    picks = np.linspace(0, len(ds) - 1, min(args.scans, len(ds))).astype(int)
    with torch.inference_mode():
        for start in range(0, len(picks), 16):
            items = [ds[int(i)] for i in picks[start : start + 16]]
            points = torch.stack([it["points"] for it in items]) if cfg.use_3d else None
            image = torch.stack([it["image"] for it in items]) if (cfg.use_sph or cfg.use_bev) else None
            model(points, image)
    for h in hooks:
        h.remove()

    print(f"{args.checkpoint or f'fresh {args.preset} network'}: fusion_layout={cfg.fusion_layout!r}, "
          f"hyperbolic={cfg.hyperbolic!r}, ball_input={cfg.ball_input!r}, {len(picks)} {args.split} scans\n")
    print("| block | c | node norm |x| median (5-95 %) | ball norm |exp_0 x| median | sqrt(c)|exp_0 x| max | "
          "hyperbolic radius median | scale spread s_max/s_min - 1 |")
    print("|---|---|---|---|---|---|---|")
    for k, rec in records.items():
        x, y, c = np.concatenate(rec["x"]), np.concatenate(rec["y"]), rec["c"]
        s = y / np.maximum(x, 1e-300)
        radius = 2 / np.sqrt(c) * np.arctanh(np.minimum(np.sqrt(c) * y, 1 - 1e-16))
        lo, hi = np.percentile(x, [5, 95])
        print(f"| {k + 1} | {c:.3g} | {np.median(x):.4g} ({lo:.4g}-{hi:.4g}) | {np.median(y):.4g} | {np.sqrt(c) * y.max():.4g} | "
              f"{np.median(radius):.3g} | {s.max() / s.min() - 1:.3g} |")


if __name__ == "__main__":
    main()

"""Why Euclidean beat the ball on the balanced binary tree (depth 10, 2-d), one change at a time; and how much room
Sarkar's construction needs. Writes scrutiny.md beside this file.

    .venv/bin/python examples/tree_embedding/scrutiny.py            # 18 trainings of 3000 steps + the constructions
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from hypgeo import poincare  # noqa: E402
from tree_embedding.combinatorial import sarkar_embedding  # noqa: E402
from tree_embedding.embed import GEOMETRIES, PRESETS, embed_tree, embedded_distances  # noqa: E402
from tree_embedding.metrics import distortion, mean_average_precision  # noqa: E402
from tree_embedding.trees import balanced_tree  # noqa: E402

#: From the former default (symmetric-closure loss, 10 negatives, no burn-in) to the present one, a change at a time.
STEPS = (
    ("former default: loss 'ranking', 10 negatives, no burn-in", dict(loss="ranking", negatives=10, burnin=0)),
    ("+ burn-in (600 of 3000 steps)", dict(loss="ranking", negatives=10, burnin=600)),
    ("+ burn-in, 50 negatives", dict(loss="ranking", negatives=50, burnin=600)),
    ("loss 'hypernym', 50 negatives, no burn-in", dict(loss="hypernym", negatives=50, burnin=0)),
    ("loss 'hypernym', 10 negatives, burn-in", dict(loss="hypernym", negatives=10, burnin=600)),
    ("present default: loss 'hypernym', 50 negatives, burn-in", dict(loss="hypernym", negatives=50, burnin=600)),
)
TAUS = (1.0, 1.6, 2.5, 3.0)


def _scores(tree, dist):
    mean_d, worst_d = distortion(dist, tree.distances())
    return (mean_average_precision(dist, tree.hypernyms()), mean_average_precision(dist, tree.closure()),
            mean_average_precision(dist, tree.adjacency()), mean_d, worst_d)


def _line(label, geometry, scores, radius):
    h, c, e, md, wd = scores
    return f"| {label} | {geometry} | {h:.3f} | {c:.3f} | {e:.3f} | {md:.3f} | {wd:.3g} | {radius:.2f} |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "scrutiny.md")
    parser.add_argument("--steps", type=int, default=None, help="override the 3000 steps (smoke tests)")
    args = parser.parse_args(argv)
    tree = balanced_tree(2, 10)
    tree_dist = tree.distances()
    base = PRESETS["full"]
    if args.steps is not None:
        if args.steps < 1:
            parser.error(f"--steps must be >= 1, got {args.steps}")
        base = replace(base, steps=args.steps)
    header = ["| setting | geometry | MAP (hypernyms) | MAP (closure) | MAP (edges) | mean distortion | "
              "worst distortion | max radius |", "|---|---|---|---|---|---|---|---|"]
    lines = ["# Scrutiny of the balanced binary tree (depth 10, 2047 nodes) in 2 dimensions", "",
             f"`python examples/tree_embedding/scrutiny.py{' --steps ' + str(args.steps) if args.steps else ''}`; "
             f"{base.steps} RiemannianAdam steps from lr {base.lr}, {base.edge_batch} pairs per step, seed "
             f"{base.seed}, float32; columns as in results.md.", "", "## Training, one change at a time", "",
             *header]
    for label, knobs in STEPS:
        burnin = knobs["burnin"] * base.steps // PRESETS["full"].steps
        cfg = replace(base, dim=2, **{**knobs, "burnin": burnin})
        for geometry in GEOMETRIES:
            emb = embed_tree(tree, tree_dist, geometry, cfg)
            radius = float("nan") if geometry == "euclidean" else float(poincare.dist0(emb.points.double()).max())
            lines.append(_line(label, geometry, _scores(tree, embedded_distances(emb)), radius))
            print(lines[-1], flush=True)
    lines += ["", "## Sarkar's construction: edge length tau, stored in float64 and in float32", "", *header]
    for tau in TAUS:
        x = sarkar_embedding(tree, tau)
        for dtype in (torch.float64, torch.float32):
            stored = poincare.project(x.to(dtype)).double()
            scores = _scores(tree, poincare.cdist(stored, stored))
            lines.append(_line(f"tau = {tau}", f"sarkar {str(dtype).split('.')[-1]}", scores,
                               float(poincare.dist0(stored).max())))
            print(lines[-1], flush=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

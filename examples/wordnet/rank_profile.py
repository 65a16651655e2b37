"""Where a run's mean rank comes from: the distribution of its pair ranks and how its points fill the ball.

    python examples/wordnet/rank_profile.py --data nouns --sample 1500     # every checkpoint in runs/wordnet/nouns

For every checkpoint of ``--data`` in ``--workdir`` (``run.py`` writes them), the ranks of the closure pairs of
``--sample`` hyponyms drawn with ``--seed`` (the same hyponyms for every checkpoint; ``--sample 0``: all of them),
exact as in ``wordnet_embed.metrics.reconstruction``: their mean, median, 90th and 99th percentiles, the share of
pairs ranked first, the share of the rank sum carried by the worst tenth of the pairs, and for the balls the share
of points within 0.5 of the run's largest hyperbolic radius (points piled up against a boundary), and that largest
radius (hyperbolic for the balls, the Euclidean norm otherwise); and the costliest hypernym: the node whose pairs
(as the hypernym) carry the largest share of the rank sum, with that share, its radius and its pair count (one
misplaced hub can decide a mean rank). Prints a markdown table; with ``--radii``, a second one with the radii of
the nodes named. Staged training (``run.py nouns ... --stop-after 1``) and a call after each stage follows a node
out epoch by epoch.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from hypgeo import poincare  # noqa: E402
from wordnet_embed.closure import load_closure  # noqa: E402
from wordnet_embed.database import DEFAULT_DIR, WordNetMissing  # noqa: E402
from wordnet_embed.metrics import pair_ranks  # noqa: E402
from wordnet_embed.train import TrainConfig  # noqa: E402


def profile(points: torch.Tensor, config: TrainConfig, hierarchy, pick: torch.Tensor | None) -> dict:
    """The row of one checkpoint (see the module docstring)."""
    geometry = "euclidean" if config.impl == "euclidean" else "poincare"
    ranks, hypernyms = pair_ranks(points, hierarchy, geometry, hyponyms=pick, with_hypernyms=True)
    ranks = ranks.double()
    worst = ranks.sort(descending=True).values[: max(1, ranks.numel() // 10)]
    row = {"pairs": ranks.numel(), "mean": float(ranks.mean()), "median": float(ranks.median()),
           "p90": float(torch.quantile(ranks, 0.9)), "p99": float(torch.quantile(ranks, 0.99)),
           "first": float((ranks == 1).double().mean()), "worst_tenth": float(worst.sum() / ranks.sum()),
           "near_max": None}
    if geometry == "poincare":
        radius = poincare.dist0(points.double())
        row["near_max"] = float((radius > radius.max() - 0.5).double().mean())
    else:
        radius = torch.linalg.vector_norm(points.double(), dim=-1)
    row["max_radius"] = float(radius.max())
    per_hypernym = torch.bincount(hypernyms, weights=ranks, minlength=hierarchy.n)
    top = int(per_hypernym.argmax())
    row["costliest"] = {"name": hierarchy.names[top], "share": float(per_hypernym[top] / ranks.sum()),
                        "radius": float(radius[top]), "pairs": int((hypernyms == top).sum())}
    return row


def radius_of(state: dict, node: int) -> float:
    """A checkpoint's radius of one node: hyperbolic for the balls, the Euclidean norm otherwise."""
    x = state["points"][node].double()
    if TrainConfig(**state["config"]).impl == "euclidean":
        return float(torch.linalg.vector_norm(x))
    return float(poincare.dist0(x))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", choices=["mammals", "nouns"], default="nouns")
    parser.add_argument("--workdir", type=Path, default=Path("runs/wordnet"))
    parser.add_argument("--wordnet-dir", type=Path, default=DEFAULT_DIR)
    parser.add_argument("--sample", type=int, default=1500, help="hyponyms to rank (0: all; default 1500)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--radii", nargs="+", default=[], metavar="SYNSET",
                        help="also print these nodes' radii in every checkpoint (e.g. social_group.n.01)")
    args = parser.parse_args(argv)
    if args.sample < 0:
        parser.error(f"--sample must be >= 0, got {args.sample}")
    checkpoints = sorted((args.workdir / args.data).glob("*.pt"))
    if not checkpoints:
        parser.error(f"no checkpoints in {args.workdir / args.data}: run examples/wordnet/run.py first")
    torch.set_num_threads(1)
    try:
        hierarchy = load_closure(args.data, args.wordnet_dir)
    except WordNetMissing as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if unknown := [name for name in args.radii if name not in hierarchy.index]:
        parser.error(f"--radii: {unknown} are not nodes of the {args.data} closure")
    hyponyms = torch.unique(torch.as_tensor(hierarchy.edges[:, 0])).numel()
    pick = None
    if 0 < args.sample < hyponyms:
        pick = torch.randperm(hyponyms, generator=torch.Generator().manual_seed(args.seed))[: args.sample].sort().values
    print(f"{args.data}: {'all' if pick is None else args.sample} of {hyponyms} hyponyms (seed {args.seed})\n")
    print("| checkpoint | epochs | pairs | mean rank | median | p90 | p99 | ranked first | rank sum in worst 10 % "
          "| points within 0.5 of max radius | max radius | costliest hypernym (radius, pairs): share of rank sum |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    radii = []
    for path in checkpoints:
        state = torch.load(path, weights_only=True)
        radii.append((path.stem, state["epoch"], [radius_of(state, hierarchy.index[n]) for n in args.radii]))
        r = profile(state["points"], TrainConfig(**state["config"]), hierarchy, pick)
        near = "-" if r["near_max"] is None else f"{r['near_max']:.2%}"
        top = r["costliest"]
        print(f"| {path.stem} | {state['epoch']} | {r['pairs']} | {r['mean']:.1f} | {r['median']:.0f} | "
              f"{r['p90']:.0f} | {r['p99']:.0f} | {r['first']:.1%} | {r['worst_tenth']:.1%} | {near} | "
              f"{r['max_radius']:.2f} | {top['name']} ({top['radius']:.2f}, {top['pairs']}): {top['share']:.1%} |",
              flush=True)
    if args.radii:
        print("\n| checkpoint | epochs | " + " | ".join(args.radii) + " |")
        print("|---|---|" + "---|" * len(args.radii))
        for stem, epoch, values in radii:
            print(f"| {stem} | {epoch} | " + " | ".join(f"{v:.2f}" for v in values) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

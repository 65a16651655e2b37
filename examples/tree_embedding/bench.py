"""Tree-embedding benchmark: hypgeo's PoincareBall beside geoopt's and a Euclidean embedding, float32.

    .venv/bin/python examples/tree_embedding/bench.py --out runs/tree_embedding/results.md [--preset tiny] [--dims 2 10]
        [--jobs 4]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from tree_embedding.embed import PRESETS  # noqa: E402
from tree_embedding.report import default_trees, markdown_table, run_comparison, write_report  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="markdown file to write")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="full")
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 10])
    parser.add_argument("--steps", type=int, default=None,
                        help="override the preset's step count (the burn-in keeps its share of the steps)")
    parser.add_argument("--jobs", type=int, default=1, help="trainings run at once, one process each")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    config = PRESETS[args.preset]
    if args.steps is not None:
        if args.steps < 1:
            parser.error(f"--steps must be >= 1, got {args.steps}")
        config = replace(config, steps=args.steps, burnin=config.burnin * args.steps // config.steps)
    if any(d < 1 for d in args.dims):
        parser.error(f"--dims must be >= 1, got {args.dims}")
    rows = run_comparison(default_trees(tiny=args.preset == "tiny"), tuple(args.dims), config, jobs=args.jobs)
    command = "python examples/tree_embedding/bench.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_report(args.out, rows, config, command)
    print(markdown_table(rows, config, command))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

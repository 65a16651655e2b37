"""Tree-embedding benchmark: hypgeo's PoincareBall beside geoopt's and a Euclidean embedding, float32.

    .venv/bin/python examples/tree_embedding/bench.py --out runs/tree_embedding/results.md [--preset tiny] [--dims 2 10]
        [--jobs 4]
    .venv/bin/python examples/tree_embedding/bench.py --update-committed --jobs 4   # rewrites results.md here
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
COMMITTED = HERE / "results.md"
sys.path.insert(0, str(HERE))

from tree_embedding.embed import PRESETS  # noqa: E402
from tree_embedding.report import default_trees, markdown_table, run_comparison, write_report  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="markdown file to write (required unless --update-committed)")
    parser.add_argument("--update-committed", action="store_true",
                        help="write the committed examples/tree_embedding/results.md (full preset, no --steps/--out)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="full")
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 10])
    parser.add_argument("--steps", type=int, default=None,
                        help="override the preset's step count (the burn-in keeps its share of the steps)")
    parser.add_argument("--jobs", type=int, default=1, help="trainings run at once, one process each")
    args = parser.parse_args(argv)
    if args.update_committed:
        if args.out is not None or args.steps is not None or args.preset != "full":
            parser.error("--update-committed writes examples/tree_embedding/results.md with the full preset; "
                         "it takes no --out, --steps or --preset")
        args.out = COMMITTED
    elif args.out is None:
        parser.error("--out is required (or --update-committed to rewrite the committed results.md)")
    elif args.out.resolve().is_relative_to(HERE):
        parser.error(f"--out {args.out} is inside examples/tree_embedding/, beside the committed record; pass "
                     "--update-committed to rewrite it")
    if args.out.is_dir():
        parser.error(f"--out {args.out} is a folder; give a markdown file")
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    config = PRESETS[args.preset]
    if args.steps is not None:
        if args.steps < 1:
            parser.error(f"--steps must be >= 1, got {args.steps}")
        config = replace(config, steps=args.steps, burnin=config.burnin * args.steps // config.steps)
    if any(d < 1 for d in args.dims):
        parser.error(f"--dims must be >= 1, got {args.dims}")
    try:
        rows = run_comparison(default_trees(tiny=args.preset == "tiny"), tuple(args.dims), config, jobs=args.jobs)
    except KeyboardInterrupt:
        print(f"interrupted; nothing written to {args.out} (no resume: rerun the command)", file=sys.stderr)
        return 130
    command = "python examples/tree_embedding/bench.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_report(args.out, rows, config, command)
    print(markdown_table(rows, config, command))
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:  # outside the trainings (the Sarkar rows, the scoring): nothing was written
        print("interrupted; nothing written (no resume: rerun the command)", file=sys.stderr)
        raise SystemExit(130)

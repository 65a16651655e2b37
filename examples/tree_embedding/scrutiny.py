"""Why Euclidean beat the ball on the balanced binary tree (depth 10, 2-d), one change at a time; and how much room
Sarkar's construction needs. Writes runs/tree_embedding/scrutiny.md (or --out); the committed scrutiny.md beside
this file only with --update-committed.

    .venv/bin/python examples/tree_embedding/scrutiny.py --jobs 4   # 24 trainings (3 of 9000 steps, 21 of 3000)
    .venv/bin/python examples/tree_embedding/scrutiny.py --update-committed --jobs 4 --geometries hypgeo euclidean

Every training is independent (its own seeded generator), so ``--jobs`` runs them in that many processes of one
torch thread each; the table is the same for every ``--jobs``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from dataclasses import replace
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
COMMITTED = HERE / "scrutiny.md"
#: where a run writes unless told otherwise (``/runs/`` is git-ignored at the repository root)
DEFAULT_OUT = HERE.parents[1] / "runs" / "tree_embedding" / "scrutiny.md"
sys.path.insert(0, str(HERE))

from hypgeo import poincare  # noqa: E402
from tree_embedding.combinatorial import sarkar_embedding  # noqa: E402
from tree_embedding.embed import GEOMETRIES, PRESETS, EmbedConfig, embed_tree, embedded_distances  # noqa: E402
from tree_embedding.report import ignore_sigint, reconstruction_scores  # noqa: E402
from tree_embedding.trees import balanced_tree  # noqa: E402

#: From the former default (symmetric-closure loss, 10 negatives, no burn-in) to the present one, a change at a time:
#: (label, overrides of the full preset, share of the steps spent in burn-in, multiple of the preset's steps).
SETTINGS = (
    ("former default: loss 'ranking', 10 negatives, no burn-in", dict(loss="ranking", negatives=10), 0.0, 1),
    ("former default, 3x the steps", dict(loss="ranking", negatives=10), 0.0, 3),
    ("former default, initial points in [-0.1, 0.1]", dict(loss="ranking", negatives=10, init_norm=0.1), 0.0, 1),
    ("+ burn-in (a fifth of the steps)", dict(loss="ranking", negatives=10), 0.2, 1),
    ("+ burn-in, 50 negatives", dict(loss="ranking", negatives=50), 0.2, 1),
    ("loss 'hypernym', 50 negatives, no burn-in", dict(loss="hypernym", negatives=50), 0.0, 1),
    ("loss 'hypernym', 10 negatives, burn-in", dict(loss="hypernym", negatives=10), 0.2, 1),
    ("present default: loss 'hypernym', 50 negatives, burn-in", dict(loss="hypernym", negatives=50), 0.2, 1),
)
#: Sarkar edge lengths: 1.6 is the largest whose deepest node stays inside hypgeo's float32 ball (10 x 1.6 = 16).
TAUS = (1.0, 1.6, 2.5, 3.0)
HEADER = ("| setting | geometry | MAP (hypernyms) | MAP (closure) | MAP (edges) | mean distortion | worst distortion "
          "| max radius |", "|---|---|---|---|---|---|---|---|")


def _line(label: str, geometry: str, scores, radius: float) -> str:
    h, c, e, md, wd = scores
    return f"| {label} | {geometry} | {h:.3f} | {c:.3f} | {e:.3f} | {md:.3f} | {wd:.3g} | {radius:.2f} |"


def settings_configs(base: EmbedConfig) -> list[tuple[str, EmbedConfig]]:
    """``SETTINGS`` as ``(label, config)`` in 2 dimensions, steps and burn-in scaled from ``base``."""
    out = []
    for label, knobs, burnin_share, budget in SETTINGS:
        steps = base.steps * budget
        out.append((label, replace(base, dim=2, steps=steps, burnin=int(burnin_share * steps), **knobs)))
    return out


def _train_line(task: tuple[str, str, EmbedConfig]) -> str:
    label, geometry, cfg = task
    torch.set_num_threads(1)
    tree = balanced_tree(2, 10)
    tree_dist = tree.distances()
    emb = embed_tree(tree, tree_dist, geometry, cfg, progress=f"{label} / {geometry}")
    radius = float("nan") if geometry == "euclidean" else float(poincare.dist0(emb.points.double()).max())
    return _line(label, geometry, reconstruction_scores(tree, tree_dist, embedded_distances(emb)), radius)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="markdown file to write (default runs/tree_embedding/scrutiny.md at the repository root, "
                             "git-ignored)")
    parser.add_argument("--update-committed", action="store_true",
                        help="write the committed examples/tree_embedding/scrutiny.md (no --steps, no --out)")
    parser.add_argument("--steps", type=int, default=None, help="override the 3000 steps (smoke tests)")
    parser.add_argument("--geometries", nargs="+", choices=GEOMETRIES, default=list(GEOMETRIES))
    parser.add_argument("--jobs", type=int, default=1, help="trainings run at once, one process each")
    args = parser.parse_args(argv)
    if args.update_committed:
        if args.out is not None or args.steps is not None:
            parser.error("--update-committed writes examples/tree_embedding/scrutiny.md at the full step count; "
                         "it takes no --out or --steps")
        args.out = COMMITTED
    elif args.out is None:
        args.out = DEFAULT_OUT
    elif args.out.resolve().is_relative_to(HERE):
        parser.error(f"--out {args.out} is inside examples/tree_embedding/, beside the committed record; pass "
                     "--update-committed to rewrite it")
    if args.out.is_dir():
        parser.error(f"--out {args.out} is a folder; give a markdown file")
    for name in ("steps", "jobs"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    base = PRESETS["full"] if args.steps is None else replace(PRESETS["full"], steps=args.steps)
    tree = balanced_tree(2, 10)
    tree_dist = tree.distances()
    sarkar = []
    for tau in TAUS:
        x = sarkar_embedding(tree, tau)
        for dtype in (torch.float64, torch.float32):
            stored = poincare.project(x.to(dtype)).double()
            scores = reconstruction_scores(tree, tree_dist, poincare.cdist(stored, stored))
            sarkar.append(_line(f"tau = {tau}", f"sarkar {str(dtype).split('.')[-1]}", scores,
                                float(poincare.dist0(stored).max())))
    print("\n".join(sarkar), flush=True)
    tasks = [(label, geometry, cfg) for label, cfg in settings_configs(base) for geometry in args.geometries]
    trained = []
    try:
        with multiprocessing.get_context("spawn").Pool(args.jobs, initializer=ignore_sigint) as pool:
            for line in pool.imap(_train_line, tasks, chunksize=1):  # in the order of the tasks
                trained.append(line)
                print(line, flush=True)
                print(f"[{len(trained)}/{len(tasks)}] trainings done", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        print(f"interrupted after {len(trained)} of {len(tasks)} trainings (their rows are printed above); nothing "
              f"written to {args.out} (no resume: rerun the command)", file=sys.stderr)
        return 130
    command = "python examples/tree_embedding/scrutiny.py" + (f" --steps {args.steps}" if args.steps else "")
    if args.geometries != list(GEOMETRIES):
        command += " --geometries " + " ".join(args.geometries)
    lines = ["# Scrutiny of the balanced binary tree (depth 10, 2047 nodes) in 2 dimensions", "",
             f"`{command}`; {base.steps} RiemannianAdam steps (unless the setting says otherwise) from lr {base.lr}, "
             f"{base.edge_batch} pairs per step, seed {base.seed}, float32; columns as in results.md.", "",
             "## Training, one change at a time", "", *HEADER, *trained, "",
             "## Sarkar's construction: edge length tau, stored in float64 and in float32", "", *HEADER, *sarkar]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:  # outside the trainings (the Sarkar rows, the scoring): nothing was written
        print("interrupted; nothing written (no resume: rerun the command)", file=sys.stderr)
        raise SystemExit(130)

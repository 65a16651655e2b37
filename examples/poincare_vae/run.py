"""Poincare-ball VAE beside a Gaussian VAE on a synthetic hierarchy: train both latents over 3 seeds, write
results.md, results.json and latents.png.

    .venv/bin/python examples/poincare_vae/run.py --out runs/poincare_vae            # full preset (about 10 min)
    .venv/bin/python examples/poincare_vae/run.py --update-committed                 # the same into results/ here
    .venv/bin/python examples/poincare_vae/run.py --out /tmp/pvae --quick            # seconds

Each finished run's scores are kept in OUT/runs.partial.json (removed once the three files are written); the
committed examples/poincare_vae/results/ is written only with --update-committed.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
COMMITTED = HERE / "results"
sys.path.insert(0, str(HERE))

from poincare_vae.report import PRESETS, run_comparison, write_results  # noqa: E402


def _partial(path: Path, runs: list) -> None:
    records = [{"latent": r.latent, "seed": r.seed, "elbo": r.elbo, "log_likelihood": r.log_likelihood,
                "seconds": r.seconds} for r in runs]
    path.write_text(json.dumps(records, indent=1) + "\n")
    r = runs[-1]
    print(f"[{len(runs)}] {r.latent} seed {r.seed}: ELBO {r.elbo:.3f}, log-likelihood {r.log_likelihood:.3f}, "
          f"{r.seconds:.0f} s", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="directory for results.md, results.json, latents.png (required unless "
                             "--update-committed); e.g. runs/poincare_vae, git-ignored at the repository root")
    parser.add_argument("--update-committed", action="store_true",
                        help="write the committed examples/poincare_vae/results/ (full preset; no --out, no --quick)")
    parser.add_argument("--quick", action="store_true", help="a tiny tree and a few steps (a smoke test)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    args = parser.parse_args(argv)
    if args.update_committed:
        if args.out is not None or args.quick:
            parser.error("--update-committed writes examples/poincare_vae/results/ with the full preset; "
                         "it takes neither --out nor --quick")
        args.out = COMMITTED
    elif args.out is None:
        parser.error("--out is required (or --update-committed to rewrite the committed results/)")
    elif args.out.resolve().is_relative_to(HERE):
        parser.error(f"--out {args.out} is inside examples/poincare_vae/, beside the committed record; pass "
                     "--update-committed to rewrite it")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} exists and is not a folder")
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    preset = PRESETS["quick" if args.quick else "full"]
    command = "python examples/poincare_vae/run.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    args.out.mkdir(parents=True, exist_ok=True)
    partial = args.out / "runs.partial.json"
    partial.unlink(missing_ok=True)  # a file left by an earlier, interrupted run is not this run's
    start = time.perf_counter()
    try:
        data, runs = run_comparison(preset, done=lambda runs: _partial(partial, runs), progress=True)
    except KeyboardInterrupt:
        kept = f"the finished runs' scores are in {partial}" if partial.exists() else "no run had finished"
        print(f"interrupted; {kept} (no resume: rerun the command)", file=sys.stderr)
        return 130
    wall = time.perf_counter() - start
    paths = write_results(args.out, preset, data, runs, wall, command)
    partial.unlink()
    print(paths[0].read_text())
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("interrupted (no resume: rerun the command)", file=sys.stderr)
        raise SystemExit(130)

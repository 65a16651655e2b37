"""WordNet reconstruction benchmark (Nickel and Kiela 2017, Table 1): hypgeo and geoopt Poincare balls in float32,
hypgeo in float64, Euclidean rows; writes results.json, results.md and mammals_2d.png beside this file.

    python examples/wordnet/run.py counts                      # closure sizes (needs the WordNet database)
    python examples/wordnet/run.py mammals --resume            # d = 2, 5, 10 x 3 seeds x 5 rows
    python examples/wordnet/run.py nouns --dim 10 --resume     # hours; resumable, see --stop-after
    python examples/wordnet/run.py tune-euclidean              # the learning-rate grid of the tuned Euclidean row
    python examples/wordnet/run.py report                      # rewrite results.md and the picture
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from wordnet_embed.closure import Hierarchy, load_closure, mammal_closure, noun_closure  # noqa: E402
from wordnet_embed.database import DEFAULT_DIR, WordNetMissing, open_wordnet  # noqa: E402
from wordnet_embed.metrics import reconstruction  # noqa: E402
from wordnet_embed.presets import PRESETS, TUNED_EUCLIDEAN_LR, TUNING_GRID  # noqa: E402
from wordnet_embed.report import (  # noqa: E402
    load_records, markdown_table, plot_embeddings, record, record_key, save_records, upsert,
)
from wordnet_embed.train import TrainConfig, train  # noqa: E402

#: The rows of a comparison: (impl, variant, dtype).
ROWS = (("hypgeo", "paper", "float32"), ("geoopt", "paper", "float32"), ("hypgeo", "paper", "float64"),
        ("euclidean", "paper", "float32"), ("euclidean", "tuned", "float32"))
_SETTINGS = ("epochs_planned", "batch", "negatives", "lr", "burnin", "burnin_lr_factor", "init_scale")


def row_config(base: TrainConfig, impl: str, variant: str, dtype: str, dim: int, seed: int) -> TrainConfig:
    lr = TUNED_EUCLIDEAN_LR if variant == "tuned" else base.lr
    return dataclasses.replace(base, impl=impl, variant=variant, dtype=dtype, dim=dim, seed=seed, lr=lr)


def checkpoint_path(workdir: Path, data: str, cfg: TrainConfig) -> Path:
    return workdir / data / f"{cfg.impl}-{cfg.variant}-{cfg.dtype}-d{cfg.dim}-s{cfg.seed}.pt"


def _done(records: list[dict], data: str, cfg: TrainConfig) -> bool:
    probe = {"data": data, **{k: getattr(cfg, k) for k in ("dim", "impl", "variant", "dtype", "seed")}}
    for r in records:
        if record_key(r) == record_key(probe) and r["complete"]:
            wanted = {**dataclasses.asdict(cfg), "epochs_planned": cfg.epochs}
            return all(r[k] == wanted[k] for k in _SETTINGS)
    return False


def run_one(args, hierarchy: Hierarchy, data: str, cfg: TrainConfig, stop_after: int | None = None) -> dict:
    ckpt = checkpoint_path(args.workdir, data, cfg)
    if ckpt.exists() and not args.resume:
        raise SystemExit(f"{ckpt} exists: pass --resume to continue it, or delete it to start again")
    goal = cfg
    if stop_after is not None:
        state_epoch = torch.load(ckpt, weights_only=True)["epoch"] if ckpt.exists() else 0
        goal = dataclasses.replace(cfg, epochs=min(cfg.epochs, state_epoch + stop_after))
    trained = train(hierarchy, goal, checkpoint=ckpt, checkpoint_every=args.checkpoint_every, resume=True,
                    log=lambda s: print(s, flush=True))
    trained = dataclasses.replace(trained, config=cfg)  # the record states the planned budget
    t0 = time.perf_counter()
    scores = reconstruction(trained.points, hierarchy, "euclidean" if cfg.impl == "euclidean" else "poincare")
    rec = record(data, hierarchy, trained, scores)
    print(f"{data} {cfg.impl}/{cfg.variant} {cfg.dtype} d={cfg.dim} seed {cfg.seed}: mean rank {rec['mean_rank']:.2f}"
          f" MAP {rec['map']:.3f} max radius {rec['max_radius']:.2f} ({rec['epochs']} epochs, train "
          f"{rec['seconds']:.0f} s, eval {time.perf_counter() - t0:.0f} s)", flush=True)
    return rec


def write_outputs(args, records: list[dict], hierarchies: dict[str, Hierarchy] | None = None) -> None:
    save_records(args.results, records)
    text = [
        "# WordNet reconstruction: hypgeo vs geoopt (float32), hypgeo float64, Euclidean",
        "",
        "Written by `examples/wordnet/run.py` from `results.json` (one record per run); see README.md for the "
        "setup, the closure sizes and what the numbers say. Mean rank and MAP: reconstruction of the transitive "
        "closure, exact over all nodes (lower rank / higher MAP is better), mean ± std over the seeds. paper: "
        "Nickel and Kiela (NeurIPS 2017), Table 1, WordNet nouns reconstruction (Poincare and Euclidean rows; the "
        "paper gives no mammal-subtree numbers). max radius: largest distance of a point from the origin over the "
        "seeds, hyperbolic for the balls (float32 boundaries: hypgeo 16.6, geoopt 6.2; float64: hypgeo 36.7), "
        "Euclidean norm for the Euclidean rows. train s: training wall time of the fastest seed on a 2-core "
        "machine shared with other jobs (one torch thread, nice 19; the slower seeds ran while other jobs held "
        "the cores, up to 20 times slower): a rough cost, not a speed measurement.",
        "",
        markdown_table(records),
    ]
    args.table.write_text("\n".join(text))
    plot_mammals(args, hierarchies)


def plot_mammals(args, hierarchies: dict[str, Hierarchy] | None) -> None:
    panels = []
    for impl, dtype in (("hypgeo", "float32"), ("geoopt", "float32"), ("hypgeo", "float64")):
        cfg = row_config(PRESETS["mammals"], impl, "paper", dtype, 2, 0)
        ckpt = checkpoint_path(args.workdir, "mammals", cfg)
        if ckpt.exists():
            pts = torch.load(ckpt, weights_only=True)["points"].double().numpy()
            panels.append((f"{impl} {dtype}, seed 0", pts))
    if not panels:
        return
    if hierarchies is None or "mammals" not in hierarchies:
        hierarchies = {"mammals": load_closure("mammals", args.wordnet_dir)}
    plot_embeddings(args.picture, hierarchies["mammals"], panels)
    print(f"wrote {args.picture}")


def cmd_counts(args) -> None:
    with open_wordnet(args.wordnet_dir) as reader:
        nouns = noun_closure(reader)
    mammals = mammal_closure(nouns)
    for h in (nouns, mammals):
        print(f"{h.name}: {h.n} nodes, {h.edges.shape[0]} closure pairs")


def cmd_grid(args, data: str, rows, dims, seeds, stop_after=None) -> None:
    hierarchy = load_closure(data, args.wordnet_dir)
    base = dataclasses.replace(PRESETS[data], **({"epochs": args.epochs} if args.epochs else {}))
    records = load_records(args.results)
    for seed in seeds:  # seed-major: a stopped grid has every dimension for its first seeds
        for dim in dims:
            for impl, variant, dtype in rows:
                cfg = row_config(base, impl, variant, dtype, dim, seed)
                if _done(records, data, cfg):
                    continue
                rec = run_one(args, hierarchy, data, cfg, stop_after)
                # Reread: another grid (another dimension, say) may have recorded runs meanwhile.
                records = upsert(load_records(args.results), rec)
                write_outputs(args, records, {data: hierarchy})


def cmd_tune(args) -> None:
    hierarchy = load_closure("mammals", args.wordnet_dir)
    base = dataclasses.replace(PRESETS["mammals"], epochs=50)
    lines = ["| lr | mean rank | MAP |", "|---|---|---|"]
    for lr in TUNING_GRID:
        cfg = dataclasses.replace(base, impl="euclidean", variant="tuned", dim=5, seed=0, lr=lr)
        t = train(hierarchy, cfg)
        s = reconstruction(t.points, hierarchy, "euclidean")
        lines.append(f"| {lr:g} | {s.mean_rank:.2f} | {s.map:.3f} |")
        print(lines[-1], flush=True)
    out = HERE / "tuning.md"
    out.write_text("# Tuned Euclidean row: learning-rate grid (mammals, d = 5, seed 0, 50 epochs)\n\n"
                   f"`{args.command_text}`\n\n" + "\n".join(lines) + "\n")
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=["counts", "mammals", "nouns", "tune-euclidean", "report"])
    parser.add_argument("--wordnet-dir", type=Path, default=DEFAULT_DIR, help=f"WordNet 3.0 dict/ (default {DEFAULT_DIR})")
    parser.add_argument("--workdir", type=Path, default=Path("runs/wordnet"), help="checkpoints (default runs/wordnet)")
    parser.add_argument("--results", type=Path, default=HERE / "results.json")
    parser.add_argument("--table", type=Path, default=HERE / "results.md")
    parser.add_argument("--picture", type=Path, default=HERE / "mammals_2d.png")
    parser.add_argument("--resume", action="store_true", help="continue runs whose checkpoint exists")
    parser.add_argument("--dims", type=int, nargs="+", default=None, help="mammals: default 2 5 10")
    parser.add_argument("--dim", type=int, default=None, help="nouns: the dimension (5 or 10 in the table)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--rows", nargs="+", default=None, help="impl/variant/dtype triples, e.g. hypgeo/paper/float32")
    parser.add_argument("--epochs", type=int, default=None, help="override the preset's epoch budget")
    parser.add_argument("--stop-after", type=int, default=None, help="nouns: train at most this many more epochs now")
    parser.add_argument("--checkpoint-every", type=int, default=5, help="epochs between checkpoints (default 5)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    args = parser.parse_args(argv)
    args.command_text = "python examples/wordnet/run.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    for name in ("threads", "checkpoint_every"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("epochs", "stop_after"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    rows = ROWS
    if args.rows:
        try:
            rows = tuple(tuple(r.split("/")) for r in args.rows)
            for impl, variant, dtype in rows:
                TrainConfig(impl=impl, variant=variant, dtype=dtype)
        except (ValueError, TypeError) as exc:
            parser.error(f"--rows: {exc}")
    torch.set_num_threads(args.threads)
    try:
        if args.command == "counts":
            cmd_counts(args)
        elif args.command == "mammals":
            cmd_grid(args, "mammals", rows, args.dims or [2, 5, 10], args.seeds)
        elif args.command == "nouns":
            if args.dim is None:
                parser.error("nouns needs --dim")
            cmd_grid(args, "nouns", rows, [args.dim], args.seeds, args.stop_after)
        elif args.command == "tune-euclidean":
            cmd_tune(args)
        else:
            write_outputs(args, load_records(args.results))
    except WordNetMissing as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

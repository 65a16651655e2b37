"""Run the tree-embedding comparison (hypgeo ball, geoopt ball, Euclidean, and Sarkar's construction as the
reference) and write a markdown table.

Three reconstruction targets, each a mean average precision (``metrics.mean_average_precision``) over all nodes:
``map_hypernyms`` ranks each node's ancestors (Nickel and Kiela's reconstruction, what the default loss trains),
``map_closure`` its ancestors and descendants (the symmetric closure), ``map_edges`` its tree neighbours (the
graph reconstruction of Sala et al. 2018); with the distortion of path lengths.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from hypgeo import poincare
from tree_embedding.combinatorial import largest_tau, sarkar_embedding
from tree_embedding.embed import GEOMETRIES, PRESETS, EmbedConfig, embed_tree, embedded_distances
from tree_embedding.metrics import distortion, mean_average_precision
from tree_embedding.trees import Tree, balanced_tree, random_taxonomy

__all__ = ["Row", "default_trees", "reconstruction_scores", "run_comparison", "markdown_table", "SARKAR_RADII",
           "sarkar_rows"]

#: The radius the deepest node of Sarkar's construction may reach, per storage dtype: inside hypgeo's boundaries
#: (16.6 in float32, 36.7 in float64) with room for the rounding of the stored points.
SARKAR_RADII = {"float32": 16.0, "float64": 30.0}


@dataclass(frozen=True)
class Row:
    """One (tree, dimension, geometry) result."""

    tree: str
    dim: int
    geometry: str
    map_hypernyms: float
    map_closure: float
    map_edges: float
    mean_distortion: float
    worst_distortion: float
    max_radius: float
    tau: float
    final_loss: float
    seconds: float


def default_trees(tiny: bool = False) -> list[Tree]:
    """The benchmark trees: a balanced binary tree of depth 10 (2047 nodes) and a 2000-node random taxonomy
    (depth 15); ``tiny`` gives small ones for tests."""
    if tiny:
        return [balanced_tree(2, 4), random_taxonomy(40, seed=2)]
    return [balanced_tree(2, 10), random_taxonomy(2000, seed=2)]


def reconstruction_scores(tree: Tree, tree_dist, dist: torch.Tensor) -> tuple[float, float, float, float, float]:
    """``(MAP of the hypernyms, of the closure, of the edges, mean distortion, worst distortion)`` of the embedded
    distances ``dist: (n, n)`` against the path lengths ``tree_dist: (n, n)``."""
    mean_d, worst_d = distortion(dist, tree_dist)
    return (mean_average_precision(dist, tree.hypernyms()), mean_average_precision(dist, tree.closure()),
            mean_average_precision(dist, tree.adjacency()), mean_d, worst_d)


def sarkar_rows(tree: Tree, dim: int) -> list[Row]:
    """Sarkar's construction with the largest edge length each storage dtype holds (``SARKAR_RADII``), its 2-d
    points padded with zeros to ``dim`` (the hyperbolic plane sits isometrically in every higher-dimensional
    ball), stored in that dtype and scored in float64 like the trained rows."""
    if dim < 2:
        return []
    tree_dist = tree.distances()
    rows = []
    for dtype, radius in SARKAR_RADII.items():
        tau = largest_tau(tree, radius)
        start = time.perf_counter()
        x = sarkar_embedding(tree, tau)
        x = poincare.project(torch.nn.functional.pad(x, (0, dim - 2)).to(getattr(torch, dtype)))
        seconds = time.perf_counter() - start
        dist = poincare.cdist(x.double(), x.double())
        rows.append(Row(tree.name, dim, f"sarkar {dtype}", *reconstruction_scores(tree, tree_dist, dist),
                        float(poincare.dist0(x.double()).max()), tau, float("nan"), seconds))
    return rows


def _trained_row(task: tuple[Tree, str, EmbedConfig]) -> Row:
    tree, geometry, cfg = task
    threads = torch.get_num_threads()
    # one thread for the training and the scoring alike: one reduction order, so a row depends neither on the
    # number of jobs nor on the thread count of the process that calls this
    torch.set_num_threads(1)
    try:
        tree_dist = tree.distances()
        emb = embed_tree(tree, tree_dist, geometry, cfg, progress=f"{tree.name} dim {cfg.dim} {geometry}")
        dist = embedded_distances(emb)
        radius = float("nan") if geometry == "euclidean" else float(poincare.dist0(emb.points.double()).max())
        scores = reconstruction_scores(tree, tree_dist, dist)
    finally:
        torch.set_num_threads(threads)
    return Row(tree.name, cfg.dim, geometry, *scores, radius, emb.tau, emb.losses[-1], emb.seconds)


def ignore_sigint() -> None:
    """Pool initializer: workers leave Ctrl-C to the parent, which stops the pool (one message, no tracebacks)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_comparison(trees: list[Tree], dims: tuple[int, ...], config: EmbedConfig, jobs: int = 1) -> list[Row]:
    """Embed every tree in every dimension with every geometry (same seed, pairs and optimiser) and score it,
    each (tree, dim) followed by its Sarkar rows. ``jobs > 1`` trains in that many processes; every training has
    its own seeded generator and runs on one torch thread, so the rows do not depend on ``jobs``."""
    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an int >= 1, got {jobs!r}")
    tasks = [(tree, geometry, replace(config, dim=dim)) for tree in trees for dim in dims for geometry in GEOMETRIES]
    trained = []

    def done(row: Row) -> None:
        trained.append(row)
        print(f"[{len(trained)}/{len(tasks)}] {row.tree} dim {row.dim} {row.geometry}: MAP (hypernyms) "
              f"{row.map_hypernyms:.3f}, {row.seconds:.1f} s", file=sys.stderr, flush=True)

    if jobs == 1:
        for t in tasks:
            done(_trained_row(t))
    else:
        with multiprocessing.get_context("spawn").Pool(jobs, initializer=ignore_sigint) as pool:
            for row in pool.imap(_trained_row, tasks, chunksize=1):  # in the order of the tasks
                done(row)
    rows = []
    for tree in trees:
        for dim in dims:
            rows += [r for r in trained if r.tree == tree.name and r.dim == dim]
            rows += sarkar_rows(tree, dim)
    return rows


def markdown_table(rows: list[Row], config: EmbedConfig, command: str | None = None) -> str:
    """The rows as a markdown table, with the settings (and the ``command``, when given) that produced them."""
    lines = [
        "# Tree embedding: hypgeo vs geoopt Poincare ball vs Euclidean (float32), Sarkar's construction",
        "",
        *([f"Written by `{command}`; the `s` column is wall time on the machine that ran it.", ""] if command else []),
        f"Settings: loss {config.loss!r}, {config.steps} RiemannianAdam steps (the first {config.burnin} at lr "
        f"{config.lr} x {config.burnin_lr_factor} with negatives drawn by (1 + descendants)^0.75, then a cosine "
        f"decay from lr {config.lr}), {config.edge_batch} closure pairs x {config.negatives} negatives (ranking "
        f"losses) or all edges + {config.random_pairs} random pairs (stress) per step, seed {config.seed}, torch "
        f"{torch.__version__}, float32 parameters. Scores from float64 distances of the stored points. MAP "
        "(mean average precision over all nodes) of three targets: each node's ancestors (hypernyms; the paper's "
        "reconstruction), ancestors and descendants (closure), tree neighbours (edges; Sala et al.'s graph "
        "reconstruction). Distortion of path lengths: mean (best global scale) and worst case (max ratio / min "
        "ratio). max radius: largest hyperbolic distance of a point from the origin (float32 boundaries: hypgeo "
        "16.6, geoopt 6.2). tau: learned scale (stress) or edge length (sarkar). sarkar rows: the 2-d "
        "construction stored in that dtype, padded with zeros to the dimension; s is its construction time.",
        "",
        "| tree | dim | geometry | MAP (hypernyms) | MAP (closure) | MAP (edges) | mean distortion | worst distortion "
        "| max radius | tau | final loss | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.tree} | {r.dim} | {r.geometry} | {r.map_hypernyms:.3f} | {r.map_closure:.3f} | {r.map_edges:.3f} "
            f"| {r.mean_distortion:.3f} | {r.worst_distortion:.3g} | {r.max_radius:.2f} | {r.tau:.3f} "
            f"| {r.final_loss:.4f} | {r.seconds:.0f} |"
        )
    return "\n".join(lines) + "\n"


def write_report(path: Path, rows: list[Row], config: EmbedConfig, command: str | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(markdown_table(rows, config, command))

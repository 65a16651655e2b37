"""Run the tree-embedding comparison (hypgeo ball, geoopt ball, Euclidean) and write a markdown table."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import torch

from hypgeo import poincare
from tree_embedding.embed import GEOMETRIES, PRESETS, EmbedConfig, embed_tree, embedded_distances
from tree_embedding.metrics import distortion, mean_average_precision
from tree_embedding.trees import Tree, balanced_tree, random_taxonomy

__all__ = ["Row", "default_trees", "run_comparison", "markdown_table"]


@dataclass(frozen=True)
class Row:
    """One (tree, dimension, geometry) result."""

    tree: str
    dim: int
    geometry: str
    map: float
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


def run_comparison(trees: list[Tree], dims: tuple[int, ...], config: EmbedConfig) -> list[Row]:
    """Embed every tree in every dimension with every geometry (same seed, pairs and optimiser) and score it."""
    rows = []
    for tree in trees:
        tree_dist = tree.distances()
        closure = tree.closure()
        for dim in dims:
            cfg = replace(config, dim=dim)
            for geometry in GEOMETRIES:
                emb = embed_tree(tree, tree_dist, geometry, cfg)
                dist = embedded_distances(emb)
                mean_d, worst_d = distortion(dist, tree_dist)
                radius = float("nan") if geometry == "euclidean" else float(poincare.dist0(emb.points.double()).max())
                rows.append(
                    Row(tree.name, dim, geometry, mean_average_precision(dist, closure), mean_d, worst_d, radius,
                        emb.tau, emb.losses[-1], emb.seconds)
                )
    return rows


def markdown_table(rows: list[Row], config: EmbedConfig) -> str:
    """The rows as a markdown table, with the settings that produced them."""
    lines = [
        "# Tree embedding: hypgeo vs geoopt Poincare ball vs Euclidean (float32)",
        "",
        f"Settings: loss {config.loss!r}, {config.steps} RiemannianAdam steps (cosine decay from lr {config.lr}), "
        f"{config.edge_batch} closure pairs x {config.negatives} negatives (ranking) or all edges + "
        f"{config.random_pairs} random pairs (stress) per step, seed {config.seed}, torch {torch.__version__}, "
        "float32 parameters. Scores from float64 distances of the stored float32 points. MAP: mean average "
        "precision of the transitive closure (ancestors and descendants). Distortion of path lengths: mean "
        "(best global scale) and worst case (max ratio / min ratio). max radius: largest hyperbolic distance of a "
        "point from the origin (float32 boundaries: hypgeo 16.6, geoopt 6.2). tau: learned scale (stress only).",
        "",
        "| tree | dim | geometry | MAP (closure) | mean distortion | worst distortion | max radius | tau | final loss | s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.tree} | {r.dim} | {r.geometry} | {r.map:.3f} | {r.mean_distortion:.3f} | {r.worst_distortion:.3g} "
            f"| {r.max_radius:.2f} | {r.tau:.3f} | {r.final_loss:.4f} | {r.seconds:.0f} |"
        )
    return "\n".join(lines) + "\n"


def write_report(path: Path, rows: list[Row], config: EmbedConfig) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(markdown_table(rows, config))

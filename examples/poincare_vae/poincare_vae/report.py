"""Both latents over several seeds: the markdown table, ``results.json`` and the latent-space picture."""

from __future__ import annotations

import json
import platform
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from poincare_vae.data import Hierarchy, HierarchyConfig, make_hierarchy
from poincare_vae.model import LATENTS
from poincare_vae.train import RunResult, TrainConfig, train_vae

__all__ = ["PRESETS", "Preset", "run_comparison", "summary", "markdown_table", "write_results", "plot_latents"]


@dataclass(frozen=True)
class Preset:
    """A dataset, a training configuration and the seeds to run."""

    data: HierarchyConfig
    train: TrainConfig
    seeds: tuple[int, ...]


PRESETS = {
    "full": Preset(HierarchyConfig(), TrainConfig(), (0, 1, 2)),
    "quick": Preset(
        HierarchyConfig(depth=3, train_per_node=4, test_per_node=2),
        TrainConfig(hidden=16, steps=20, batch=16, eval_k=8),
        (0, 1),
    ),
}


def run_comparison(preset: Preset, done=None, progress: bool = False) -> tuple[Hierarchy, list[RunResult]]:
    """Train every latent of :data:`LATENTS` from every seed on the preset's hierarchy (one dataset for all).
    ``done(runs)``, when given, is called with the runs so far after each run; ``progress`` is passed to
    :func:`train_vae`."""
    data = make_hierarchy(preset.data)
    runs = []
    for latent in LATENTS:
        for seed in preset.seeds:
            runs.append(train_vae(data, latent, seed, preset.train, progress=progress))
            if done is not None:
                done(runs)
    return data, runs


def summary(runs: list[RunResult]) -> dict[str, dict[str, float]]:
    """Per latent: mean and sample standard deviation (``ddof=1``; 0 for one seed) of the ELBO and of the
    log-likelihood estimate over the seeds, and the total seconds."""
    out = {}
    for latent in LATENTS:
        rows = [r for r in runs if r.latent == latent]
        if not rows:
            continue
        entry = {"seeds": len(rows), "seconds": float(sum(r.seconds for r in rows))}
        for key in ("elbo", "log_likelihood"):
            v = np.array([getattr(r, key) for r in rows])
            entry[f"{key}_mean"] = float(v.mean())
            entry[f"{key}_std"] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
        out[latent] = entry
    return out


def markdown_table(preset: Preset, runs: list[RunResult], wall_seconds: float, command: str) -> str:
    """The summary table (mean +- std over seeds) and the per-seed table, with the settings that produced them."""
    d, t = preset.data, preset.train
    n_nodes = sum(d.branching**k for k in range(d.depth + 1))
    threads = torch.get_num_threads()
    lines = [
        "# Poincare-ball VAE vs Gaussian VAE on a synthetic hierarchy",
        "",
        f"Command: `{command}` ({wall_seconds:.0f} s wall, {'one thread' if threads == 1 else f'{threads} threads'}, "
        f"torch {torch.__version__}, "
        f"{platform.processor() or platform.machine()}).",
        "",
        f"Data: a balanced tree of branching {d.branching} and depth {d.depth} ({n_nodes} nodes) in R^{d.dim}, "
        f"offsets N(0, ({d.offset_std} * {d.decay}^(k-1))^2 I) at depth k, observed with noise std {d.noise_std}: "
        f"{d.train_per_node} training and {d.test_per_node} test observations per node (data seed {d.seed}). "
        f"Model: latent dimension {t.latent_dim}, MLP encoder and decoder with {t.hidden} hidden units, curvature "
        f"c = {t.c} for the ball, {t.steps} steps of Riemannian Adam (lr {t.lr}, batch {t.batch}, one posterior "
        f"draw). Scores in nats per test datum from {t.eval_k} posterior draws each: the ELBO (Monte-Carlo KL) "
        f"and the importance-sampled log-likelihood log p(x) (IWAE estimate, a lower bound in expectation). "
        f"Mean +- std (ddof 1) over seeds {', '.join(map(str, preset.seeds))}.",
        "",
        "| latent | test ELBO | test log p(x), IWAE k = %d | s (all seeds) |" % t.eval_k,
        "|---|---|---|---|",
    ]
    for latent, s in summary(runs).items():
        lines.append(
            f"| {latent} | {s['elbo_mean']:.2f} +- {s['elbo_std']:.2f} | "
            f"{s['log_likelihood_mean']:.2f} +- {s['log_likelihood_std']:.2f} | {s['seconds']:.0f} |"
        )
    lines += ["", "Per seed:", "", "| latent | seed | test ELBO | test log p(x) | final training loss | s |",
              "|---|---|---|---|---|---|"]
    for r in runs:
        final = float(np.mean(r.losses[-100:]))
        lines.append(f"| {r.latent} | {r.seed} | {r.elbo:.2f} | {r.log_likelihood:.2f} | {final:.2f} "
                     f"| {r.seconds:.0f} |")
    return "\n".join(lines) + "\n"


def write_results(out: Path, preset: Preset, data: Hierarchy, runs: list[RunResult], wall_seconds: float,
                  command: str) -> list[Path]:
    """Write ``results.md``, ``results.json`` and ``latents.png`` (the first seed of each latent) into ``out``;
    returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    md, js, png = out / "results.md", out / "results.json", out / "latents.png"
    md.write_text(markdown_table(preset, runs, wall_seconds, command))
    payload = {
        "command": command,
        "wall_seconds": wall_seconds,
        "torch": torch.__version__,
        "data": asdict(preset.data),
        "train": asdict(preset.train),
        "seeds": list(preset.seeds),
        "summary": summary(runs),
        "runs": [
            {"latent": r.latent, "seed": r.seed, "elbo": r.elbo, "log_likelihood": r.log_likelihood,
             "final_training_loss": float(np.mean(r.losses[-100:])), "seconds": r.seconds}
            for r in runs
        ],
    }
    js.write_text(json.dumps(payload, indent=2) + "\n")
    first = preset.seeds[0]
    plot_latents(png, data, {r.latent: r for r in runs if r.seed == first}, preset.train.c)
    return [md, js, png]


def plot_latents(path: Path, data: Hierarchy, runs: dict[str, RunResult], c: float) -> None:
    """One panel per latent: the 2-D posterior means of the test data coloured by the depth of their node, with
    the tree drawn as straight segments between the nodes' mean positions; the ball's boundary circle on the
    Poincare panel (radius ``1/sqrt(c)``). Only the first two latent coordinates are drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    depth = data.depth[data.node_test.numpy()]
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 5), squeeze=False, layout="constrained")
    for ax, (latent, run) in zip(axes[0], runs.items()):
        pts = run.test_means.double().numpy()[:, :2]
        centre = np.stack([pts[data.node_test.numpy() == i].mean(0) for i in range(len(data.parent))])
        for i, p in enumerate(data.parent):
            if p >= 0:
                ax.plot(*centre[[p, i]].T, color="0.6", lw=0.6, zorder=1)
        sc = ax.scatter(pts[:, 0], pts[:, 1], c=depth, cmap="viridis", s=5, zorder=2, vmin=0, vmax=data.depth.max())
        if latent == "poincare":
            radius = 1.0 / np.sqrt(c)
            ax.add_patch(plt.Circle((0, 0), radius, fill=False, color="k", lw=1))
            ax.set_xlim(-1.05 * radius, 1.05 * radius)
            ax.set_ylim(-1.05 * radius, 1.05 * radius)
        ax.set_aspect("equal", adjustable="box" if latent == "poincare" else "datalim")
        ax.set_title(f"{latent} latent (seed {run.seed})\nELBO {run.elbo:.1f}, log p(x) {run.log_likelihood:.1f}")
    fig.colorbar(sc, ax=axes[0].tolist(), label="depth of the node")
    fig.savefig(path, dpi=110)
    plt.close(fig)

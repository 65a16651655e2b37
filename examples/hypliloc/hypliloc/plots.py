"""Trajectory figures in the style of the paper's Fig. 5 and the supplement's trajectory figure.

One row per evaluated run: on the left the ground-truth trajectory (bold blue) with the estimated one (thin red)
over it, as the paper draws them; on the right the estimated positions coloured by their translation error, so
where the model fails is visible. Top view (x, y), equal aspect, metres from a round origin
below the ground truth (named on the axes). Rendered with the Agg backend (no display).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def trajectory_figure(t_gt, t_pred, t_err, runs, path: str | os.PathLike, title: str | None = None) -> Path:
    """Write the figure to ``path`` (PNG). ``t_gt, t_pred: (N, 3)`` metres, ``t_err: (N,)``, ``runs: (N,)``;
    poses of each run in time order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_gt, t_pred, t_err = (np.asarray(a, dtype=np.float64) for a in (t_gt, t_pred, t_err))
    runs = np.asarray(runs)
    n = t_gt.shape[0]
    if n == 0 or t_gt.shape != (n, 3) or t_pred.shape != (n, 3) or t_err.shape != (n,) or runs.shape != (n,):
        raise ValueError(
            f"trajectory_figure needs t_gt, t_pred (N, 3), t_err (N,), runs (N,) with N > 0; got "
            f"{t_gt.shape}, {t_pred.shape}, {t_err.shape}, {runs.shape}"
        )
    # metre coordinates relative to a round origin, so axes read as metres rather than as UTM offsets
    origin = np.floor(t_gt.min(axis=0) / 100.0) * 100.0
    t_gt, t_pred = t_gt - origin, t_pred - origin
    names = list(dict.fromkeys(runs.tolist()))
    vmax = float(np.percentile(t_err, 95)) or 1.0
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 5 * len(names)), squeeze=False)
    for row, name in zip(axes, names):
        m = runs == name
        g, p, e = t_gt[m], t_pred[m], t_err[m]
        left, right = row
        left.plot(g[:, 0], g[:, 1], color="tab:blue", linewidth=3.0, label="ground truth")
        left.plot(p[:, 0], p[:, 1], color="tab:red", linewidth=0.8, label="prediction")
        left.set_title(f"{name}: mean {e.mean():.2f} m, median {np.median(e):.2f} m")
        left.legend(loc="best", fontsize=8)
        right.plot(g[:, 0], g[:, 1], color="0.8", linewidth=3.0)
        sc = right.scatter(p[:, 0], p[:, 1], c=e, cmap="viridis", vmin=0.0, vmax=vmax, s=6)
        right.set_title(f"{name}: predictions coloured by error")
        fig.colorbar(sc, ax=right, label="translation error (m)")
        for ax in row:
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(f"x - {origin[0]:.0f} (m)")
            ax.set_ylabel(f"y - {origin[1]:.0f} (m)")
            ax.grid(True, linewidth=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

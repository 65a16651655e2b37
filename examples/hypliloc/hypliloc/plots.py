"""Trajectory figures in the style of the paper's Fig. 5 and the supplement's trajectory figure; the learning curve.

One row per evaluated run: on the left the ground-truth trajectory (bold blue) with the estimated positions over it
as small translucent dots (a line through them would hide where they cluster); on the right the estimated
positions coloured by their translation error, so where the model fails is visible. Map view: for a z-down world
frame (Oxford, the simulated city, NCLT: x north, y east) easting on the horizontal axis and northing on the
vertical one; for a z-up frame (vReLoc) x and y. Equal aspect, metres from a round origin below the ground truth,
named on the axes and in the title. Rendered with the Agg backend (no display).

:func:`learning_curve_figure` draws a run's ``log.jsonl``: the validation mean and median translation error per
validated epoch (metres), the rotation errors (degrees) and the mean training loss, each in its own panel.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def map_axes(z_up: bool) -> tuple[int, int, str, str]:
    """``(horizontal column, vertical column, horizontal name, vertical name)`` of world positions ``(N, 3)``: a
    z-down frame is x north, y east (so the map has y across and x up), a z-up frame x across and y up."""
    return (0, 1, "x", "y") if z_up else (1, 0, "easting", "northing")


def map_origin(t: np.ndarray) -> np.ndarray:
    """A round origin (multiple of 100 m) at or below the minimum of every coordinate of ``t: (N, 3)``."""
    return np.floor(np.asarray(t, dtype=np.float64).min(axis=0) / 100.0) * 100.0


def trajectory_figure(t_gt, t_pred, t_err, runs, path: str | os.PathLike, title: str | None = None,
                      z_up: bool = False) -> Path:
    """Write the figure to ``path`` (PNG). ``t_gt, t_pred: (N, 3)`` metres, ``t_err: (N,)``, ``runs: (N,)``;
    poses of each run in time order. ``z_up``: the world frame's convention (see :func:`map_axes`)."""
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
    h, v, h_name, v_name = map_axes(z_up)
    origin = map_origin(t_gt)
    t_gt, t_pred = t_gt - origin, t_pred - origin
    names = list(dict.fromkeys(runs.tolist()))
    vmax = float(np.percentile(t_err, 95)) or 1.0
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 5 * len(names)), squeeze=False)
    for row, name in zip(axes, names):
        m = runs == name
        g, p, e = t_gt[m], t_pred[m], t_err[m]
        left, right = row
        left.plot(g[:, h], g[:, v], color="tab:blue", linewidth=3.0, label="ground truth")
        left.scatter(p[:, h], p[:, v], color="tab:red", s=5, alpha=0.4, linewidths=0, label="prediction")
        left.set_title(f"{name}: mean {e.mean():.2f} m, median {np.median(e):.2f} m")
        left.legend(loc="best", fontsize=8, markerscale=3)
        right.plot(g[:, h], g[:, v], color="0.8", linewidth=3.0)
        sc = right.scatter(p[:, h], p[:, v], c=e, cmap="viridis", vmin=0.0, vmax=vmax, s=6, alpha=0.7,
                           linewidths=0)
        right.set_title(f"{name}: predictions coloured by error")
        fig.colorbar(sc, ax=right, label="translation error (m)")
        for ax in row:
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(f"{h_name} - {origin[h]:.0f} (m)")
            ax.set_ylabel(f"{v_name} - {origin[v]:.0f} (m)")
            ax.grid(True, linewidth=0.3)
    fig.suptitle((title + "\n" if title else "")
                 + f"map view, metres from {h_name} {origin[h]:.0f}, {v_name} {origin[v]:.0f}")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def learning_curve_figure(records: list[dict], path: str | os.PathLike, title: str | None = None) -> Path:
    """Write the learning curve of a run to ``path`` (PNG) from its ``log.jsonl`` records (one dict per epoch, with
    ``epoch``, ``train: {"loss"}`` and, on validated epochs, ``val: {t_mean, t_median, r_mean, r_median}``).

    Three panels: validation translation error (m), validation rotation error (deg), mean training loss, each over
    the epochs with integer ticks; every series has markers (a one-epoch run is a point). Errors spanning a factor
    of 10 or more are drawn on a log axis ticked at 1, 2 and 5 times powers of ten, other values on a linear one,
    all labelled as plain numbers (:func:`_value_axis`); the legends sit below their panels, clear of the data,
    for runs of one to a few hundred epochs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    if not records:
        raise ValueError("learning_curve_figure needs at least one epoch record")
    epochs = [r["epoch"] for r in records]
    val = [(r["epoch"], r["val"]) for r in records if r.get("val")]
    fig, (t_ax, r_ax, loss_ax) = plt.subplots(1, 3, figsize=(13, 4.2), layout="constrained")
    e = [x for x, _ in val]
    for ax, key, unit in ((t_ax, "t", "translation error (m)"), (r_ax, "r", "rotation error (deg)")):
        mean, median = [v[f"{key}_mean"] for _, v in val], [v[f"{key}_median"] for _, v in val]
        ax.plot(e, mean, "o-", markersize=4, label=f"val {key} mean")
        ax.plot(e, median, "s--", markersize=4, label=f"val {key} median")
        ax.set_ylabel(f"validation {unit}")
        _value_axis(ax, mean + median, log_if_wide=True)
        if val:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8, frameon=False)
        else:
            ax.text(0.5, 0.5, "no validated epoch yet", transform=ax.transAxes, ha="center", va="center")
    loss = [r["train"]["loss"] for r in records]
    loss_ax.plot(epochs, loss, "o-", color="tab:gray", markersize=3, linewidth=1.2)
    loss_ax.set_ylabel("mean training loss")
    _value_axis(loss_ax, loss, log_if_wide=False)
    pad = max(0.5, 0.02 * (max(epochs) - min(epochs)))
    for ax in (t_ax, r_ax, loss_ax):
        ax.set_xlabel("epoch")
        ax.set_xlim(min(epochs) - pad, max(epochs) + pad)
        ax.xaxis.set_major_locator(MaxNLocator(nbins=8, steps=[1, 2, 5, 10], integer=True, min_n_ticks=1))
        ax.grid(True, which="major", alpha=0.3)
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _value_axis(ax, values: list[float], log_if_wide: bool) -> None:
    """The y axis of ``values``: with ``log_if_wide`` and positive values spanning a factor of 10 or more, a log
    axis with ticks at 1, 2 and 5 times powers of ten, else a linear one; tick labels plain numbers either way
    (no ``4.36x10^1``, no offset)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    finite = [v for v in values if v == v and abs(v) != float("inf")]
    if log_if_wide and finite and min(finite) > 0 and max(finite) >= 10 * min(finite):
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())
    else:
        ax.ticklabel_format(axis="y", style="plain", useOffset=False)

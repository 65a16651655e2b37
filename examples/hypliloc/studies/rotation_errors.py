"""Where the large rotation errors of an evaluation come from: a table by true heading and by error size.

Reads the ``predictions.npz`` that ``hypliloc evaluate`` (and the demo) write and splits the test scans by the
rotation error (under 5 deg, 5-30, 30-150, over 150) and by the true heading: scans within ``--cut`` degrees of yaw
+-180 deg, where the paper's log-quaternion target (``w >= 0``) jumps between ``+pi/2 z`` and ``-pi/2 z``, against the
rest. For each group it prints the count, the median rotation and translation errors and the median of the yaw
difference between prediction and truth; a flipped prediction (direction of travel confused) shows as a yaw difference
near 180 deg, a cut artefact as large errors concentrated near +-180 deg.

A second table splits the scans by the car's motion: turning (the true heading changes by more than ``--turn``
degrees a scan, central difference over the neighbouring scans of the same run, in the order ``hypliloc evaluate``
writes them, which is each run's scan order) against driving straight, with each group's share of the summed
rotation error and the r_mean / r_median ratio of the straight scans alone.

``python -m examples.hypliloc.studies.rotation_errors runs/demo/predictions.npz [--cut 20] [--turn 5]``
"""

from __future__ import annotations

import argparse

import numpy as np

from hypliloc.data.poses import quaternion_to_matrix, rpy_from_rotation


def yaw_deg(q: np.ndarray) -> np.ndarray:
    """Yaw (rotation about the world z axis) in degrees of quaternions ``q: (M, 4)`` ``(w, x, y, z)``."""
    return np.degrees(rpy_from_rotation(quaternion_to_matrix(q))[:, 2])


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped to (-180, 180]."""
    return -((-a + 180.0) % 360.0 - 180.0)


def heading_rate(yaw: np.ndarray, run: np.ndarray) -> np.ndarray:
    """|d yaw / d scan| in degrees per scan of each scan (``np.gradient`` within each run, unwrapped)."""
    rate = np.zeros(len(yaw))
    for name in np.unique(run):
        idx = np.flatnonzero(run == name)
        if len(idx) < 2:
            continue
        rate[idx] = np.abs(np.degrees(np.gradient(np.unwrap(np.radians(yaw[idx])))))
    return rate


def motion_table(r_err: np.ndarray, t_err: np.ndarray, rate: np.ndarray, turn: float) -> list[str]:
    """Markdown rows: turning (``rate > turn``) against straight scans."""
    lines = ["| motion | scans | share | r mean (deg) | r median (deg) | share of summed r err | scans off > 30 deg "
             "| t median (m) |", "|---|---|---|---|---|---|---|---|"]
    for name, sel in ((f"turning (> {turn:g} deg a scan)", rate > turn), ("straight", rate <= turn)):
        if not sel.any():
            continue
        lines.append(f"| {name} | {sel.sum()} | {sel.mean():.1%} | {r_err[sel].mean():.2f} | {np.median(r_err[sel]):.2f} "
                     f"| {r_err[sel].sum() / r_err.sum():.1%} | {(r_err[sel] > 30).sum()} | {np.median(t_err[sel]):.2f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("predictions", help="predictions.npz of an evaluation")
    parser.add_argument("--cut", type=float, default=20.0, help="degrees around yaw +-180 that count as the cut")
    parser.add_argument("--turn", type=float, default=5.0, help="heading change per scan (deg) that counts as a turn")
    args = parser.parse_args()
    with np.load(args.predictions) as data:
        q_pred, q_gt = data["q_pred"], data["q_gt"]
        t_err, r_err = data["t_err"], data["r_err"]
        run = data["run"] if "run" in data.files else np.zeros(len(r_err), dtype="<U1")
        t_gt = data["t_gt_m"] if "t_gt_m" in data.files else None
    yaw_gt, yaw_pred = yaw_deg(q_gt), yaw_deg(q_pred)
    dyaw = np.abs(wrap(yaw_pred - yaw_gt))
    near_cut = np.abs(wrap(yaw_gt - 180.0)) < args.cut
    print(f"{args.predictions}: {len(r_err)} scans; r_mean {r_err.mean():.1f} deg, r_median {np.median(r_err):.1f} "
          f"deg; {near_cut.mean():.1%} of the scans head within {args.cut:g} deg of +-180\n")
    print("| rotation error | heading | scans | share | median r err (deg) | median t err (m) | median yaw diff (deg) |")
    print("|---|---|---|---|---|---|---|")
    edges = [(0, 5), (5, 30), (30, 150), (150, 181)]
    for lo, hi in edges:
        band = (r_err >= lo) & (r_err < hi)
        for name, where in (("near +-180", near_cut), ("elsewhere", ~near_cut)):
            sel = band & where
            if not sel.any():
                continue
            print(f"| {lo}-{hi if hi < 181 else 180} | {name} | {sel.sum()} | {sel.mean():.1%} | "
                  f"{np.median(r_err[sel]):.1f} | {np.median(t_err[sel]):.1f} | {np.median(dyaw[sel]):.1f} |")
    if t_gt is not None:  # the motion split needs the scans in order: consecutive scans of a run are metres apart
        steps = [np.linalg.norm(np.diff(t_gt[run == name], axis=0), axis=1) for name in np.unique(run)]
        steps = np.concatenate([s for s in steps if len(s)]) if any(len(s) for s in steps) else np.zeros(0)
        if len(steps) and np.median(steps) > 20.0:
            raise SystemExit(f"error: {args.predictions}: consecutive scans of a run are a median {np.median(steps):.0f} m "
                             "apart; the scans are not in driving order, so no heading rate")
    rate = heading_rate(yaw_gt, run)
    straight = rate <= args.turn
    print()
    print("\n".join(motion_table(r_err, t_err, rate, args.turn)))
    if straight.any():
        ratio = r_err[straight].mean() / max(np.median(r_err[straight]), 1e-12)
        print(f"\nstraight scans alone: r_mean {r_err[straight].mean():.2f} deg = {ratio:.1f} x r_median "
              f"{np.median(r_err[straight]):.2f} deg; all scans {r_err.mean() / np.median(r_err):.1f} x")


if __name__ == "__main__":
    main()

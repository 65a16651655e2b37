"""examples/hypliloc/studies/rotation_errors.py: the motion split finds the turning scans and refuses scans out of
driving order."""

import sys

import numpy as np
import pytest

from hypliloc.data.poses import matrix_to_quaternion, rotation_from_rpy
from tests.hypliloc.studies.scripts import load_study


def _predictions(path, shuffle=False):
    """Two runs of 40 scans 4 m apart: straight north, run "b" turning 10 deg a scan at scans 20-28 (heading 10, 20,
    ..., 90 deg there), off by 40 deg on those scans and by 1 deg everywhere else."""
    yaw, t, run = [], [], []
    for name, turns in (("a", False), ("b", True)):
        heading, pos = 0.0, np.zeros(3)
        for k in range(40):
            if turns and 20 <= k < 29:
                heading += np.radians(10.0)
            pos = pos + 4.0 * np.array([np.cos(heading), np.sin(heading), 0.0])
            yaw.append(heading), t.append(pos), run.append(name)
    yaw, t, run = np.array(yaw), np.array(t), np.array(run)
    q_gt = np.stack([matrix_to_quaternion(rotation_from_rpy(0.0, 0.0, y)) for y in yaw])
    k = np.tile(np.arange(40), 2)
    r_err = np.where((run == "b") & (k >= 20) & (k <= 28), 40.0, 1.0)
    order = np.random.default_rng(0).permutation(len(yaw)) if shuffle else np.arange(len(yaw))
    np.savez(path, q_pred=q_gt[order], q_gt=q_gt[order], t_err=np.ones(len(yaw)), r_err=r_err[order],
             t_pred_m=t[order], t_gt_m=t[order], run=run[order])


def test_heading_rate_marks_the_turn(tmp_path):
    module = load_study("rotation_errors")
    yaw = np.concatenate([np.zeros(10), np.arange(1, 10) * 10.0, np.full(10, 90.0)])
    rate = module.heading_rate(yaw, np.array(["r"] * len(yaw)))
    assert (rate[11:18] == pytest.approx(10.0)) and rate[:8].max() == 0 and rate[-8:].max() == 0
    # across the +-180 cut the heading is unwrapped: 170 -> -170 is a turn of 20, not 340
    assert module.heading_rate(np.array([150.0, 170.0, -170.0, -150.0]), np.array(["r"] * 4)) == pytest.approx(20.0)


def test_motion_table(tmp_path, monkeypatch, capsys):
    path = tmp_path / "p.npz"
    _predictions(path)
    monkeypatch.setattr(sys, "argv", ["rotation_errors.py", str(path)])
    load_study("rotation_errors").main()
    out = capsys.readouterr().out
    # central differences: scans 20-28 turn 10 deg a scan, scans 19 and 29 (5 deg) and the rest do not count
    assert "| turning (> 5 deg a scan) | 9 | 11.2% | 40.00 | 40.00 | 83.5% | 9 | 1.00 |" in out
    assert "| straight | 71 | 88.8% | 1.00 | 1.00 | 16.5% | 0 | 1.00 |" in out
    assert "straight scans alone: r_mean 1.00 deg = 1.0 x r_median 1.00 deg" in out


def test_scans_out_of_order_are_refused(tmp_path, monkeypatch):
    path = tmp_path / "p.npz"
    _predictions(path, shuffle=True)
    monkeypatch.setattr(sys, "argv", ["rotation_errors.py", str(path)])
    with pytest.raises(SystemExit, match="not in driving order"):
        load_study("rotation_errors").main()

"""hypliloc.metrics on inputs whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hypliloc import metrics as M


def quat_z(deg):
    """Unit quaternion (w, x, y, z) of a rotation by ``deg`` about z."""
    h = math.radians(deg) / 2
    return [math.cos(h), 0.0, 0.0, math.sin(h)]


def test_translation_and_rotation_errors():
    t = M.translation_errors([[0, 0, 0], [1, 1, 1]], [[3, 4, 0], [1, 1, 1]])
    np.testing.assert_allclose(t, [5.0, 0.0])
    r = M.rotation_errors_deg([quat_z(30), quat_z(0), quat_z(170)], [quat_z(0), quat_z(90), quat_z(-170)])
    np.testing.assert_allclose(r, [30.0, 90.0, 20.0], atol=1e-9)
    # q and -q are one rotation; scale does not matter
    np.testing.assert_allclose(M.rotation_errors_deg([[-2, 0, 0, 0]], [[1, 0, 0, 0]]), [0.0], atol=1e-12)


def test_summary_and_mean_over_runs():
    res = M.per_run_metrics([1, 2, 3, 10, 10], [0.5, 0.5, 2.0, 4.0, 6.0], ["a", "a", "a", "b", "b"])
    assert list(res["runs"]) == ["a", "b"]
    assert res["runs"]["a"] == {"t_mean": 2.0, "t_median": 2.0, "r_mean": 1.0, "r_median": 0.5, "n": 3}
    assert res["runs"]["b"] == {"t_mean": 10.0, "t_median": 10.0, "r_mean": 5.0, "r_median": 5.0, "n": 2}
    # unweighted over runs, not over poses
    assert res["mean"] == {"t_mean": 6.0, "t_median": 6.0, "r_mean": 3.0, "r_median": 2.75, "n": 5}
    assert M.summarize([], [])["t_mean"] is None


def test_mean_quaternion_sign_aligned():
    q = np.array([quat_z(10), quat_z(30)])
    q[1] *= -1  # same rotation, other hemisphere
    m = M.mean_quaternion(q)
    np.testing.assert_allclose(M.rotation_errors_deg(m[None], [quat_z(20)]), [0.0], atol=1e-9)
    with pytest.raises(ValueError, match="zero quaternion"):
        M.mean_quaternion([[0, 0, 0, 0]])


def test_constant_baseline():
    t_train = [[0, 0, 0], [2, 0, 0]]  # mean (1, 0, 0)
    q_train = [quat_z(0), quat_z(20)]  # mean rotation 10 deg about z
    t_gt = [[1, 3, 0], [4, 4, 0]]
    q_gt = [quat_z(10), quat_z(40)]
    base = M.constant_baseline(t_train, q_train, t_gt, q_gt, ["r", "r"])
    s = base["runs"]["r"]
    assert s["t_mean"] == pytest.approx(4.0)  # errors 3 and 5
    assert s["r_mean"] == pytest.approx(15.0)  # errors 0 and 30
    assert s["t_median"] == pytest.approx(4.0) and s["n"] == 2
    np.testing.assert_allclose(base["pose"]["t"], [1, 0, 0])


def test_nearest_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    p, ref = rng.normal(size=(700, 3)) * 50, rng.normal(size=(300, 3)) * 50
    expected = np.linalg.norm(p[:, None] - ref[None], axis=-1).min(axis=1)
    np.testing.assert_allclose(M.nearest_distance(p, ref, chunk=64), expected, rtol=1e-9, atol=1e-6)
    with pytest.raises(ValueError, match="empty"):
        M.nearest_distance(p, np.zeros((0, 3)))


def test_outlier_filter_table():
    t = np.array([0.5, 2.0, 4.0, 6.0, 8.0, 30.0])
    r = np.array([1.0, 1.0, 2.0, 2.0, 3.0, 9.0])
    rows = M.outlier_filter_table(t, r, t)
    assert [row["threshold"] for row in rows] == [None, 25, 10, 7, 5, 3, 1]
    assert rows[0]["remaining"] == 1.0 and rows[0]["t_mean"] == pytest.approx(t.mean())
    by = {row["threshold"]: row for row in rows}
    assert by[25]["n"] == 5 and by[25]["t_mean"] == pytest.approx(4.1) and by[25]["remaining"] == pytest.approx(5 / 6)
    assert by[5]["n"] == 3 and by[5]["r_mean"] == pytest.approx(4 / 3) and by[5]["t_median"] == pytest.approx(2.0)
    assert by[1]["n"] == 1 and by[1]["t_mean"] == 0.5
    # a criterion other than the error itself: the supplement's distance to the trajectory
    d = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 50.0])
    rows = M.outlier_filter_table(t, r, d, thresholds=(1.0,))
    assert rows[1]["n"] == 5 and rows[1]["t_mean"] == pytest.approx(4.1)
    md = M.outlier_markdown(rows)
    assert "| none |" in md and "83.3" in md
    empty = M.outlier_filter_table(t, r, np.full(6, 99.0), thresholds=(1.0,))
    assert empty[1]["n"] == 0 and empty[1]["t_mean"] is None and empty[1]["remaining"] == 0.0
    assert " - / - " in M.outlier_markdown(empty)


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        M.translation_errors([[1, 2]], [[1, 2]])
    with pytest.raises(ValueError, match="non-finite"):
        M.translation_errors([[np.nan, 0, 0]], [[0, 0, 0]])
    with pytest.raises(ValueError, match="differ in shape"):
        M.translation_errors([[0, 0, 0]], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(ValueError, match="thresholds"):
        M.outlier_filter_table([1.0], [1.0], [1.0], thresholds=(-1,))
    with pytest.raises(ValueError, match="runs"):
        M.per_run_metrics([1.0, 2.0], [1.0, 2.0], ["a"])


def test_metrics_markdown():
    res = M.per_run_metrics([1.0, 3.0], [2.0, 4.0], ["a", "b"])
    res["baseline"] = res["mean"]
    md = M.metrics_markdown(res)
    assert "| a | 1 | 1.00 | 1.00 | 2.00 | 2.00 |" in md
    assert "**mean over runs**" in md and "baseline" in md

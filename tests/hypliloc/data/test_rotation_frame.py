"""The rotation targets' reference frame: quaternion algebra, the heading-gap reference, and its path through
preprocessing, the dataset, checkpoints and evaluation."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hypliloc.data import poses as P
from hypliloc.data import preprocess as pp
from hypliloc.data.dataset import LidarPoseDataset, PoseStats
from hypliloc.evaluate import pose_errors

angles = st.floats(-np.pi, np.pi, allow_nan=False)


def random_rotations(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return P.quaternion_to_matrix(rng.normal(size=(n, 4)))


@given(st.integers(0, 2**31))
def test_quaternion_product_is_the_matrix_product(seed):
    a, b = np.random.default_rng(seed).normal(size=(2, 5, 4))
    a, b = P.canonical_quaternion(a), P.canonical_quaternion(b)
    np.testing.assert_allclose(P.quaternion_to_matrix(P.quaternion_multiply(a, b)),
                               P.quaternion_to_matrix(a) @ P.quaternion_to_matrix(b), atol=1e-12)
    np.testing.assert_allclose(P.quaternion_to_matrix(P.quaternion_conjugate(a)),
                               np.swapaxes(P.quaternion_to_matrix(a), -1, -2), atol=1e-12)


@given(st.integers(0, 2**31))
def test_target_and_rotation_invert_each_other(seed):
    R = random_rotations(seed, 6)
    ref = P.canonical_quaternion(np.random.default_rng(seed + 1).normal(size=4))
    u = P.rotation_target(R, ref)
    assert np.linalg.norm(u, axis=-1).max() <= np.pi / 2 + 1e-12
    np.testing.assert_allclose(P.quaternion_to_matrix(P.rotation_from_target(u, ref)), R, atol=1e-9)
    # relative to the identity it is the plain log-quaternion
    np.testing.assert_allclose(P.rotation_target(R, [1.0, 0, 0, 0]), P.qlog(P.matrix_to_quaternion(R)), atol=1e-12)


@settings(max_examples=200)
@given(st.lists(angles, min_size=1, max_size=40), angles, angles, angles, st.booleans())
def test_heading_gap_reference_keeps_every_heading_off_the_cut(headings, roll, pitch, yaw_tilt, z_down):
    """For poses ``Rz(psi_i) S`` sharing one tilt ``S`` (any roll / pitch, a z-down mount included), the target of
    every pose turns by at most ``pi - g / 2`` from the reference, ``g`` the largest gap between the headings: no
    training pose lies within ``g / 2`` of the half turn where the log-quaternion is cut."""
    psi = np.asarray(headings)
    S = P.rotation_from_rpy(roll + (np.pi if z_down else 0.0), pitch / 2, 0.0)
    R = P.rotation_from_rpy(0.0, 0.0, psi) @ S
    ref = P.heading_gap_reference(R)
    turn = 2 * np.linalg.norm(P.rotation_target(R, ref), axis=-1)  # each pose's rotation angle from the reference
    sorted_psi = np.sort(np.mod(psi, 2 * np.pi))
    gap = np.diff(np.concatenate([sorted_psi, sorted_psi[:1] + 2 * np.pi])).max()
    assert turn.max() <= np.pi - gap / 2 + 1e-6


def test_grid_headings_sit_a_quarter_turn_from_the_cut_instead_of_on_it():
    """A street grid's four headings: in the world frame the headings at 180 deg are on the cut (targets of length
    pi / 2 either sign); relative to the heading-gap reference every heading is at least 45 deg off it."""
    psi = np.radians([0.0, 90.0, 180.0, -90.0, 179.0, -179.0])
    R = P.rotation_from_rpy(0.0, 0.0, psi)
    world = np.linalg.norm(P.rotation_target(R, [1.0, 0, 0, 0]), axis=-1)
    assert world[2] == pytest.approx(np.pi / 2)
    turn = 2 * np.linalg.norm(P.rotation_target(R, P.heading_gap_reference(R)), axis=-1)
    assert np.degrees(turn).max() <= 180 - 44.0


def test_heading_gap_reference_rejects_bad_shapes_and_is_identity_when_empty():
    with pytest.raises(ValueError, match="rotations"):
        P.heading_gap_reference(np.eye(3))
    np.testing.assert_array_equal(P.heading_gap_reference(np.zeros((0, 3, 3))), [1.0, 0.0, 0.0, 0.0])


def _cache(root, rotation_frame):
    config = pp.PreprocessConfig(num_points=40, height=8, width=32, rotation_frame=rotation_frame)
    return pp.preprocess("sim", root, config=config, workers=1, progress=False)


def test_preprocessing_stores_the_reference_and_targets_relative_to_it(tmp_path, write):
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b")):
        write.oxford_run(tmp_path / run, rng, n_scans=5, n_points=150, t0=2_000_000_000 + k * 10_000_000)
    (tmp_path / "splits.json").write_text(json.dumps({"train": ["run-a"], "val": ["run-b"], "test": ["run-b"]}))
    gap = LidarPoseDataset(_cache(tmp_path, "heading_gap"), "train")
    world = LidarPoseDataset(_cache(tmp_path, "world"), "train")
    assert gap.cache_dir != world.cache_dir and gap.cache_key != world.cache_key
    stats = json.loads((gap.cache_dir / "stats.json").read_text())
    np.testing.assert_allclose(stats["rotation_ref"], P.heading_gap_reference(gap.poses[:, :3, :3]), atol=1e-12)
    assert json.loads((world.cache_dir / "stats.json").read_text())["rotation_ref"] == [1.0, 0.0, 0.0, 0.0]
    for ds in (gap, world):
        u = np.stack([ds[i]["q"].numpy() for i in range(len(ds))]).astype(np.float64)
        np.testing.assert_allclose(P.quaternion_to_matrix(ds.stats.rotation(u)), ds.poses[:, :3, :3], atol=1e-5)
    with pytest.raises(ValueError, match="rotation_frame"):
        pp.PreprocessConfig(rotation_frame="sensor")


def test_pose_stats_round_trip_through_a_checkpoint_and_old_checkpoints_read_as_identity():
    ref = P.canonical_quaternion([0.3, 0.1, -0.2, 0.9])
    stats = PoseStats(np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]), ref)
    back = PoseStats.of(stats.to_state())
    assert back.same_as(stats)
    old = PoseStats.of({"t_mean": [1.0, 2.0, 3.0], "t_std": [4.0, 5.0, 6.0]})
    np.testing.assert_array_equal(old.rotation_ref, [1.0, 0.0, 0.0, 0.0])
    assert not old.same_as(stats)
    with pytest.raises(ValueError, match="t_mean"):
        PoseStats.of({"mean": [0, 0, 0]})


def test_evaluation_maps_predictions_back_with_the_trained_reference():
    """A prediction equal to the target in the reference frame scores zero error only when evaluated with that
    reference: the checkpoint's statistics, not the world frame, turn predictions into world rotations."""
    R = random_rotations(3, 8)
    t = np.random.default_rng(4).normal(size=(8, 3))
    ref = P.canonical_quaternion([0.2, 0.0, 0.0, 1.0])
    stats = PoseStats(np.zeros(3), np.ones(3), ref)
    pred = {"t_pred": t, "u_pred": stats.rotation_target(R), "run": np.array(["a"] * 8)}
    truth = (t, P.matrix_to_quaternion(R))
    assert pose_errors(pred, stats, truth)["r_err"].max() < 1e-5
    world = PoseStats(np.zeros(3), np.ones(3))
    assert pose_errors(pred, world, truth)["r_err"].min() > 1.0

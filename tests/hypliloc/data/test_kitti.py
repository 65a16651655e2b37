"""The KITTI odometry dataset: a tiny root written in the real formats (interleaved ``.bin`` records, 12-number pose
lines, ``calib.txt`` with ``Tr:``, ``times.txt`` in seconds), its registry entry, the pose composition (eq. K2 of
``hypliloc.data.kitti``), ``hypliloc preprocess --dataset kitti`` and the errors for missing or malformed files."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hypliloc.cli import main
from hypliloc.data import kitti
from hypliloc.data import preprocess as pp
from hypliloc.data.poses import quaternion_to_matrix, rotation_from_rpy
from hypliloc.data.registry import DATASETS, RunPart, get_dataset

SMALL = pp.PreprocessConfig(num_points=16, height=8, width=32)

#: A Velodyne-to-camera-0 transform like the published ones: camera x = -Velodyne y, camera y = -Velodyne z,
#: camera z = Velodyne x, turned by a few milliradians, plus the mount's offset.
TR = np.eye(4)
TR[:3, :3] = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]) @ rotation_from_rpy(0.004, -0.007, 0.0005)
TR[:3, 3] = [-0.012, -0.054, -0.292]


def drive(n: int, turn: float = 0.3) -> np.ndarray:
    """Velodyne world poses ``(n, 4, 4)`` of a car on flat ground (z up) from ``I``: 1 m forward, then a turn by
    ``turn`` radians (left when positive), at every scan."""
    T = np.tile(np.eye(4), (n, 1, 1))
    heading = turn * np.arange(n)
    T[:, :3, :3] = rotation_from_rpy(0.0, 0.0, heading)
    T[:, 0, 3] = np.cumsum(np.r_[0.0, np.cos(heading[:-1])])
    T[:, 1, 3] = np.cumsum(np.r_[0.0, np.sin(heading[:-1])])
    return T


def line12(T) -> str:
    """A pose line as the published files write it: the 3x4 block row by row, 12 numbers in %e notation."""
    return " ".join(f"{v:.12e}" for v in np.asarray(T)[:3].reshape(-1))


def write_sequence(root, seq: str, velodyne_world: np.ndarray, rng, n_points: int = 120, dt: float = 0.1036):
    """``sequences/<seq>/{velodyne/NNNNNN.bin, times.txt, calib.txt}`` and ``poses/<seq>.txt`` for the Velodyne
    poses ``velodyne_world`` (camera-0 poses ``C_i = Tr T_i Tr^-1``, the inverse of eq. K2)."""
    seq_dir = root / "sequences" / seq
    (seq_dir / "velodyne").mkdir(parents=True)
    (root / "poses").mkdir(exist_ok=True)
    for i in range(len(velodyne_world)):
        az = rng.uniform(0, 2 * np.pi, n_points)
        r = rng.uniform(3, 40, n_points)
        points = np.stack([r * np.cos(az), r * np.sin(az), rng.uniform(-1.7, 2, n_points), rng.uniform(0, 1, n_points)])
        points.T.astype("<f4").tofile(seq_dir / "velodyne" / f"{i:06d}.bin")  # interleaved x, y, z, r records
    (seq_dir / "times.txt").write_text("".join(f"{i * dt:.6e}\n" for i in range(len(velodyne_world))))
    projection = "7.188560e+02 0.000000e+00 6.071928e+02 0.000000e+00 0.000000e+00 7.188560e+02 1.852157e+02 " \
                 "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00"
    (seq_dir / "calib.txt").write_text("".join(f"P{k}: {projection}\n" for k in range(4)) + f"Tr: {line12(TR)}\n")
    camera = TR @ velodyne_world @ np.linalg.inv(TR)
    (root / "poses" / f"{seq}.txt").write_text("".join(line12(C) + "\n" for C in camera))


@pytest.fixture
def kitti_root(tmp_path):
    """A ``dataset/`` root with sequences 00 (10 scans) and 01 (4 scans) and a splits.json using both entry kinds."""
    root = tmp_path / "dataset"
    rng = np.random.default_rng(0)
    write_sequence(root, "00", drive(10), rng)
    write_sequence(root, "01", drive(4, turn=-0.2), rng)
    (root / "splits.json").write_text(json.dumps({
        "train": [{"run": "00", "scans": [0, 7]}], "val": [{"run": "00", "scans": [7, 10]}], "test": ["01"],
    }))
    return root


def test_velodyne_readers_records_poses_and_calib(tmp_path):
    pts = np.array([[1, 2, 3, 0.5], [4, 5, 6, 0.25]], dtype=np.float32)
    p = tmp_path / "000000.bin"
    pts.tofile(p)  # interleaved x, y, z, r records
    np.testing.assert_array_equal(kitti.read_velodyne_bin(p), pts)
    p.write_bytes(p.read_bytes()[:20])
    with pytest.raises(ValueError, match=r"000000\.bin: truncated"):
        kitti.read_velodyne_bin(p)
    poses = tmp_path / "00.txt"
    poses.write_text("1 0 0 1 0 1 0 2 0 0 1 3\n0 -1 0 0 1 0 0 0 0 0 1 5\n")
    T = kitti.read_poses(poses)
    assert T.shape == (2, 4, 4)
    np.testing.assert_array_equal(T[0, :3, 3], [1, 2, 3])
    np.testing.assert_array_equal(T[1, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(T[:, 3], [[0, 0, 0, 1]] * 2)
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: " + " ".join(["0"] * 12) + "\nTr: 0 -1 0 0 0 0 -1 0 1 0 0 -0.1\n")
    np.testing.assert_array_equal(kitti.read_calib(calib)["Tr"][:3, 3], [0, 0, -0.1])
    times = tmp_path / "times.txt"
    times.write_text("0.000000e+00\n1.036594e-01\n2.072694e-01\n")
    np.testing.assert_array_equal(kitti.read_times(times), [0, 103659, 207269])  # microseconds


@pytest.mark.parametrize("reader, name, text, needle", [
    (kitti.read_poses, "00.txt", "1 0 0 1 0 1 0 2 0 0 1 3\n1 0 0 1 0 1 0 2 0 0 1\n",
     r"00\.txt: line 2: expected 12 columns, got 11"),
    (kitti.read_poses, "00.txt", "1 0 0 1 0 1 0 2 0 0 1 nan\n", r"00\.txt: non-finite"),
    (kitti.read_calib, "calib.txt", "P0: " + " ".join(["0"] * 12) + "\n", r"calib\.txt: no 'Tr'"),
    (kitti.read_calib, "calib.txt", "Tr: 2 0 0 0 0 1 0 0 0 0 1 0\n",  # a scaling, not a rotation
     r"calib\.txt: 'Tr' is not a rigid transform"),
    (kitti.read_calib, "calib.txt", "Tr 0 -1 0 0 0 0 -1 0 1 0 0 -0.1\n",
     r"calib\.txt: line 1: expected '<key>: <12 numbers>'"),
    (kitti.read_times, "times.txt", "0.000000e+00\n2.072694e-01\n1.036594e-01\n",
     r"times\.txt: times must increase: data row 3"),
    (kitti.read_times, "times.txt", "0.0 1.0\n", r"times\.txt: line 1: expected 1 columns, got 2"),
])
def test_malformed_file_is_named(tmp_path, reader, name, text, needle):
    (tmp_path / name).write_text(text)
    with pytest.raises(ValueError, match=needle):
        reader(tmp_path / name)


rigid = st.tuples(
    st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
    st.lists(st.floats(-50, 50), min_size=3, max_size=3),
)


def as_matrix(spec) -> np.ndarray:
    q, t = spec
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(np.asarray(q) / np.linalg.norm(q))
    T[:3, 3] = t
    return T


@settings(max_examples=60, deadline=None)
@given(tr=rigid, cams=st.lists(rigid, min_size=1, max_size=4), point=st.lists(st.floats(-30, 30), min_size=3,
                                                                            max_size=3))
def test_velodyne_poses_place_a_static_point_where_every_scan_sees_it(tr, cams, point):
    """A fixed point of the world, seen from each scan in Velodyne coordinates (``x_velo = Tr^-1 C_i^-1 X`` for
    camera-0 poses ``C_i`` and the point ``X`` in the camera-0-at-scan-0 frame), is mapped by every pose of eq. K2
    onto one point: ``X`` in the Velodyne frame at scan 0, ``Tr^-1 X``."""
    Tr, C = as_matrix(tr), np.stack([as_matrix(c) for c in cams])
    X = np.r_[point, 1.0]
    seen = np.linalg.inv(Tr) @ np.linalg.inv(C) @ X  # (M, 4): the point in each scan's Velodyne frame
    T = kitti.velodyne_poses(C, Tr)
    np.testing.assert_allclose(np.einsum("mij,mj->mi", T, seen), np.broadcast_to(np.linalg.inv(Tr) @ X, seen.shape),
                               atol=1e-8)
    np.testing.assert_allclose(T[:, 3], np.broadcast_to([0, 0, 0, 1], (len(C), 4)), atol=1e-12)


def test_sequence_track_recovers_the_velodyne_drive_in_a_z_up_world(kitti_root):
    """Poses written as camera-0 poses come back as the Velodyne's, in its frame at scan 0: a drive on flat ground
    stays on the ground (z = 0) and turns about the world's z axis."""
    track = kitti.sequence_track(kitti_root, "00")
    np.testing.assert_array_equal(track.frames, np.arange(10))
    np.testing.assert_array_equal(track.timestamps, np.round(np.arange(10) * 0.1036 * 1e6).astype(np.int64))
    assert [p.name for p in track.paths[:2]] == ["000000.bin", "000001.bin"]
    np.testing.assert_allclose(track.poses, drive(10), atol=1e-9)
    np.testing.assert_allclose(track.poses[:, 2, 3], 0.0, atol=1e-9)
    np.testing.assert_allclose(track.poses[:, :3, 2], np.broadcast_to([0, 0, 1], (10, 3)), atol=1e-9)
    assert track.errors == []


def test_registry_entry_and_splits(kitti_root):
    spec = get_dataset("kitti")
    assert DATASETS["kitti"] is spec
    assert (spec.sensor.fov_up_deg, spec.sensor.fov_down_deg, spec.sensor.max_range, spec.sensor.z_up) == (
        2.0, -24.8, 120.0, True)
    assert spec.runs == tuple(f"{i:02d}" for i in range(11)) and spec.normalise_translation
    splits = spec.splits(kitti_root)
    assert splits == {
        "train": (RunPart("00", scans=(0, 7)),), "val": (RunPart("00", scans=(7, 10)),), "test": (RunPart("01"),),
    }
    index = spec.index(kitti_root, "00")
    np.testing.assert_array_equal(splits["val"][0].rows(index), [7, 8, 9])
    np.testing.assert_array_equal(splits["test"][0].rows(spec.index(kitti_root, "01")), [0, 1, 2, 3])
    with pytest.raises(ValueError, match=r"run '00': scans \[20, 30\) hold none of its indexed scans \(frames 0 .. 9\)"):
        RunPart("00", scans=(20, 30)).rows(index)


def test_splits_json_missing_or_malformed(kitti_root):
    spec = get_dataset("kitti")
    (kitti_root / "splits.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"dataset/splits\.json: no such file \(KITTI has no published "
                                                 r"pose-regression split: write one, e\.g\. \{\"train\": \[\"00\""):
        spec.splits(kitti_root)
    for text, needle in [
        ('{"train": ["00"], "test": ["01"]}', r"splits\.json: expected \{'train'"),
        ('{"train": ["11"], "val": [], "test": ["01"]}', r"splits\.json: 'train' names run '11', not one of this "
                                                          r"dataset's runs \['00', "),
        ('{"train": [{"run": "00", "scans": [5, 5]}], "val": [], "test": []}',
         r"splits\.json: 'train' entry .*'scans' must be \[first, stop\] with 0 <= first < stop"),
        ('{"train": [{"run": "00", "frames": [0, 5]}], "val": [], "test": []}', r"splits\.json: 'train' entry .* is "
                                                                                r"not a run name"),
        ('{"train": [0], "val": [], "test": []}', r"splits\.json: 'train' entry 0 is not a run name"),
        ('{"train": ', r"splits\.json: not valid JSON"),
    ]:
        (kitti_root / "splits.json").write_text(text)
        with pytest.raises(ValueError, match=needle):
            spec.splits(kitti_root)


def test_root_must_be_the_dataset_folder(kitti_root):
    spec = get_dataset("kitti")
    with pytest.raises(FileNotFoundError, match=rf"sequences: no such folder; {kitti_root}.* holds one: pass --root "
                                                rf"{kitti_root}"):
        spec.splits(kitti_root.parent)
    (kitti_root / "poses").rename(kitti_root / "poses-elsewhere")
    with pytest.raises(FileNotFoundError, match=r"dataset/poses: no such folder: unpack the ground-truth poses"):
        spec.splits(kitti_root)


def test_missing_and_malformed_sequence_files_are_named(kitti_root):
    seq = kitti_root / "sequences" / "00"
    (seq / "times.txt").rename(seq / "times.bak")
    with pytest.raises(FileNotFoundError, match=r"00/times\.txt: no such file"):
        kitti.sequence_track(kitti_root, "00")
    (seq / "times.bak").rename(seq / "times.txt")
    with pytest.raises(FileNotFoundError, match=r"sequences/03: no such sequence folder"):
        kitti.sequence_track(kitti_root, "03")
    poses = kitti_root / "poses" / "00.txt"
    good = poses.read_text()
    poses.write_text("".join(good.splitlines(keepends=True)[:9]))
    with pytest.raises(ValueError, match=r"poses/00\.txt: 9 poses, but .*00/times\.txt lists 10 scans"):
        kitti.sequence_track(kitti_root, "00")
    poses.write_text(good.replace("\n", " 1\n", 1))
    with pytest.raises(ValueError, match=r"poses/00\.txt: line 1: expected 12 columns, got 13"):
        kitti.sequence_track(kitti_root, "00")
    poses.unlink()
    with pytest.raises(FileNotFoundError, match=r"poses/00\.txt: no such file"):
        kitti.sequence_track(kitti_root, "00")
    poses.write_text(good)
    (seq / "calib.txt").write_text((seq / "calib.txt").read_text().replace("Tr:", "Tx:"))
    with pytest.raises(ValueError, match=r"00/calib\.txt: no 'Tr' line"):
        kitti.sequence_track(kitti_root, "00")
    (seq / "calib.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"00/calib\.txt: no such file"):
        kitti.sequence_track(kitti_root, "00")
    write_sequence(kitti_root, "05", drive(3), np.random.default_rng(1))
    (kitti_root / "sequences" / "05" / "velodyne" / "000007.bin").write_bytes(b"\0" * 16)
    with pytest.raises(ValueError, match=r"05/velodyne: scan 000007\.bin is numbered past the 3 scans"):
        kitti.sequence_track(kitti_root, "05")


def test_preprocess_kitti(kitti_root):
    cache = pp.preprocess("kitti", kitti_root, config=SMALL, workers=1, progress=False)
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 7, "val": 3, "test": 4}
    assert manifest["runs"] == ["00", "01"] and manifest["sensor"]["name"] == "HDL-64E (KITTI, z up)"
    with np.load(cache / "val.npz") as val, np.load(cache / "test.npz") as test:
        np.testing.assert_allclose(val["pose"], drive(10)[7:], atol=1e-9)
        np.testing.assert_array_equal(val["timestamp"], np.round(np.arange(7, 10) * 0.1036 * 1e6))
        np.testing.assert_allclose(test["pose"], drive(4, turn=-0.2), atol=1e-9)
    with np.load(cache / "00" / "0.npz") as scan:
        assert scan["points"].shape == (16, 3) and scan["sph"].shape == (8, 32)


def test_preprocess_kitti_from_the_command_line(kitti_root, capsys):
    assert main(["preprocess", "--dataset", "kitti", "--root", str(kitti_root), "--num-points", "16", "--height", "8",
                 "--width", "32", "--workers", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "kitti: cached in" in out and "train 7, val 3, test 4 scans" in out
    (kitti_root / "splits.json").unlink()
    rc = main(["preprocess", "--dataset", "kitti", "--root", str(kitti_root), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "splits.json: no such file (KITTI has no published pose-regression split" in err


def test_missing_scan_is_named_and_skip_bad_keeps_frame_numbers(kitti_root):
    (kitti_root / "sequences" / "00" / "velodyne" / "000003.bin").unlink()
    with pytest.raises(FileNotFoundError, match=r"00/velodyne: 1 of the 10 scans listed in times\.txt are missing "
                                                r"\(first: 000003\.bin\)"):
        pp.preprocess("kitti", kitti_root, config=SMALL, workers=1, progress=False)
    cache = pp.preprocess("kitti", kitti_root, config=SMALL, workers=1, progress=False, skip_bad=True)
    manifest = json.loads((cache / "manifest.json").read_text())
    # the train range [0, 7) is still frames 0-6 without 3; val keeps frames 7-9
    assert manifest["splits"] == {"train": 6, "val": 3, "test": 4}
    assert any("000003.bin" in item["reason"] for item in manifest["skipped"])
    with np.load(cache / "val.npz") as val:
        np.testing.assert_allclose(val["pose"], drive(10)[7:], atol=1e-9)


def test_truncated_scan_is_named(kitti_root):
    scan = kitti_root / "sequences" / "01" / "velodyne" / "000002.bin"
    scan.write_bytes(scan.read_bytes()[:-5])
    with pytest.raises(ValueError, match=r"01/velodyne/000002\.bin: truncated"):
        pp.preprocess("kitti", kitti_root, config=SMALL, workers=1, progress=False)

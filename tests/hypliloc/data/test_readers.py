"""vReLoc and NCLT readers on small files written in their layouts (KITTI's: test_kitti.py)."""

import struct

import numpy as np
import pytest

from hypliloc.data import nclt, vreloc


def test_vreloc_scan_pose_and_frames(tmp_path, write):
    seq = tmp_path / "seq-03"
    pts = np.array([[1, 2, 3, 4], [5, 6, 7, 8]], dtype=np.float32)
    write.planar_bin(seq / "frame-000002.bin", pts)
    write.planar_bin(seq / "frame-000010.bin", pts)
    (seq / "frame-000002.color.png").write_bytes(b"")
    np.testing.assert_array_equal(vreloc.read_scan(seq / "frame-000002.bin"), pts)
    frames, paths = vreloc.list_frames(seq)
    np.testing.assert_array_equal(frames, [2, 10])
    assert [p.name for p in paths] == ["frame-000002.bin", "frame-000010.bin"]
    pose = vreloc.pose_path(paths[0])
    assert pose.name == "frame-000002.pose.txt"
    pose.write_text("0,-1,0,1.5\n1,0,0,-2.0\n0,0,1,0.25\n0,0,0,1\n")
    T = vreloc.read_pose(pose)
    np.testing.assert_array_equal(T, [[0, -1, 0, 1.5], [1, 0, 0, -2], [0, 0, 1, 0.25], [0, 0, 0, 1]])


def test_vreloc_bad_pose(tmp_path):
    p = tmp_path / "frame-000001.pose.txt"
    p.write_text("1,0,0,0\n0,1,0,0\n0,0,1,0\n")
    with pytest.raises(ValueError, match=r"pose\.txt: expected 16 numbers .* got 12"):
        vreloc.read_pose(p)
    p.write_text("1,0,0,0\n0,1,0,0\n0,0,1,0\n0,0,1,1\n")
    with pytest.raises(ValueError, match="last row"):
        vreloc.read_pose(p)
    p.write_text("1,0,0,0\n0,1,0,0\n0,0,1,0\n0,0,0,one\n")
    with pytest.raises(ValueError, match="not a number"):
        vreloc.read_pose(p)
    with pytest.raises(FileNotFoundError, match="frame-000009"):
        vreloc.read_pose(tmp_path / "frame-000009.pose.txt")
    with pytest.raises(ValueError, match="no frame"):
        vreloc.list_frames(tmp_path)


def test_nclt_velodyne_sync_golden(tmp_path):
    p = tmp_path / "velodyne_sync" / "1326031000000000.bin"
    p.parent.mkdir()
    # raw 20000 -> 0 m, 20200 -> 1 m, 19800 -> -1 m, 0 -> -100 m.
    p.write_bytes(struct.pack("<HHHBB", 20000, 20200, 19800, 17, 3) + struct.pack("<HHHBB", 0, 40000, 20001, 255, 31))
    out = nclt.read_velodyne_sync(p)
    assert out.dtype == np.float32 and out.shape == (2, 4)
    np.testing.assert_allclose(out, [[0, 1, -1, 17], [-100, 100, 0.005, 255]], atol=1e-5)
    p.write_bytes(p.read_bytes()[:-3])
    with pytest.raises(ValueError, match=r"1326031000000000\.bin: truncated"):
        nclt.read_velodyne_sync(p)
    ts, paths = nclt.list_scans(tmp_path)
    np.testing.assert_array_equal(ts, [1326031000000000])


def test_nclt_groundtruth(tmp_path):
    p = tmp_path / "groundtruth_2012-01-22.csv"
    p.write_text("100,1,2,3,0,0,0\n150,nan,nan,nan,nan,nan,nan\n200,3,2,1,0,0,1.5707963267948966\n")
    t, T, dropped = nclt.read_groundtruth(p)
    np.testing.assert_array_equal(t, [100, 200])
    assert dropped == 1
    np.testing.assert_allclose(T[1, :3, 3], [3, 2, 1])
    np.testing.assert_allclose(T[1, :3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert nclt.groundtruth_path(tmp_path / "2012-01-22").name == "groundtruth_2012-01-22.csv"
    p.write_text("100,1,2,3,0,0,0\n150,1,2,3,0,0\n")
    with pytest.raises(ValueError, match="line 2: expected 7 columns, got 6"):
        nclt.read_groundtruth(p)

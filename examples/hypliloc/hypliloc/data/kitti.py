"""KITTI odometry readers (Velodyne HDL-64E on a car; GPS/INS ground truth published for sequences 00-10).

The root is the ``dataset/`` folder that the odometry benchmark's downloads unpack into: the scans
(``data_odometry_velodyne.zip``), the calibration and times (``data_odometry_calib.zip``) and the poses
(``data_odometry_poses.zip``) each hold a ``dataset/`` folder, and unpacked into one place they make::

    sequences/XX/velodyne/NNNNNN.bin   float32 records (N, 4), interleaved: x, y, z, reflectance (motion-compensated)
    sequences/XX/times.txt             one line per scan: seconds since the sequence's first scan
    sequences/XX/calib.txt             lines '<key>: <12 numbers>': P0 .. P3 (camera projections) and Tr
    poses/XX.txt                       one line per scan: 12 numbers, the row-major 3x4 pose of camera 0

Scan ``i`` of a sequence (its frame number) is line ``i`` (from 0) of ``times.txt`` and of ``poses/XX.txt`` and
the file ``velodyne/{i:06d}.bin``. The Velodyne frame has x forward, y left, z up.

Poses. Line ``i`` of ``poses/XX.txt`` is ``C_i``, camera 0's pose at scan ``i`` in the frame of camera 0 at scan 0
(x right, y down, z forward): it maps camera-``i`` coordinates to camera-0-at-scan-0 coordinates. ``Tr`` maps
Velodyne coordinates to camera 0 (``x_cam = Tr x_velo``, the same rigid mount at every scan). So the Velodyne's pose
in that camera world is ``C_i Tr`` (eq. K1), and in the Velodyne frame of scan 0 it is

    T_i = Tr^-1 C_i Tr                                                                                  (K2)

which is what :func:`velodyne_poses` returns: a fixed change of world frame of eq. K1 (``T_0 = I`` when ``C_0 = I``,
as in the published files) that puts the world's z axis up, as the heading-gap rotation reference
(:func:`hypliloc.data.poses.heading_gap_reference` reads headings about world z) and the map plots expect.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .scanio import parse_number_rows, read_records, read_text_lines, require_finite

__all__ = [
    "SEQUENCES",
    "read_velodyne_bin",
    "read_poses",
    "read_calib",
    "read_times",
    "velodyne_poses",
    "check_root",
    "sequence_track",
    "SequenceTrack",
]

#: The sequences whose ground-truth poses are published (11-21 are the benchmark's hidden test sequences).
SEQUENCES = tuple(f"{i:02d}" for i in range(11))

_SCAN = re.compile(r"^(\d{6})\.bin$")


def read_velodyne_bin(path) -> np.ndarray:
    """``velodyne/NNNNNN.bin`` -> ``(N, 4)`` float32 (x, y, z, reflectance), interleaved records of 16 bytes."""
    rec = read_records(path, np.dtype(("<f4", (4,))))
    return require_finite(path, rec.reshape(-1, 4))


def _homogeneous(rows: np.ndarray) -> np.ndarray:
    """``(M, 12)`` row-major 3x4 matrices -> ``(M, 4, 4)`` with the last row ``0 0 0 1``."""
    T = np.zeros((len(rows), 4, 4))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    return T


def read_poses(path) -> np.ndarray:
    """``poses/XX.txt`` -> ``(M, 4, 4)`` float64 camera-0 poses ``C_i``, one per line (12 numbers, row-major 3x4)."""
    rows = parse_number_rows(path, read_text_lines(path), 12)
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: non-finite pose value in data row {int(np.flatnonzero(bad)[0]) + 1}")
    return _homogeneous(rows)


def read_calib(path) -> dict[str, np.ndarray]:
    """``calib.txt`` -> ``{key: (4, 4)}`` for each ``<key>: <12 numbers>`` line (``P0`` .. ``P3``, ``Tr``).

    ``Tr`` must be there and be rigid: its 3x3 block a rotation (orthonormal to 1e-3, determinant +1), since every
    pose is composed with it (eq. K2).
    """
    out = {}
    for n, line in enumerate(read_text_lines(path), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise ValueError(f"{path}: line {n}: expected '<key>: <12 numbers>', got {line.strip()!r}")
        out[key.strip()] = _homogeneous(parse_number_rows(path, [rest], 12, first_line=n))[0]
    if "Tr" not in out:
        raise ValueError(f"{path}: no 'Tr' line (the Velodyne-to-camera-0 transform)")
    R = out["Tr"][:3, :3]
    if not np.isfinite(R).all() or not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise ValueError(f"{path}: 'Tr' is not a rigid transform (its 3x3 block is not a rotation): {R.tolist()}")
    return out


def read_times(path) -> np.ndarray:
    """``times.txt`` -> ``(M,)`` int64 microseconds, ``round(1e6 s)`` of each line's seconds, strictly increasing.

    The microseconds are the scans' timestamps (the cache names a scan ``<ts>.npz``); times out of order or
    repeated are an error naming the two lines.
    """
    seconds = parse_number_rows(path, read_text_lines(path), 1)[:, 0]
    if not np.isfinite(seconds).all():
        raise ValueError(f"{path}: non-finite time in data row {int(np.flatnonzero(~np.isfinite(seconds))[0]) + 1}")
    micro = np.round(seconds * 1e6).astype(np.int64)
    bad = np.flatnonzero(np.diff(micro) <= 0)
    if len(bad):
        k = int(bad[0]) + 1
        raise ValueError(
            f"{path}: times must increase: data row {k + 1} ({seconds[k]!r} s) follows row {k} ({seconds[k - 1]!r} s)"
        )
    return micro


def velodyne_poses(camera_poses, Tr) -> np.ndarray:
    """Eq. K2: ``Tr^-1 C_i Tr`` ``(M, 4, 4)``, the Velodyne's poses in its frame at scan 0, of camera-0 poses
    ``C_i: (M, 4, 4)`` and the Velodyne-to-camera-0 transform ``Tr: (4, 4)``."""
    Tr = np.asarray(Tr, dtype=np.float64)
    return np.linalg.inv(Tr) @ np.asarray(camera_poses, dtype=np.float64) @ Tr


def check_root(root) -> Path:
    """``root`` as a ``Path`` when it holds ``sequences/`` and ``poses/``; ``FileNotFoundError`` saying what to
    unpack (or which folder to pass instead) otherwise."""
    root = Path(root)
    if not (root / "sequences").is_dir():
        hint = (
            f"; {root / 'dataset'} holds one: pass --root {root / 'dataset'}"
            if (root / "dataset" / "sequences").is_dir()
            else ": the KITTI root is the odometry benchmark's dataset/ folder, holding sequences/ and poses/"
        )
        raise FileNotFoundError(f"{root / 'sequences'}: no such folder{hint}")
    if not (root / "poses").is_dir():
        raise FileNotFoundError(
            f"{root / 'poses'}: no such folder: unpack the ground-truth poses (data_odometry_poses.zip) into the same "
            f"folder as the scans, so that {root} holds sequences/ and poses/"
        )
    return root


@dataclass
class SequenceTrack:
    """The scans of one sequence that are present: ``frames (M,)`` int64 frame numbers, ``timestamps (M,)`` int64
    microseconds (``times.txt``), scan ``paths``, Velodyne world ``poses (M, 4, 4)`` float64 (eq. K2), and
    ``errors``: one ``FileNotFoundError`` when scans listed in ``times.txt`` are absent (left out)."""

    frames: np.ndarray
    timestamps: np.ndarray
    paths: list[Path]
    poses: np.ndarray
    errors: list[Exception] = field(default_factory=list)


def sequence_track(root, sequence: str) -> SequenceTrack:
    """Frames, times, scan paths and Velodyne poses (eq. K2) of ``<root>/sequences/<sequence>``.

    ``times.txt`` lists the scans; ``poses/<sequence>.txt`` must have one line per scan, and ``velodyne/`` no scan
    numbered past them (either means the files are not of the same sequence). Scans listed but absent are left
    out and reported in ``errors``.
    """
    root = check_root(root)
    seq_dir = root / "sequences" / sequence
    if not seq_dir.is_dir():
        raise FileNotFoundError(f"{seq_dir}: no such sequence folder")
    times_path, poses_path = seq_dir / "times.txt", root / "poses" / f"{sequence}.txt"
    stamps = read_times(times_path)
    camera = read_poses(poses_path)
    if len(camera) != len(stamps):
        raise ValueError(
            f"{poses_path}: {len(camera)} poses, but {times_path} lists {len(stamps)} scans (one pose per scan)"
        )
    Tr = read_calib(seq_dir / "calib.txt")["Tr"]
    scan_dir = seq_dir / "velodyne"
    if not scan_dir.is_dir():
        raise FileNotFoundError(f"{scan_dir}: no such folder (the scans: unpack data_odometry_velodyne.zip here)")
    present = {int(m.group(1)) for m in map(_SCAN.match, (p.name for p in scan_dir.iterdir())) if m}
    beyond = sorted(f for f in present if f >= len(stamps))
    if beyond:
        raise ValueError(
            f"{scan_dir}: scan {beyond[0]:06d}.bin is numbered past the {len(stamps)} scans of {times_path} "
            f"({len(beyond)} such scans): the scans and times.txt are not of the same sequence"
        )
    frames = np.array(sorted(present), dtype=np.int64)
    errors: list[Exception] = []
    if len(frames) < len(stamps):
        missing = sorted(set(range(len(stamps))) - present)
        errors.append(FileNotFoundError(
            f"{scan_dir}: {len(missing)} of the {len(stamps)} scans listed in times.txt are missing "
            f"(first: {missing[0]:06d}.bin)"
        ))
    if not len(frames):
        raise errors[0]
    return SequenceTrack(
        frames,
        stamps[frames],
        [scan_dir / f"{f:06d}.bin" for f in frames],
        velodyne_poses(camera[frames], Tr),
        errors,
    )

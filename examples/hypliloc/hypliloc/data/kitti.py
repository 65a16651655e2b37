"""KITTI odometry readers.

``velodyne/NNNNNN.bin``: float32 records interleaved ``(N, 4)`` (x, y, z, reflectance), motion-compensated.
``poses/XX.txt``: one line per scan, 12 numbers = the row-major 3x4 pose of camera 0.
``calib.txt``: lines ``<key>: <12 numbers>``; ``Tr`` maps Velodyne coordinates to camera 0, so the Velodyne's pose
in the camera-0 world is ``poses[i] @ Tr``.
"""

from __future__ import annotations

import numpy as np

from .scanio import parse_number_rows, read_records, read_text_lines, require_finite

__all__ = ["read_velodyne_bin", "read_poses", "read_calib"]


def read_velodyne_bin(path) -> np.ndarray:
    """``velodyne/NNNNNN.bin`` -> ``(N, 4)`` float32 (x, y, z, reflectance), interleaved records of 16 bytes."""
    rec = read_records(path, np.dtype(("<f4", (4,))))
    return require_finite(path, rec.reshape(-1, 4))


def _homogeneous(rows: np.ndarray) -> np.ndarray:
    T = np.zeros((len(rows), 4, 4))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    return T


def read_poses(path) -> np.ndarray:
    """``poses/XX.txt`` -> ``(M, 4, 4)`` float64, one pose per line (12 numbers, row-major 3x4)."""
    rows = parse_number_rows(path, read_text_lines(path), 12)
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: non-finite pose value in data row {int(np.flatnonzero(bad)[0]) + 1}")
    return _homogeneous(rows)


def read_calib(path) -> dict[str, np.ndarray]:
    """``calib.txt`` -> ``{key: (4, 4)}`` for each ``<key>: <12 numbers>`` line (``P0`` .. ``P3``, ``Tr``)."""
    out = {}
    for n, line in enumerate(read_text_lines(path), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise ValueError(f"{path}: line {n}: expected '<key>: <12 numbers>', got {line.strip()!r}")
        out[key.strip()] = _homogeneous(parse_number_rows(path, [rest], 12, first_line=n))[0]
    if "Tr" not in out:
        raise ValueError(f"{path}: no 'Tr' line (Velodyne to camera 0)")
    return out

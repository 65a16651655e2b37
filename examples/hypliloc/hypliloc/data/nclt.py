"""NCLT readers (University of Michigan North Campus, Velodyne HDL-32E on a Segway).

Session layout used here (as later LiDAR-localisation work arranges the download)::

    <date>/velodyne_sync/<utime>.bin    8-byte records '<HHHBB': x, y, z (uint16), intensity, laser id
    <date>/groundtruth_<date>.csv       utime, x, y, z, roll, pitch, heading (about 100 Hz; no header)

Coordinates are ``raw * 0.005 - 100`` metres. Ground truth is the body pose ``R = Rz(heading) Ry(pitch) Rx(roll)``;
rows holding NaN (gaps of the published solution) are dropped and counted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .poses import se3_from_xyzrpy
from .scanio import parse_number_rows, read_records, read_text_lines

__all__ = ["read_velodyne_sync", "read_groundtruth", "list_scans", "groundtruth_path"]

#: One point of a velodyne_sync file.
RECORD = np.dtype([("x", "<u2"), ("y", "<u2"), ("z", "<u2"), ("intensity", "u1"), ("laser", "u1")])
SCALE = 0.005
OFFSET = -100.0


def read_velodyne_sync(path) -> np.ndarray:
    """``velodyne_sync/<utime>.bin`` -> ``(N, 4)`` float32: x, y, z in metres (``raw * 0.005 - 100``), intensity."""
    rec = read_records(path, RECORD)
    out = np.empty((len(rec), 4), dtype=np.float32)
    for i, name in enumerate(("x", "y", "z")):
        out[:, i] = rec[name] * SCALE + OFFSET
    out[:, 3] = rec["intensity"]
    return out


def read_groundtruth(path) -> tuple[np.ndarray, np.ndarray, int]:
    """``groundtruth_<date>.csv`` -> ``(utime (M,) int64, poses (M, 4, 4) float64, dropped)``.

    ``dropped`` counts rows with a NaN value; the remaining times must increase strictly.
    """
    rows = parse_number_rows(path, read_text_lines(path), 7, sep=",")
    keep = np.isfinite(rows).all(axis=1)
    rows = rows[keep]
    if len(rows) < 2:
        raise ValueError(f"{path}: fewer than two finite ground-truth rows")
    utime = rows[:, 0].astype(np.int64)
    if np.any(np.diff(utime) <= 0):
        i = int(np.flatnonzero(np.diff(utime) <= 0)[0]) + 1
        raise ValueError(f"{path}: times must increase; {utime[i]} follows {utime[i - 1]}")
    return utime, se3_from_xyzrpy(*rows[:, 1:].T), int((~keep).sum())


def groundtruth_path(session_dir) -> Path:
    session_dir = Path(session_dir)
    return session_dir / f"groundtruth_{session_dir.name}.csv"


def list_scans(session_dir) -> tuple[np.ndarray, list[Path]]:
    """Scan times ``(M,)`` int64 and paths of ``<session>/velodyne_sync/*.bin``, in time order."""
    scan_dir = Path(session_dir) / "velodyne_sync"
    if not scan_dir.is_dir():
        raise FileNotFoundError(f"{scan_dir}: no such directory")
    scans = []
    for p in scan_dir.glob("*.bin"):
        if not p.stem.isdigit():
            raise ValueError(f"{p}: scan name is not a microsecond timestamp")
        scans.append((int(p.stem), p))
    if not scans:
        raise ValueError(f"{scan_dir}: no scans")
    scans.sort()
    return np.array([t for t, _ in scans], dtype=np.int64), [p for _, p in scans]

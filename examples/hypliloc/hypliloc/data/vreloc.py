"""vReLoc readers (indoor, Velodyne HDL-32E on a Turtlebot, Vicon ground truth).

Sequence layout: ``seq-XX/frame-XXXXXX.bin`` (planar float32 ``(4, N)``: x, y, z, intensity; z up) and
``seq-XX/frame-XXXXXX.pose.txt`` (the sensor's 4x4 world pose, row-major, comma-separated), plus colour and depth
PNGs that hypliloc does not read.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .scanio import read_planar_float32, read_text_lines

__all__ = ["read_scan", "read_pose", "list_frames", "pose_path"]

_FRAME = re.compile(r"^frame-(\d+)\.bin$")


def read_scan(path) -> np.ndarray:
    """``frame-XXXXXX.bin`` -> ``(N, 4)`` float32 (x, y, z, intensity); the file is planar ``(4, N)``."""
    return read_planar_float32(path)


def read_pose(path) -> np.ndarray:
    """``frame-XXXXXX.pose.txt`` -> ``(4, 4)`` float64: 16 comma-separated numbers (any line breaks), row-major.

    The last row must be ``0 0 0 1`` and every value finite.
    """
    text = ",".join(line.strip().strip(",") for line in read_text_lines(path) if line.strip())
    fields = [f for f in re.split(r"[,\s]+", text) if f]
    if len(fields) != 16:
        raise ValueError(f"{path}: expected 16 numbers (a 4x4 matrix), got {len(fields)}")
    try:
        T = np.array([float(f) for f in fields], dtype=np.float64).reshape(4, 4)
    except ValueError:
        raise ValueError(f"{path}: not a number in {text!r}") from None
    if not np.isfinite(T).all():
        raise ValueError(f"{path}: non-finite value in the pose matrix")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{path}: not a homogeneous pose: last row is {T[3].tolist()}, expected [0, 0, 0, 1]")
    return T


def pose_path(scan: Path) -> Path:
    """The pose file beside a scan: ``frame-000012.bin`` -> ``frame-000012.pose.txt``."""
    return scan.with_name(scan.name[: -len(".bin")] + ".pose.txt")


def list_frames(seq_dir) -> tuple[np.ndarray, list[Path]]:
    """Frame numbers ``(M,)`` int64 and scan paths of a sequence directory, in frame order."""
    seq_dir = Path(seq_dir)
    if not seq_dir.is_dir():
        raise FileNotFoundError(f"{seq_dir}: no such sequence directory")
    frames = []
    for p in seq_dir.iterdir():
        m = _FRAME.match(p.name)
        if m:
            frames.append((int(m.group(1)), p))
    if not frames:
        raise ValueError(f"{seq_dir}: no frame-XXXXXX.bin scans")
    frames.sort()
    return np.array([f for f, _ in frames], dtype=np.int64), [p for _, p in frames]

"""Checked low-level readers shared by the dataset modules: binary scan files and small text tables.

Every failure raises ``FileNotFoundError`` (no such file) or ``ValueError`` whose message starts with the file's
path and says what is wrong with it (truncated, wrong column count, not a number, non-finite values, ...).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def existing_file(path) -> Path:
    """``path`` as a ``Path``; ``FileNotFoundError`` naming it when it is not a file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return path


def read_records(path, dtype: np.dtype) -> np.ndarray:
    """The whole file as an array of fixed-size records ``dtype``; a partial trailing record is an error."""
    path = existing_file(path)
    dtype = np.dtype(dtype)
    size = os.path.getsize(path)
    if size == 0:
        raise ValueError(f"{path}: empty file (no points)")
    if size % dtype.itemsize:
        raise ValueError(
            f"{path}: truncated or corrupt: {size} bytes is not a whole number of {dtype.itemsize}-byte records"
        )
    return np.fromfile(path, dtype=dtype)


def require_finite(path, points: np.ndarray) -> np.ndarray:
    """``points`` unchanged, or ``ValueError`` naming ``path`` when any value is NaN or infinite."""
    bad = ~np.isfinite(points)
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=-1))
        raise ValueError(f"{path}: corrupt scan: {len(rows)} points have non-finite values (first at point {rows[0]})")
    return points


def read_planar_float32(path) -> np.ndarray:
    """A float32 file in the planar layout ``(4, N)`` (all x, all y, all z, all intensity) -> ``(N, 4)`` float32."""
    data = read_records(path, np.dtype("<f4"))
    if data.size % 4:
        raise ValueError(
            f"{path}: truncated or corrupt: {data.size} float32 values cannot form the planar 4 x N layout"
        )
    return require_finite(path, np.ascontiguousarray(data.reshape(4, -1).T))


def parse_number_rows(path, lines, ncols: int, *, first_line: int = 1, sep: str | None = None) -> np.ndarray:
    """Rows of ``ncols`` numbers (float64) from text ``lines``; blank lines are skipped.

    ``first_line`` is the file line number of ``lines[0]``, so errors point at the right line.
    """
    rows = []
    for n, line in enumerate(lines, start=first_line):
        if not line.strip():
            continue
        fields = line.strip().split(sep)
        if len(fields) != ncols:
            raise ValueError(f"{path}: line {n}: expected {ncols} columns, got {len(fields)}: {line.strip()!r}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"{path}: line {n}: not a number in {line.strip()!r}") from None
    if not rows:
        raise ValueError(f"{path}: no data rows")
    return np.asarray(rows, dtype=np.float64)


def read_text_lines(path) -> list[str]:
    """The lines of a text file (``FileNotFoundError`` / ``ValueError`` naming it when missing or not text)."""
    path = existing_file(path)
    try:
        return path.read_text().splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text file ({err})") from None

"""Image projections of a scan: the spherical range image (paper eqs. 1-4) and the BEV height image (eq. 5).

Both take points in a z-up frame (x forward, y left); :func:`to_z_up` converts a z-down sensor frame (Oxford, the
simulator) by a half turn about x, ``(x, y, z) -> (x, -y, -z)``, which keeps the frame right-handed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_z_up", "spherical_pixels", "spherical_projection", "bev_pixels", "bev_projection"]


def to_z_up(points: np.ndarray, z_up: bool) -> np.ndarray:
    """``points: (N, 3+)`` -> ``(N, 3)`` float64 in a z-up frame (unchanged if ``z_up``, else y and z negated)."""
    xyz = np.asarray(points[:, :3], dtype=np.float64)
    return xyz if z_up else xyz * np.array([1.0, -1.0, -1.0])


def spherical_pixels(xyz: np.ndarray, height: int, width: int, fov_up_deg: float, fov_down_deg: float):
    """Pixel ``(row, col)`` and range ``r`` of each point ``xyz: (N, 3)`` (z up) in an ``height x width`` image.

    Eqs. 1-3: elevation ``phi = atan(z / sqrt(x^2 + y^2))``, azimuth ``theta = atan2(y, x)`` taken in ``[0, 2 pi)``,
    range ``r = |p|``. Eq. 4 places ``theta`` at column ``floor(theta W / (2 pi))``; for rows, the full turn of eq. 4
    is replaced by the sensor's vertical field of view ``[fov_down, fov_up]``:
    ``row = floor((fov_up - phi) / (fov_up - fov_down) * H)`` (row 0 looks highest), clipped to ``[0, H - 1]`` so
    points just outside the field of view land on the edge rows. Points at the origin get ``r = 0``.
    """
    if not fov_up_deg > fov_down_deg:
        raise ValueError(f"vertical field of view needs fov_up > fov_down; got {fov_up_deg}, {fov_down_deg}")
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    r = np.sqrt(x * x + y * y + z * z)
    phi = np.arctan2(z, np.sqrt(x * x + y * y))
    theta = np.mod(np.arctan2(y, x), 2 * np.pi)
    up, down = np.radians(fov_up_deg), np.radians(fov_down_deg)
    row = np.clip(np.floor((up - phi) / (up - down) * height), 0, height - 1).astype(np.int64)
    col = np.minimum(np.floor(theta * width / (2 * np.pi)), width - 1).astype(np.int64)
    return row, col, r


def _nearest_per_pixel(flat: np.ndarray, key: np.ndarray) -> np.ndarray:
    """Index of the point with the smallest ``key`` among those sharing each distinct ``flat`` pixel."""
    order = np.lexsort((key, flat))
    _, first = np.unique(flat[order], return_index=True)
    return order[first]


def spherical_projection(
    points: np.ndarray,
    height: int = 64,
    width: int = 720,
    *,
    fov_up_deg: float,
    fov_down_deg: float,
    max_range: float,
    z_up: bool = True,
) -> np.ndarray:
    """Range image ``(height, width)`` float32 of ``points: (N, 3+)`` (eq. 4), normalised to ``[0, 1]``.

    Each pixel holds ``min(r / max_range, 1)`` of the nearest point falling in it (the one a spinning sensor would
    see); empty pixels are 0. See :func:`spherical_pixels` for the pixel of a point.
    """
    if max_range <= 0:
        raise ValueError(f"max_range must be positive; got {max_range}")
    row, col, r = spherical_pixels(to_z_up(points, z_up), height, width, fov_up_deg, fov_down_deg)
    valid = r > 0
    row, col, r = row[valid], col[valid], r[valid]
    image = np.zeros(height * width, dtype=np.float32)
    flat = row * width + col
    keep = _nearest_per_pixel(flat, r)
    image[flat[keep]] = np.minimum(r[keep] / max_range, 1.0)
    return image.reshape(height, width)


def bev_pixels(xyz: np.ndarray, height: int, width: int, x_max: float, y_max: float):
    """Pixel ``(row, col)`` of each point (eq. 5, shifted so the sensor sits at the image centre) and an in-range mask.

    ``row = floor((y + y_max) H / (2 y_max))``, ``col = floor((x + x_max) W / (2 x_max))``; points with
    ``|x| >= x_max`` or ``|y| >= y_max`` fall outside the image (``inside`` is False).
    """
    if x_max <= 0 or y_max <= 0:
        raise ValueError(f"BEV extents must be positive; got x_max={x_max}, y_max={y_max}")
    x, y = xyz[:, 0], xyz[:, 1]
    row = np.floor((y + y_max) * height / (2 * y_max)).astype(np.int64)
    col = np.floor((x + x_max) * width / (2 * x_max)).astype(np.int64)
    inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
    return row, col, inside


def bev_projection(
    points: np.ndarray, height: int = 256, width: int = 256, *, x_max: float, y_max: float, z_up: bool = True
) -> np.ndarray:
    """Height image ``(height, width)`` float32 (eq. 5): each pixel holds the largest ``z`` (metres, up) of its points.

    The highest point is the one seen from above; empty pixels are 0 (a point exactly at ``z = 0`` also reads 0).
    """
    xyz = to_z_up(points, z_up)
    row, col, inside = bev_pixels(xyz, height, width, x_max, y_max)
    flat = (row * width + col)[inside]
    z = xyz[inside, 2]
    image = np.zeros(height * width, dtype=np.float32)
    keep = _nearest_per_pixel(flat, -z)
    image[flat[keep]] = z[keep]
    return image.reshape(height, width)

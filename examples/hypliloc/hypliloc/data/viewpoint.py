"""Synthetic viewpoints: a cached scan as a sensor moved sideways or forwards would have seen it.

A scan taken from the pose ``(R, t)`` (sensor to world) shows the world point ``w`` at ``p = R^T (w - t)``. A sensor
moved by ``d`` in its own frame, at ``(R, t + R d)``, sees the same point at ``p - d``. The cached inputs follow:

* points: ``p' = p - d`` for every cached point;
* spherical range image: every pixel is unprojected to the 3D point at its centre angles and its range,
  moved by ``-d`` and projected again (nearest point per pixel, as :func:`hypliloc.data.projection.spherical_projection`);
* target: translation ``t' = t + R d``, rotation unchanged.

This is the synthetic-view augmentation of absolute pose regression (new training views with exact labels, e.g.
Naseer and Burgard, IROS 2017; Moreau et al., "LENS", WACV 2022), done here on the LiDAR's own geometry. It is
exact for the surfaces the moved sensor still sees; what it cannot know is what the scan never saw: surfaces that
come out from behind others stay empty, and a near surface seen at a grazing angle may leave empty pixels between its
moved samples. ``examples/hypliloc/studies/viewpoint_shift.py`` measures how many pixels that leaves empty against a real render
from the moved pose in the simulator.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .projection import spherical_pixels

__all__ = ["RangeImageGeometry", "shift_points", "shift_range_image"]


@dataclass(frozen=True)
class RangeImageGeometry:
    """Where the rows and columns of a cached range image look, in the z-up frame of the projection.

    The full image has ``height`` rows over ``[fov_down_deg, fov_up_deg]`` (row 0 highest) and ``width`` columns over
    the full turn; a cropped image holds rows ``[row_offset, row_offset + rows)`` of it. ``max_range`` is the range (m)
    that a pixel value of 1 stands for.
    """

    height: int
    width: int
    fov_up_deg: float
    fov_down_deg: float
    max_range: float
    row_offset: int = 0

    def directions(self, rows: int, supersample: int = 1) -> np.ndarray:
        """Unit vectors ``(s * s, rows, width, 3)`` (z up) through an ``s x s`` grid of points inside each pixel of the
        stored image (``s = supersample``; ``s = 1``: the pixel centre). Pixel ``(i, j)`` spans elevations
        ``fov_up - (i + row_offset + [0, 1]) (fov_up - fov_down) / height`` and azimuths ``(j + [0, 1]) 2 pi / width``."""
        up, down = np.radians(self.fov_up_deg), np.radians(self.fov_down_deg)
        offsets = (np.arange(supersample) + 0.5) / supersample
        row = np.arange(self.row_offset, self.row_offset + rows)[None, :] + offsets[:, None]  # (s, rows)
        col = np.arange(self.width)[None, :] + offsets[:, None]  # (s, width)
        phi = (up - row / self.height * (up - down))[:, None, :, None]  # (s, 1, rows, 1)
        theta = (col * 2 * np.pi / self.width)[None, :, None, :]  # (1, s, 1, width)
        phi, theta = np.broadcast_arrays(phi, theta)
        u = np.stack([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], -1)
        return u.reshape(supersample * supersample, rows, self.width, 3)


@functools.lru_cache(maxsize=8)
def _directions(geometry: RangeImageGeometry, rows: int, supersample: int) -> np.ndarray:
    return geometry.directions(rows, supersample)


def shift_points(points: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``points (K, 3)`` seen from a sensor moved by ``d (3,)`` in the points' frame: ``p - d`` (float32)."""
    return (np.asarray(points, dtype=np.float64) - np.asarray(d, dtype=np.float64)).astype(np.float32)


def shift_range_image(
    image: np.ndarray, d_zup: np.ndarray, geometry: RangeImageGeometry, supersample: int = 2
) -> np.ndarray:
    """The range image ``(H, W)`` (values ``r / max_range`` in [0, 1], 0 = empty) seen from a sensor moved by ``d_zup``.

    ``d_zup (3,)`` is the move in metres in the projection's z-up frame. Each filled pixel of range
    ``r = value * max_range`` becomes the points ``r u_k`` for ``supersample^2`` directions ``u_k`` spread over its
    footprint (a surface patch facing the sensor), moved to ``r u_k - d`` and projected again; a pixel that several
    moved points fall in keeps the nearest, a pixel none falls in is empty. Spreading each pixel over its footprint
    keeps a surface the sensor moved towards covered (with one point per pixel, a 1 m move leaves 15 % of the 32 x 360
    image empty where the real render is filled, with 2 x 2 points 5 %: ``examples/hypliloc/studies/viewpoint_shift.py``). Rows
    outside the stored crop are dropped. ``d = 0`` returns the image unchanged.
    """
    rows, width = image.shape
    if width != geometry.width:
        raise ValueError(f"range image has {width} columns; the geometry says {geometry.width}")
    if not np.any(d_zup):
        return image.copy()
    filled = image > 0
    r = image[filled].astype(np.float64) * geometry.max_range
    u = _directions(geometry, rows, supersample)[:, filled]  # (s * s, F, 3)
    xyz = (u * r[None, :, None]).reshape(-1, 3) - np.asarray(d_zup, dtype=np.float64)
    row, col, r_new = spherical_pixels(xyz, geometry.height, width, geometry.fov_up_deg, geometry.fov_down_deg)
    row = row - geometry.row_offset
    keep = (row >= 0) & (row < rows) & (r_new > 0)
    row, col, r_new = row[keep], col[keep], r_new[keep]
    flat = row * width + col
    nearest = np.full(rows * width, np.inf)
    np.minimum.at(nearest, flat, r_new)
    out = np.where(np.isfinite(nearest), np.minimum(nearest / geometry.max_range, 1.0), 0.0)
    return out.reshape(rows, width).astype(image.dtype)

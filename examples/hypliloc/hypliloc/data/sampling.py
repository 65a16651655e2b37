"""Fixed-size point subsets: farthest point sampling (the published preprocessing) and uniform random sampling."""

from __future__ import annotations

import numpy as np

__all__ = ["farthest_point_sampling", "random_sampling"]


def _check(points: np.ndarray, k: int) -> None:
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must have shape (N, 3+); got {points.shape}")
    if not 0 < k <= len(points):
        raise ValueError(f"cannot sample {k} points from a scan of {len(points)}")


def farthest_point_sampling(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices ``(k,)`` int64 of ``k`` points chosen greedily, each the farthest from those already chosen.

    points: ``(N, 3+)`` (only x, y, z are used). The first index is ``start``; then
    ``i_{j+1} = argmax_n min_{m <= j} |p_n - p_{i_m}|^2`` with ties going to the lowest index, as in the CUDA kernel
    the published code used. O(N k) time, O(N) memory: one pass over the points per chosen index.
    """
    _check(points, k)
    if not 0 <= start < len(points):
        raise ValueError(f"start index {start} outside [0, {len(points)})")
    # Separate contiguous coordinate columns make each pass three fused, cache-friendly sweeps.
    x, y, z = (np.ascontiguousarray(points[:, i], dtype=np.float32) for i in range(3))
    nearest = np.full(len(points), np.inf, dtype=np.float32)
    d = np.empty_like(nearest)
    tmp = np.empty_like(nearest)
    chosen = np.empty(k, dtype=np.int64)
    i = start
    for j in range(k):
        chosen[j] = i
        np.subtract(x, x[i], out=d)
        np.multiply(d, d, out=d)
        np.subtract(y, y[i], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d, tmp, out=d)
        np.subtract(z, z[i], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d, tmp, out=d)
        np.minimum(nearest, d, out=nearest)
        i = int(np.argmax(nearest))
    return chosen


def random_sampling(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices ``(k,)`` int64 of ``k`` distinct points drawn uniformly (sorted, so the scan order is kept)."""
    _check(points, k)
    return np.sort(rng.choice(len(points), size=k, replace=False))

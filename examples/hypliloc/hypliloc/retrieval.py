"""Nearest-neighbour retrieval over training scans: the "looks it up" reference beside the model and the baseline.

Every query scan gets the pose of the training scan whose descriptor is nearest in squared L2 distance. Descriptors:

* :func:`range_image_descriptor` (the one evaluate reports): the scan's cached spherical range image (values
  ``r / max_range`` in [0, 1], 0 = empty) averaged over 4 x 4 pixel blocks, flattened: ``(H/4 * W/4,)``; a cache
  without a range image uses its BEV height image the same way;
* :func:`occupancy_descriptor`: a 16 x 16 histogram of the cached points over +-40 m in the sensor's x-y plane,
  divided by the point count (examples/hypliloc/studies/retrieval.py compares it with the range image).

Retrieval needs no training and no ground truth of the query, so its error bounds what the inputs allow a lookup to
reach; a model worse than retrieval has not used what its inputs carry.
"""

from __future__ import annotations

import numpy as np

from hypliloc.data.preprocess import SPH_SCALE

#: the descriptor evaluate's ``retrieval`` block uses, in words (written into metrics.json)
RANGE_IMAGE_DESCRIPTOR = "cached range image averaged over 4 x 4 pixel blocks, nearest training scan by squared L2"

BLOCK = 4


def range_image_descriptor(image: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """``image: (H, W)`` -> ``(H // block * W // block,)`` float32 block means (rows / columns past a whole block
    dropped)."""
    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 2 or image.shape[0] < block or image.shape[1] < block:
        raise ValueError(f"a range image descriptor needs an (H, W) image of at least {block} x {block}; "
                         f"got {image.shape}")
    h, w = (image.shape[0] // block) * block, (image.shape[1] // block) * block
    return image[:h, :w].reshape(h // block, block, w // block, block).mean(axis=(1, 3)).ravel()


def occupancy_descriptor(points: np.ndarray, bins: int = 16, extent: float = 40.0) -> np.ndarray:
    """``points: (N, 3+)`` sensor frame -> ``(bins * bins,)`` share of the points in each x-y cell of
    ``[-extent, extent]^2``."""
    points = np.asarray(points)
    hist, _, _ = np.histogram2d(points[:, 0], points[:, 1], bins=bins, range=[[-extent, extent], [-extent, extent]])
    return (hist.ravel() / max(len(points), 1)).astype(np.float32)


def dataset_descriptors(dataset) -> np.ndarray:
    """``(M, D)`` range image descriptors of every scan of a split, in item order.

    A ``LidarPoseDataset`` is read straight from its cache files (only the image array, whatever modalities the
    dataset was opened with); any other dataset through its items' ``"image"`` (``(1, H, W)``).
    """
    if hasattr(dataset, "scan_file"):
        out = []
        for i in range(len(dataset)):
            with np.load(dataset.scan_file(i)) as data:
                if "sph" in data:
                    image = data["sph"].astype(np.float32) / SPH_SCALE
                elif "bev" in data:
                    image = data["bev"]
                else:
                    raise ValueError(f"{dataset.scan_file(i)}: no range or BEV image to retrieve with")
            out.append(range_image_descriptor(image))
    else:
        out = [range_image_descriptor(np.asarray(dataset[i]["image"])[0]) for i in range(len(dataset))]
    if not out:
        raise ValueError("retrieval over an empty split")
    return np.stack(out)


def nearest(reference: np.ndarray, query: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Index ``(K,)`` of the nearest row of ``reference: (M, D)`` (squared L2) for each row of ``query: (K, D)``.

    ``||a - b||^2 = ||a||^2 - 2 a.b + ||b||^2`` in float64, ``chunk`` queries at a time; ties go to the first row.
    """
    ref = np.asarray(reference, dtype=np.float64)
    q = np.asarray(query, dtype=np.float64)
    if ref.ndim != 2 or q.ndim != 2 or ref.shape[1] != q.shape[1] or len(ref) == 0:
        raise ValueError(f"nearest needs reference (M > 0, D) and query (K, D); got {ref.shape} and {q.shape}")
    ref_sq = (ref * ref).sum(axis=1)
    out = np.empty(len(q), dtype=np.int64)
    for i in range(0, len(q), chunk):
        block = q[i : i + chunk]
        d = (block * block).sum(axis=1)[:, None] - 2.0 * block @ ref.T + ref_sq[None, :]
        out[i : i + chunk] = d.argmin(axis=1)
    return out


def retrieve(train_dataset, query_dataset) -> np.ndarray:
    """For each scan of ``query_dataset``, the index of the training scan with the nearest range image
    descriptor: ``(K,)`` into ``train_dataset``."""
    return nearest(dataset_descriptors(train_dataset), dataset_descriptors(query_dataset))

"""Scores of a tree embedding: mean average precision of the tree's edges and distortion of path lengths.

Both take the embedded distance matrix ``dist: (n, n)`` (computed by the caller in float64 from the stored points,
so every geometry is scored on what its points are, not on its own rounding) and the tree.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["mean_average_precision", "distortion"]


def mean_average_precision(dist: torch.Tensor, related: np.ndarray) -> float:
    """Mean over nodes ``u`` of the average precision of the nodes related to ``u`` (``related[u]``) in the ranking
    of all other nodes by embedded distance from ``u`` (Nickel and Kiela, NeurIPS 2017, "reconstruction").

    ``AP(u)`` is the mean, over the related ``v``, of the fraction of related nodes among those ranked up to ``v``.
    ``dist: (n, n)``; ``related: (n, n)`` bool with a False diagonal, e.g. ``Tree.closure()`` (ancestors and
    descendants, the usual target for hierarchies) or the tree's adjacency. Ties are broken by node index.
    """
    n = related.shape[0]
    if related.shape != (n, n) or dist.shape != (n, n):
        raise ValueError(f"dist {tuple(dist.shape)} and related {related.shape} must both be (n, n) for one tree")
    rel = torch.as_tensor(related, dtype=torch.bool)
    if bool(rel.diagonal().any()):
        raise ValueError("related must have a False diagonal (a node is not its own answer)")
    d = dist.to(torch.float64).clone()
    d.fill_diagonal_(float("inf"))  # u itself ranks last and is never related
    order = torch.argsort(d, dim=1, stable=True)
    hits = rel.gather(1, order).double()
    rank = torch.arange(1, n + 1, dtype=torch.float64)
    precision_at_hits = torch.cumsum(hits, dim=1) / rank * hits
    counts = hits.sum(1)
    has = counts > 0
    return float((precision_at_hits.sum(1)[has] / counts[has]).mean())


def distortion(dist: torch.Tensor, tree_dist: np.ndarray) -> tuple[float, float]:
    """Mean and worst-case distortion of the path lengths over all node pairs ``u < v``.

    With ``r = d_emb / d_tree``: the worst case is ``max r / min r`` (scale free, 1 for an isometry up to scale);
    the mean is ``min_a mean |a r - 1|`` over a global scale ``a`` (the minimiser is the ``r``-weighted median
    of ``1 / r``), so no geometry is penalised for the overall scale it settled on.
    """
    n = tree_dist.shape[0]
    if dist.shape != (n, n):
        raise ValueError(f"dist must be ({n}, {n}) to match the tree distances, got {tuple(dist.shape)}")
    iu = torch.triu_indices(n, n, offset=1)
    d_tree = torch.as_tensor(tree_dist, dtype=torch.float64)[iu[0], iu[1]]
    r = dist.to(torch.float64)[iu[0], iu[1]] / d_tree
    if not bool((r > 0).all()):
        return float("inf"), float("inf")
    worst = float(r.max() / r.min())
    inv, order = torch.sort(1.0 / r)
    w = r[order]
    cum = torch.cumsum(w, 0)
    scale = inv[int(torch.searchsorted(cum, 0.5 * cum[-1]))]
    mean = float((scale * r - 1.0).abs().mean())
    return mean, worst

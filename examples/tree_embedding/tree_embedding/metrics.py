"""Scores of a tree embedding: mean average precision of the tree's edges and distortion of path lengths.

Both take the embedded distance matrix ``dist: (n, n)`` (computed by the caller in float64 from the stored points,
so every geometry is scored on what its points are, not on its own rounding) and the tree.
"""

from __future__ import annotations

import numpy as np
import torch

from tree_embedding.trees import Tree

__all__ = ["mean_average_precision", "distortion"]


def mean_average_precision(dist: torch.Tensor, tree: Tree) -> float:
    """Mean over nodes ``u`` of the average precision of ``u``'s tree neighbours in the ranking of all nodes by
    embedded distance from ``u`` (Nickel and Kiela, NeurIPS 2017, "reconstruction" MAP).

    For a neighbour ``v`` of ``u``: ``precision = #{w in N(u) : d(u,w) <= d(u,v)} / #{w != u : d(u,w) <= d(u,v)}``;
    ``AP(u)`` averages it over ``v in N(u)``. ``dist: (n, n)``.
    """
    n = tree.n
    if dist.shape != (n, n):
        raise ValueError(f"dist must be ({n}, {n}) for tree {tree.name!r}, got {tuple(dist.shape)}")
    edges = torch.as_tensor(tree.edges)
    u = torch.cat([edges[:, 0], edges[:, 1]])
    v = torch.cat([edges[:, 1], edges[:, 0]])
    adj = torch.zeros(n, n, dtype=torch.bool)
    adj[u, v] = True
    d = dist.to(torch.float64).clone()
    d.fill_diagonal_(float("inf"))
    rows = d[u]  # (2E, n)
    within = rows <= d[u, v][:, None]
    precision = (within & adj[u]).sum(1).double() / within.sum(1).double()
    ap = torch.zeros(n, dtype=torch.float64).index_add_(0, u, precision)
    return float((ap / adj.sum(1).double()).mean())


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

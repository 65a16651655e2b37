r"""Sarkar's combinatorial embedding of a tree in the hyperbolic plane (Sarkar, "Low distortion Delaunay embedding
of trees in hyperbolic plane", 2011; in the form of Sala, De Sa, Gu and Re, "Representation tradeoffs for
hyperbolic embeddings", ICML 2018, Algorithm 1), the reference row of the benchmark.

Every edge gets hyperbolic length ``tau``. The root sits at the origin with its ``k`` children at angles
:math:`2\pi j / k`. A node ``u`` with parent ``p`` and ``k`` children is moved to the origin by the isometry
:math:`y \mapsto (-x_u) \oplus y` (a left gyrotranslation; its inverse is :math:`y \mapsto x_u \oplus y` by left
cancellation); there the parent lies at angle :math:`\theta_p` and the children are put at hyperbolic radius
``tau`` (Euclidean radius :math:`\tanh(\tau/2)`) and angles :math:`\theta_p + 2\pi j / (k + 1)`, ``j = 1..k``,
so the ``k + 1`` edges at ``u`` are evenly spread; the isometry back carries them to ``u``. Sarkar shows that the
distortion tends to 1 as ``tau`` grows (for degree ``deg`` the bound needs ``tau`` of order
``log(deg) / epsilon`` for distortion ``1 + epsilon``), which is why the construction needs room: a tree of depth
``h`` reaches hyperbolic radius about ``h * tau``, beyond float32's 16.6 for ``h = 10`` and ``tau > 1.7``.

The construction runs level by level in float64 with ``hypgeo.poincare.mobius_add``.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from hypgeo import poincare
from tree_embedding.trees import Tree

__all__ = ["sarkar_embedding", "largest_tau"]


def sarkar_embedding(tree: Tree, tau: float) -> torch.Tensor:
    """``(n, 2)`` float64 points of the unit Poincare disc (``c = 1``), row ``i`` for node ``i`` of ``tree``."""
    if not tau > 0:
        raise ValueError(f"tau must be > 0, got {tau!r}")
    n = tree.n
    parent = torch.as_tensor(tree.parent)
    depth = torch.as_tensor(tree.depth)
    # j-th child of its parent (children in index order) and each node's number of children.
    order = np.zeros(n, dtype=np.int64)
    kids = np.zeros(n, dtype=np.int64)
    for i in range(1, n):
        order[i] = kids[tree.parent[i]]
        kids[tree.parent[i]] += 1
    order, kids = torch.as_tensor(order), torch.as_tensor(kids)
    x = torch.zeros(n, 2, dtype=torch.float64)
    r = math.tanh(tau / 2)
    for level in range(1, int(depth.max()) + 1):
        nodes = torch.nonzero(depth == level).flatten()
        p = parent[nodes]
        k = kids[p].to(torch.float64)
        j = order[nodes].to(torch.float64)
        is_root = p == 0
        # Direction of the grandparent seen from the parent moved to the origin (the root has none).
        gp = parent[p].clamp(min=0)
        to_gp = poincare.mobius_add(-x[p], x[gp])
        theta_p = torch.atan2(to_gp[:, 1], to_gp[:, 0])
        angle = torch.where(is_root, 2 * math.pi * j / k, theta_p + 2 * math.pi * (j + 1) / (k + 1))
        local = r * torch.stack([torch.cos(angle), torch.sin(angle)], dim=1)
        x[nodes] = poincare.mobius_add(x[p], local)
    return x


def largest_tau(tree: Tree, radius: float) -> float:
    """The edge length that keeps the deepest node within hyperbolic ``radius`` of the origin along a straight
    path (``radius / depth``), an upper bound: the construction's paths bend, so nodes end a little nearer."""
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}")
    return radius / int(tree.depth.max())

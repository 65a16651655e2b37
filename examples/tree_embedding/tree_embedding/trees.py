"""Rooted trees as parent arrays, with depths and all-pairs path distances.

A tree of ``n`` nodes is stored as ``parent: (n,)`` int64 with ``parent[0] = -1`` (node 0 is the root) and
``parent[i] < i`` (nodes in breadth-first order), so depths and ancestor sets are built in one forward pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tree", "balanced_tree", "random_taxonomy"]


@dataclass(frozen=True)
class Tree:
    """A rooted tree: ``parent: (n,)`` with ``parent[0] = -1`` and ``parent[i] < i`` for ``i > 0``."""

    name: str
    parent: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.parent)
        if p.ndim != 1 or p.size < 2:
            raise ValueError(f"tree {self.name!r}: parent must be a 1-d array of at least 2 nodes, got shape {p.shape}")
        if p[0] != -1:
            raise ValueError(f"tree {self.name!r}: node 0 must be the root (parent -1), got parent {p[0]}")
        idx = np.arange(1, p.size)
        bad = (p[1:] < 0) | (p[1:] >= idx)
        if bad.any():
            i = int(idx[bad][0])
            raise ValueError(f"tree {self.name!r}: parent[{i}] = {p[i]} is not an earlier node")

    @property
    def n(self) -> int:
        return int(self.parent.size)

    @property
    def edges(self) -> np.ndarray:
        """``(n - 1, 2)`` (parent, child) pairs."""
        child = np.arange(1, self.n)
        return np.stack([self.parent[1:], child], axis=1)

    @property
    def depth(self) -> np.ndarray:
        """``(n,)`` distance of each node from the root."""
        d = np.zeros(self.n, dtype=np.int64)
        for i in range(1, self.n):
            d[i] = d[self.parent[i]] + 1
        return d

    def ancestors(self) -> np.ndarray:
        """``(n, n)`` bool, ``A[u, a]`` True when ``a`` is ``u`` or an ancestor of ``u``."""
        anc = np.zeros((self.n, self.n), dtype=bool)
        anc[0, 0] = True
        for i in range(1, self.n):
            anc[i] = anc[self.parent[i]]
            anc[i, i] = True
        return anc

    def hypernyms(self) -> np.ndarray:
        """``(n, n)`` bool, ``H[u, a]`` True when ``a`` is a strict ancestor of ``u``: the directed closure that
        Nickel and Kiela rank in their reconstruction task (for each node, its ancestors before everything else)."""
        anc = self.ancestors()
        np.fill_diagonal(anc, False)
        return anc

    def adjacency(self) -> np.ndarray:
        """``(n, n)`` bool, symmetric: the tree's edges (the graph-reconstruction target of Sala et al. 2018)."""
        adj = np.zeros((self.n, self.n), dtype=bool)
        e = self.edges
        adj[e[:, 0], e[:, 1]] = adj[e[:, 1], e[:, 0]] = True
        return adj

    def closure(self) -> np.ndarray:
        """``(n, n)`` bool transitive closure, symmetric: ``u != v`` and one is an ancestor of the other."""
        anc = self.ancestors()
        rel = anc | anc.T
        np.fill_diagonal(rel, False)
        return rel

    def distances(self) -> np.ndarray:
        """``(n, n)`` path lengths ``d(u, v) = depth(u) + depth(v) - 2 depth(lca(u, v))``.

        With ``A[u, a] = 1`` when ``a`` is an ancestor of ``u`` (or ``u`` itself), the common ancestors of ``u`` and
        ``v`` are the path from the root to their lowest common ancestor, so ``(A A^T)[u, v] = depth(lca) + 1``.
        """
        anc = self.ancestors().astype(np.float32)
        lca_depth = np.rint(anc @ anc.T).astype(np.int64) - 1
        depth = self.depth
        return depth[:, None] + depth[None, :] - 2 * lca_depth


def balanced_tree(branching: int, depth: int) -> Tree:
    """The complete tree where every internal node has ``branching`` children, ``depth`` levels below the root."""
    if not isinstance(branching, int) or branching < 1:
        raise ValueError(f"branching must be an int >= 1, got {branching!r}")
    if not isinstance(depth, int) or depth < 1:
        raise ValueError(f"depth must be an int >= 1, got {depth!r}")
    parents = [-1]
    level = [0]
    for _ in range(depth):
        nxt = []
        for node in level:
            for _ in range(branching):
                parents.append(node)
                nxt.append(len(parents) - 1)
        level = nxt
    return Tree(f"balanced b={branching} depth={depth}", np.asarray(parents, dtype=np.int64))


def random_taxonomy(n_nodes: int, seed: int = 0, leaf_prob: float = 0.3, tail: float = 1.0) -> Tree:
    """A random taxonomy-like tree of exactly ``n_nodes`` nodes, grown breadth first.

    Each node is a leaf with probability ``leaf_prob``; otherwise it gets ``k`` children with a heavy-tailed
    (Zipf, exponent ``1 + tail``) count, capped at 30, so a few nodes have many children and most have one or two,
    as in WordNet-like hierarchies. If the frontier dies out before ``n_nodes`` nodes exist, a random existing leaf
    is reopened, which deepens the tree.
    """
    if not isinstance(n_nodes, int) or n_nodes < 2:
        raise ValueError(f"n_nodes must be an int >= 2, got {n_nodes!r}")
    if not 0.0 <= leaf_prob < 1.0:
        raise ValueError(f"leaf_prob must be in [0, 1), got {leaf_prob!r}")
    if tail <= 0:
        raise ValueError(f"tail must be > 0, got {tail!r}")
    rng = np.random.default_rng(seed)
    parents = [-1]
    frontier = [0]
    has_children = [False]
    head = 0
    while len(parents) < n_nodes:
        if head == len(frontier):
            leaves = [i for i in range(len(parents)) if not has_children[i]]
            frontier.append(int(rng.choice(leaves)))
        node = frontier[head]
        head += 1
        if node != 0 and rng.random() < leaf_prob:
            continue
        k = min(int(rng.zipf(1.0 + tail)), 30, n_nodes - len(parents))
        for _ in range(k):
            parents.append(node)
            has_children.append(False)
            frontier.append(len(parents) - 1)
        has_children[node] = True
    # Children were appended after their parents, so parent[i] < i already holds.
    return Tree(f"random taxonomy n={n_nodes} seed={seed}", np.asarray(parents, dtype=np.int64))

"""examples/wordnet: reconstruction mean rank and MAP against a brute-force evaluation, for every small closure and
point set hypothesis draws (ties included), in both geometries and every chunk size."""

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from hypgeo import poincare
from wordnet_embed.closure import Hierarchy
from wordnet_embed.metrics import pair_ranks, reconstruction


def brute_force(points: np.ndarray, pairs: set, n: int, geometry: str) -> tuple[float, float]:
    """Rank: 1 + non-hypernyms of u at distance <= d(u, v). AP: the precision-recall step area, threshold by
    threshold (every distinct distance), as scikit-learn's average_precision_score computes it."""
    x = torch.as_tensor(points, dtype=torch.float64)
    if geometry == "poincare":
        d = poincare.cdist(x, x).numpy()
    else:
        d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    ranks, aps = [], []
    for u in sorted({a for a, _ in pairs}):
        pos = {b for a, b in pairs if a == u}
        others = [w for w in range(n) if w != u]
        for v in pos:
            ranks.append(1 + sum(1 for w in others if w not in pos and d[u, w] <= d[u, v]))
        ap, recall_before = 0.0, 0.0
        for t in sorted({d[u, w] for w in others}):
            shown = [w for w in others if d[u, w] <= t]
            hits = sum(1 for w in shown if w in pos)
            recall = hits / len(pos)
            ap += (recall - recall_before) * hits / len(shown)
            recall_before = recall
        aps.append(ap)
    return float(np.mean(ranks)), float(np.mean(aps))


@st.composite
def closures_and_points(draw):
    n = draw(st.integers(3, 9))
    pairs = draw(st.sets(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)).filter(lambda p: p[0] != p[1]),
                         min_size=1, max_size=25))
    used = sorted({x for p in pairs for x in p})
    relabel = {x: i for i, x in enumerate(used)}
    pairs = {(relabel[a], relabel[b]) for a, b in pairs}
    n = len(used)
    dim = draw(st.integers(1, 3))
    # Coordinates on a coarse grid inside the unit ball make exact ties common. The grid step is 1/8 (a power of
    # two), so every squared Euclidean distance is a multiple of 1/64 held exactly in float64: equal distances are
    # equal bit for bit in both evaluations (with a step like 1/(4 sqrt(3)) two distances equal on paper differ in
    # their last bit, one way in torch and the other in numpy, and the rank of a tie depended on the rounding).
    grid = draw(st.lists(st.lists(st.integers(-3, 3), min_size=dim, max_size=dim), min_size=n, max_size=n))
    pts = np.array(grid, dtype=np.float64) / 8.0
    return n, pairs, pts


def _hierarchy(n, pairs):
    return Hierarchy("h", tuple(f"s{i}" for i in range(n)), np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2))


@given(closures_and_points(), st.sampled_from(["poincare", "euclidean"]), st.integers(1, 5))
def test_reconstruction_equals_brute_force(case, geometry, chunk):
    n, pairs, pts = case
    got = reconstruction(torch.as_tensor(pts), _hierarchy(n, pairs), geometry, chunk=chunk)
    want = brute_force(pts, pairs, n, geometry)
    assert got.mean_rank == pytest.approx(want[0], rel=1e-12)
    assert got.map == pytest.approx(want[1], rel=1e-12)
    assert got.pairs == len(pairs) and got.sources == len({a for a, _ in pairs})


def brute_force_ranks(points: np.ndarray, pairs: set, hyponyms: list, geometry: str, with_hypernyms=False) -> list:
    """Every pair's rank (1 + non-hypernyms of u at distance <= d(u, v)) for the hyponyms u listed, sorted; with
    ``with_hypernyms`` the sorted ``(hypernym, rank)`` of every pair."""
    x = torch.as_tensor(points, dtype=torch.float64)
    d = (poincare.cdist(x, x) if geometry == "poincare" else torch.cdist(x, x)).numpy()
    n = len(points)
    out = []
    for u in hyponyms:
        pos = {b for a, b in pairs if a == u}
        ranks = [1 + sum(1 for w in range(n) if w != u and w not in pos and d[u, w] <= d[u, v]) for v in pos]
        out += list(zip(pos, ranks)) if with_hypernyms else ranks
    return sorted(out)


@given(closures_and_points(), st.sampled_from(["poincare", "euclidean"]), st.integers(1, 5), st.data())
def test_pair_ranks_equal_brute_force_for_any_subset_of_hyponyms(case, geometry, chunk, data):
    n, pairs, pts = case
    hyponyms = sorted({a for a, _ in pairs})
    pick = data.draw(st.lists(st.integers(0, len(hyponyms) - 1), unique=True, min_size=1))
    got = pair_ranks(torch.as_tensor(pts), _hierarchy(n, pairs), geometry, hyponyms=torch.tensor(pick), chunk=chunk)
    want = brute_force_ranks(pts, pairs, [hyponyms[i] for i in pick], geometry)
    assert sorted(got.tolist()) == want
    ranks, hypernyms = pair_ranks(torch.as_tensor(pts), _hierarchy(n, pairs), geometry, hyponyms=torch.tensor(pick),
                                  chunk=chunk, with_hypernyms=True)
    assert torch.equal(ranks, got)
    assert sorted(zip(hypernyms.tolist(), ranks.tolist())) == brute_force_ranks(
        pts, pairs, [hyponyms[i] for i in pick], geometry, with_hypernyms=True)
    every = pair_ranks(torch.as_tensor(pts), _hierarchy(n, pairs), geometry, chunk=chunk)
    assert float(every.double().mean()) == pytest.approx(
        reconstruction(torch.as_tensor(pts), _hierarchy(n, pairs), geometry).mean_rank, rel=1e-12)


@given(closures_and_points())
def test_relabelling_the_nodes_changes_nothing(case):
    n, pairs, pts = case
    perm = np.random.default_rng(n).permutation(n)
    moved = {(int(perm[a]), int(perm[b])) for a, b in pairs}
    pts2 = np.empty_like(pts)
    pts2[perm] = pts
    a = reconstruction(torch.as_tensor(pts), _hierarchy(n, pairs), "euclidean")
    b = reconstruction(torch.as_tensor(pts2), _hierarchy(n, moved), "euclidean")
    assert a.mean_rank == pytest.approx(b.mean_rank, rel=1e-12) and a.map == pytest.approx(b.map, rel=1e-12)


def test_separating_embedding_is_perfect_and_collapsed_embedding_is_worst():
    # A chain 0 <- 1 <- 2 <- 3 (closure) plus an unrelated node 4; 1-d points at the depth.
    pairs = {(1, 0), (2, 0), (2, 1), (3, 0), (3, 1), (3, 2)}
    h = _hierarchy(5, pairs)
    # Gaps that double down the chain put every node's hypernyms nearer than its hyponyms and node 4.
    separated = torch.tensor([[0.0], [1.0], [3.0], [7.0], [100.0]])
    r = reconstruction(separated, h, "euclidean")
    assert (r.mean_rank, r.map) == (1.0, 1.0)
    # Reversed gaps: node 1's hyponym 2 is nearer than its hypernym 0.
    r = reconstruction(torch.tensor([[0.0], [4.0], [6.0], [7.0], [100.0]]), h, "euclidean")
    assert r.mean_rank > 1.0 and r.map < 1.0
    collapsed = torch.zeros(5, 2)
    r = reconstruction(collapsed, h, "euclidean")
    # All 4 other nodes tie with every hypernym: rank 1 + (4 - |P_u|), AP |P_u| / 4.
    ranks = [1 + 4 - k for k in (1, 2, 2, 3, 3, 3)]
    assert r.mean_rank == pytest.approx(np.mean(ranks))
    assert r.map == pytest.approx(np.mean([1 / 4, 2 / 4, 3 / 4]))


def test_reconstruction_errors():
    h = _hierarchy(3, {(1, 0)})
    with pytest.raises(ValueError, match=r"points must be \(3, D\)"):
        reconstruction(torch.zeros(4, 2), h, "euclidean")
    with pytest.raises(ValueError, match="points must be finite"):
        reconstruction(torch.tensor([[0.0], [float("nan")], [0.1]]), h, "euclidean")
    with pytest.raises(ValueError, match="unknown geometry 'lorentz'"):
        reconstruction(torch.zeros(3, 2), h, "lorentz")
    with pytest.raises(ValueError, match="chunk must be"):
        reconstruction(torch.zeros(3, 2), h, "euclidean", chunk=0)

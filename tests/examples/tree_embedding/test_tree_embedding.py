"""examples/tree_embedding: trees, metrics, one tiny training run per geometry, the report table."""

import sys
from collections import deque
from dataclasses import astuple, replace
from pathlib import Path

import numpy as np
import pytest
import torch

from hypgeo import poincare

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "tree_embedding"
sys.path.insert(0, str(EXAMPLE))

import scrutiny  # noqa: E402
from tree_embedding import embed as embed_module  # noqa: E402
from tree_embedding.combinatorial import largest_tau, sarkar_embedding  # noqa: E402
from tree_embedding.embed import GEOMETRIES, PRESETS, embed_tree, embedded_distances  # noqa: E402
from tree_embedding.embed import _learning_rate, _negatives, _Targets  # noqa: E402
from tree_embedding.metrics import distortion, mean_average_precision  # noqa: E402
from tree_embedding.report import SARKAR_RADII, default_trees, markdown_table, run_comparison  # noqa: E402
from tree_embedding.trees import Tree, balanced_tree, random_taxonomy  # noqa: E402


def _bfs_distances(tree):
    adj = [[] for _ in range(tree.n)]
    for a, b in tree.edges:
        adj[a].append(b)
        adj[b].append(a)
    out = np.full((tree.n, tree.n), -1)
    for s in range(tree.n):
        out[s, s] = 0
        queue = deque([s])
        while queue:
            a = queue.popleft()
            for b in adj[a]:
                if out[s, b] < 0:
                    out[s, b] = out[s, a] + 1
                    queue.append(b)
    return out


def test_balanced_tree_shape():
    t = balanced_tree(3, 4)
    assert t.n == 1 + 3 + 9 + 27 + 81
    assert t.depth.max() == 4
    assert np.bincount(t.parent[1:]).max() == 3


@pytest.mark.parametrize("tree", [balanced_tree(2, 5), random_taxonomy(120, seed=3)], ids=["balanced", "taxonomy"])
def test_distances_match_breadth_first_search(tree):
    np.testing.assert_array_equal(tree.distances(), _bfs_distances(tree))


def test_random_taxonomy_has_exact_size_and_is_deep_with_heavy_branching():
    t = random_taxonomy(2000, seed=2)
    assert t.n == 2000
    assert t.depth.max() >= 10
    children = np.bincount(t.parent[1:], minlength=t.n)
    assert children.max() >= 15 and (children == 1).sum() > 0


def test_tree_validation_errors():
    with pytest.raises(ValueError, match="node 0 must be the root"):
        Tree("bad", np.array([0, 0]))
    with pytest.raises(ValueError, match=r"parent\[2\] = 2 is not an earlier node"):
        Tree("bad", np.array([-1, 0, 2]))
    with pytest.raises(ValueError, match="branching must be"):
        balanced_tree(0, 3)
    with pytest.raises(ValueError, match="n_nodes must be"):
        random_taxonomy(1)


def test_metrics_of_the_tree_metric_itself_are_perfect():
    t = balanced_tree(2, 4)
    d = torch.as_tensor(t.distances(), dtype=torch.float64)
    assert mean_average_precision(d, t.closure()) < 1.0  # path length does not rank descendants first
    adjacency = d == 1
    assert mean_average_precision(d, adjacency) == pytest.approx(1.0)
    mean, worst = distortion(3.0 * d, t.distances())  # any global scale is free
    assert mean == pytest.approx(0.0, abs=1e-12) and worst == pytest.approx(1.0)


def test_closure_is_ancestor_or_descendant_and_a_separating_embedding_has_map_one():
    t = random_taxonomy(60, seed=1)
    dist, depth = t.distances(), t.depth
    closure = t.closure()
    # v is an ancestor or descendant of u exactly when the path between them is monotone in depth.
    np.testing.assert_array_equal(closure, (dist == np.abs(depth[:, None] - depth[None, :])) & (dist > 0))
    separating = torch.as_tensor(np.where(closure, 1.0, 2.0))
    assert mean_average_precision(separating, closure) == pytest.approx(1.0)


def test_metrics_of_a_bad_embedding_are_bad():
    t = balanced_tree(2, 5)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(t.n, 2, generator=g, dtype=torch.float64)
    d = torch.cdist(x, x)
    assert mean_average_precision(d, t.distances() == 1) < 0.3
    mean, worst = distortion(d, t.distances())
    assert mean > 0.2 and worst > 10


def test_metric_shape_errors():
    t = balanced_tree(2, 3)
    with pytest.raises(ValueError, match="must both be"):
        mean_average_precision(torch.zeros(4, 4), t.closure())
    with pytest.raises(ValueError, match="False diagonal"):
        mean_average_precision(torch.zeros(15, 15), np.ones((15, 15), dtype=bool))
    with pytest.raises(ValueError, match=r"dist must be \(15, 15\)"):
        distortion(torch.zeros(4, 4), t.distances())


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("loss", ["hypernym", "ranking", "stress"])
def test_tiny_training_lowers_the_loss_and_keeps_points_valid(geometry, loss):
    t = balanced_tree(2, 4)
    config = replace(PRESETS["tiny"], loss=loss)
    emb = embed_tree(t, t.distances(), geometry, config)
    assert emb.points.dtype == torch.float32 and emb.points.shape == (t.n, config.dim)
    assert np.mean(emb.losses[-10:]) < np.mean(emb.losses[:10])
    if geometry != "euclidean":
        assert (emb.points.double().norm(dim=-1) < 1).all()
    assert torch.isfinite(embedded_distances(emb)).all()


def test_learning_rate_is_reduced_during_burnin_then_decays_on_a_cosine():
    cfg = replace(PRESETS["full"], steps=1000, burnin=200, lr=0.1, burnin_lr_factor=0.1)
    assert _learning_rate(cfg, 0) == _learning_rate(cfg, 199) == pytest.approx(0.01)
    assert _learning_rate(cfg, 200) == pytest.approx(0.1)
    assert _learning_rate(cfg, 600) == pytest.approx(0.05)
    assert _learning_rate(cfg, 999) < 1e-5
    lrs = [_learning_rate(cfg, t) for t in range(200, 1000)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))


def test_burnin_negatives_follow_the_damped_descendant_counts():
    t = balanced_tree(2, 3)
    targets = _Targets.of(t, t.distances())
    cfg = replace(PRESETS["full"], edge_batch=4000, negatives=50)
    draws = _negatives(targets, torch.Generator().manual_seed(0), cfg, burnin=True).flatten()
    freq = torch.bincount(draws, minlength=t.n).double() / draws.numel()
    w = (1.0 + t.hypernyms().sum(0)) ** 0.75
    np.testing.assert_allclose(freq.numpy(), w / w.sum(), atol=0.003)  # 200k draws: std < 0.0011


@pytest.mark.parametrize("burnin", [False, True])
def test_hypernym_loss_equals_the_softmax_over_non_ancestors_brute_force(burnin):
    # Nickel-Kiela eq. 6 on the directed closure: positives are ancestors; a drawn w counts as a negative unless it
    # is u or an ancestor of u (descendants and unrelated nodes count). Checked term by term against a loop.
    t = random_taxonomy(60, seed=5)
    targets = _Targets.of(t, t.distances())
    hyper = t.hypernyms()
    points = torch.randn(t.n, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)

    def dist(x, y):
        return torch.linalg.vector_norm(x - y, dim=-1)

    cfg = replace(PRESETS["full"], edge_batch=64, negatives=20)
    loss = embed_module.LOSSES["hypernym"](dist, points, None, targets, torch.Generator().manual_seed(1), cfg, burnin)
    gen = torch.Generator().manual_seed(1)  # the same draws, in the loss's order: pairs, then negatives
    pick = torch.randint(targets.pairs.shape[0], (64,), generator=gen)
    w = _negatives(targets, gen, cfg, burnin)
    expected, masked, descendants = [], 0, 0
    for b in range(64):
        u, v = int(targets.pairs[pick[b], 1]), int(targets.pairs[pick[b], 0])
        assert hyper[u, v]  # the positive is an ancestor of u
        keep = [int(x) for x in w[b] if x != u and not hyper[u, x]]
        masked += cfg.negatives - len(keep)
        descendants += sum(hyper[x, u] for x in keep)
        terms = torch.stack([-dist(points[u], points[v])] + [-dist(points[u], points[x]) for x in keep])
        expected.append(torch.logsumexp(terms, 0) + dist(points[u], points[v]))
    assert masked > 0 and descendants > 0  # both cases occur in these draws
    torch.testing.assert_close(loss, torch.stack(expected).mean(), rtol=1e-12, atol=0)


def test_embed_errors():
    t = balanced_tree(2, 3)
    with pytest.raises(ValueError, match="unknown geometry 'lorentz'"):
        embed_tree(t, t.distances(), "lorentz", PRESETS["tiny"])
    with pytest.raises(ValueError, match="unknown loss 'hinge'"):
        embed_tree(t, t.distances(), "hypgeo", replace(PRESETS["tiny"], loss="hinge"))
    with pytest.raises(ValueError, match=r"burnin must be an int in \[0, steps=80\]"):
        embed_tree(t, t.distances(), "hypgeo", replace(PRESETS["tiny"], burnin=81))
    with pytest.raises(ValueError, match=r"tree_dist must be \(15, 15\)"):
        embed_tree(t, np.zeros((3, 3)), "hypgeo", PRESETS["tiny"])


def test_report_table_has_a_row_per_run():
    config = replace(PRESETS["tiny"], steps=5, burnin=2)
    rows = run_comparison(default_trees(tiny=True), (2,), config)
    assert len(rows) == 2 * (len(GEOMETRIES) + len(SARKAR_RADII))
    table = markdown_table(rows, config)
    assert table.count("\n| ") == 2 + len(rows) - 1  # header + separator lines start with "|"
    for geometry in [*GEOMETRIES, "sarkar float32", "sarkar float64"]:
        assert f"| {geometry} |" in table
    sarkar = [r for r in rows if r.geometry == "sarkar float64"]
    assert all(r.map_edges == pytest.approx(1.0) and r.worst_distortion < 1.5 for r in sarkar)
    command = "python examples/tree_embedding/bench.py --x"
    assert f"Written by `{command}`" in markdown_table(rows, config, command)
    # The same rows from two worker processes (every training seeds its own generator), wall times aside.
    parallel = run_comparison(default_trees(tiny=True), (2,), config, jobs=2)
    # Same labels exactly; same numbers to 1e-6 relative (NaN tau / radius equal NaN). Bit equality held in fresh
    # processes but not inside the full suite, where a value differed in its 9th digit (cause not found: some
    # state of the calling process that the spawned workers do not inherit).
    for got, want in zip(parallel, rows, strict=True):
        g, w = astuple(replace(got, seconds=0.0)), astuple(replace(want, seconds=0.0))
        assert g[:3] == w[:3]
        np.testing.assert_allclose(np.array(g[3:], dtype=float), np.array(w[3:], dtype=float), rtol=1e-6)
    with pytest.raises(ValueError, match="jobs must be an int >= 1, got 0"):
        run_comparison(default_trees(tiny=True), (2,), config, jobs=0)


@pytest.mark.benchmark
def test_full_benchmark_writes_the_table(tmp_path):
    import bench

    out = tmp_path / "results.md"
    assert bench.main(["--out", str(out)]) == 0
    assert "| hypgeo |" in out.read_text()


@pytest.mark.parametrize("tree", [balanced_tree(3, 3), random_taxonomy(80, seed=4)], ids=["balanced", "taxonomy"])
def test_sarkar_edges_have_length_tau_and_edges_at_a_node_are_evenly_spread(tree):
    tau = 2.0
    x = sarkar_embedding(tree, tau)
    assert x.dtype == torch.float64 and x.shape == (tree.n, 2) and (x.norm(dim=-1) < 1).all()
    e = torch.as_tensor(tree.edges)
    lengths = poincare.dist(x[e[:, 0]], x[e[:, 1]])
    torch.testing.assert_close(lengths, torch.full((tree.n - 1,), tau, dtype=torch.float64), rtol=1e-9, atol=0)
    # At every node, the neighbours' directions (seen with the node moved to the origin) are 2 pi / degree apart.
    for u in range(tree.n):
        nbrs = [int(v) for v in np.flatnonzero(tree.adjacency()[u])]
        z = poincare.mobius_add(-x[u].expand(len(nbrs), 2), x[nbrs])
        angles = np.sort(np.mod(np.arctan2(z[:, 1].numpy(), z[:, 0].numpy()), 2 * np.pi))
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
        np.testing.assert_allclose(gaps, 2 * np.pi / len(nbrs), atol=1e-8)


def test_sarkar_distortion_falls_with_tau_and_reconstructs_the_edges():
    t = balanced_tree(2, 5)
    worst = []
    for tau in (0.5, 1.0, 2.0, 4.0):
        d = poincare.cdist(sarkar_embedding(t, tau), sarkar_embedding(t, tau))
        worst.append(distortion(d, t.distances())[1])
    assert all(a > b for a, b in zip(worst, worst[1:])) and worst[-1] < 1.5
    d = poincare.cdist(sarkar_embedding(t, 4.0), sarkar_embedding(t, 4.0))
    assert mean_average_precision(d, t.adjacency()) == pytest.approx(1.0)


def test_sarkar_errors_and_tau_bound():
    t = balanced_tree(2, 4)
    with pytest.raises(ValueError, match="tau must be > 0"):
        sarkar_embedding(t, 0.0)
    assert largest_tau(t, 16.0) == 4.0
    with pytest.raises(ValueError, match="radius must be > 0"):
        largest_tau(t, -1.0)


def test_hypernyms_and_adjacency_targets():
    t = random_taxonomy(50, seed=3)
    h, adj = t.hypernyms(), t.adjacency()
    np.testing.assert_array_equal(h | h.T, t.closure())
    assert not (h & h.T).any()
    np.testing.assert_array_equal(adj, t.distances() == 1)


def test_default_preset_is_the_papers_reconstruction_setting():
    # The former default (loss 'ranking' on the symmetric closure, 10 negatives, no burn-in) is what made Euclidean
    # look as good as the ball (see README); the benchmark now trains what it scores first.
    full = PRESETS["full"]
    assert (full.loss, full.negatives) == ("hypernym", 50)
    assert 0 < full.burnin < full.steps and full.burnin_lr_factor < 1


def test_scrutiny_goes_from_the_former_default_to_the_benchmark_default():
    configs = scrutiny.settings_configs(PRESETS["full"])
    assert configs[0][1] == replace(PRESETS["full"], dim=2, loss="ranking", negatives=10, burnin=0)
    assert configs[-1][1] == replace(PRESETS["full"], dim=2)  # the last row is results.md's 2-d balanced row
    assert len({cfg for _, cfg in configs}) == len(configs)
    for (label, cfg), (_, knobs, share, budget) in zip(configs, scrutiny.SETTINGS):
        assert cfg.steps == budget * PRESETS["full"].steps and cfg.burnin == int(share * cfg.steps), label


def test_scrutiny_argument_errors():
    for bad in (["--jobs", "0"], ["--steps", "0"], ["--geometries", "lorentz"]):
        with pytest.raises(SystemExit):
            scrutiny.main(bad)


def test_default_training_puts_the_ball_far_ahead_of_euclidean_on_the_hypernym_reconstruction():
    # Balanced binary tree of depth 6 in 2-d, the full preset shortened to 300 steps (burn-in 60). Measured: hypgeo
    # MAP (hypernyms) 0.775, Euclidean 0.403; the former default (loss 'ranking', 10 negatives, no burn-in) gave
    # hypgeo 0.561 on the same budget.
    t = balanced_tree(2, 6)
    td = t.distances()
    cfg = replace(PRESETS["full"], steps=300, burnin=60)
    maps = {g: mean_average_precision(embedded_distances(embed_tree(t, td, g, cfg)), t.hypernyms())
            for g in ("hypgeo", "euclidean")}
    assert maps["hypgeo"] > 0.7 and maps["hypgeo"] > maps["euclidean"] + 0.3, maps

"""FPS, ball query and set abstraction against brute-force references."""

import numpy as np
import pytest
import torch

from hypliloc.model.pointnet2 import (
    GroupAll,
    SetAbstraction,
    SharedMLP,
    ball_query,
    farthest_point_sample,
    gather_points,
)


def fps_reference(xyz: np.ndarray, k: int) -> list[int]:
    """Textbook FPS on one cloud, start at 0, ties to the lowest index; float64."""
    chosen = [0]
    nearest = np.full(len(xyz), np.inf)
    for _ in range(k - 1):
        nearest = np.minimum(nearest, ((xyz - xyz[chosen[-1]]) ** 2).sum(-1))
        chosen.append(int(np.argmax(nearest)))
    return chosen


def ball_reference(xyz: np.ndarray, centre: np.ndarray, radius: float, nsample: int) -> list[int]:
    """The CUDA kernel's rule, one centroid: scan in index order, keep the first nsample inside, pad."""
    found = np.flatnonzero(np.linalg.norm(xyz.astype(np.float64) - centre, axis=1) < radius)[:nsample].tolist()
    if not found:
        return [0] * nsample
    return found + [found[0]] * (nsample - len(found))


@pytest.mark.parametrize("batch,n,k", [(1, 50, 1), (3, 200, 17), (2, 513, 64)])
def test_fps_matches_reference(batch, n, k):
    g = torch.Generator().manual_seed(n)
    xyz = torch.randn(batch, n, 3, generator=g) * 25.0
    got = farthest_point_sample(xyz, k)
    assert got.shape == (batch, k) and got.dtype == torch.long
    for b in range(batch):
        assert got[b].tolist() == fps_reference(xyz[b].double().numpy(), k)


def test_fps_of_fps_ordered_points_is_the_prefix():
    xyz = torch.randn(2, 300, 3) * 10
    ordered = gather_points(xyz, farthest_point_sample(xyz, 300))
    assert torch.equal(farthest_point_sample(ordered, 40), torch.arange(40).expand(2, 40))


def test_fps_indices_are_distinct_and_spread():
    xyz = torch.rand(1, 400, 3)
    idx = farthest_point_sample(xyz, 100)[0]
    assert len(set(idx.tolist())) == 100


@pytest.mark.parametrize("radius,nsample", [(0.3, 8), (1.0, 16), (5.0, 4), (1e-4, 5)])
def test_ball_query_matches_reference(radius, nsample):
    g = torch.Generator().manual_seed(7)
    xyz = torch.randn(2, 120, 3, generator=g)
    centroids = torch.cat([xyz[:, :10], torch.randn(2, 5, 3, generator=g)], dim=1)
    got = ball_query(xyz, centroids, radius, nsample)
    assert got.shape == (2, 15, nsample)
    for b in range(2):
        for j in range(15):
            want = ball_reference(xyz[b].numpy(), centroids[b, j].numpy(), radius, nsample)
            assert got[b, j].tolist() == want, (b, j)


def test_ball_query_in_cache_sized_chunks_matches_reference():
    # 4096 points: the CPU path cuts the 100 centroids into chunks of 32
    g = torch.Generator().manual_seed(3)
    xyz = torch.randn(1, 4096, 3, generator=g) * 20.0
    got = ball_query(xyz, xyz[:, :100], 4.0, 24)
    for j in range(100):
        assert got[0, j].tolist() == ball_reference(xyz[0].numpy(), xyz[0, j].numpy(), 4.0, 24), j


def test_ball_query_takes_first_not_nearest():
    # points 0..3 all inside; the nearest two are 2 and 3 but the kernel keeps 0 and 1
    xyz = torch.tensor([[[0.9, 0, 0], [0.8, 0, 0], [0.1, 0, 0], [0.0, 0, 0], [5.0, 0, 0]]])
    got = ball_query(xyz, torch.zeros(1, 1, 3), radius=1.0, nsample=2)
    assert got.tolist() == [[[0, 1]]]


def test_ball_query_empty_ball_gives_zeros():
    xyz = torch.rand(1, 20, 3)
    got = ball_query(xyz, torch.full((1, 1, 3), 100.0), radius=0.5, nsample=3)
    assert got.tolist() == [[[0, 0, 0]]]


def test_neighbours_ignore_bfloat16_autocast():
    xyz = torch.randn(2, 256, 3) * 30
    plain = farthest_point_sample(xyz, 32)
    cent = gather_points(xyz, plain)
    ball = ball_query(xyz, cent, 8.0, 12)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert torch.equal(farthest_point_sample(xyz, 32), plain)
        assert torch.equal(ball_query(xyz, cent, 8.0, 12), ball)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda: farthest_point_sample(torch.rand(1, 5, 3), 6), "k = 6"),
        (lambda: farthest_point_sample(torch.rand(1, 5, 2), 2), r"\(1, 5, 2\)"),
        (lambda: ball_query(torch.rand(1, 5, 3), torch.rand(1, 2, 3), 0.0, 2), "radius"),
        (lambda: ball_query(torch.rand(1, 5, 3), torch.rand(1, 2, 3), 1.0, 9), "nsample = 9"),
        (lambda: ball_query(torch.rand(2, 5, 3), torch.rand(1, 2, 3), 1.0, 2), "batch"),
        (lambda: SetAbstraction(4, 1.0, 2, 0, (8,), sampling="random"), "random"),
        (lambda: SetAbstraction(40, 1.0, 2, 0, (8,))(torch.rand(1, 10, 3), None), "at least 40"),
    ],
)
def test_errors_name_the_value(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_gather_points():
    values = torch.arange(2 * 4 * 2.0).view(2, 4, 2)
    index = torch.tensor([[[3, 0]], [[1, 1]]])
    got = gather_points(values, index)
    assert got.shape == (2, 1, 2, 2)
    assert torch.equal(got[0, 0, 0], values[0, 3]) and torch.equal(got[1, 0, 1], values[1, 1])


def test_set_abstraction_matches_a_loop_over_centroids():
    torch.manual_seed(0)
    sa = SetAbstraction(6, 0.8, 5, 4, (8, 16)).eval()
    xyz, feats = torch.randn(2, 50, 3), torch.randn(2, 50, 4)
    cent, out = sa(xyz, feats)
    assert cent.shape == (2, 6, 3) and out.shape == (2, 6, 16)
    idx = farthest_point_sample(xyz, 6)
    for b in range(2):
        for j in range(6):
            c = xyz[b, idx[b, j]]
            nb = ball_reference(xyz[b].numpy(), c.numpy(), 0.8, 5)
            rows = torch.cat([xyz[b, nb] - c, feats[b, nb]], dim=-1)
            assert torch.allclose(out[b, j], sa.mlp(rows).amax(0), atol=1e-5)


def test_prefix_sampling_equals_fps_on_ordered_points():
    torch.manual_seed(1)
    xyz = torch.randn(2, 200, 3)
    xyz = gather_points(xyz, farthest_point_sample(xyz, 200))
    fps = SetAbstraction(20, 1.0, 8, 0, (8,), sampling="fps").eval()
    prefix = SetAbstraction(20, 1.0, 8, 0, (8,), sampling="prefix").eval()
    prefix.load_state_dict(fps.state_dict())
    for a, b in zip(fps(xyz, None), prefix(xyz, None)):
        assert torch.equal(a, b)


def test_group_all_shape():
    out = GroupAll(5, (8, 12))(torch.randn(3, 7, 3), torch.randn(3, 7, 5))
    assert out.shape == (3, 7, 12)


@pytest.mark.parametrize("lead", [(2, 7), (1, 6), (1, 3)])  # 14 rows: both layers folded; 6: the first; 3: none
def test_shared_mlp_folded_batch_norm_computes_the_eval_mlp(lead):
    torch.manual_seed(0)
    mlp = SharedMLP(5, (8, 6))
    for _ in range(3):
        mlp(torch.randn(4, 7, 5) * 3 + 1)  # train mode: running statistics move away from (0, 1)
    mlp.eval()
    x = torch.randn(*lead, 5)
    want = x.reshape(-1, 5)
    for linear, norm in zip(mlp.linears, mlp.norms):
        want = torch.relu(norm(linear(want)))
    assert torch.equal(mlp(x), want.view(*lead, 6))  # unfolded: the batch norms themselves
    with torch.no_grad():
        assert torch.allclose(mlp.fold_batch_norm()(x), want.view(*lead, 6), atol=1e-5)
    with pytest.raises(RuntimeError, match="needs eval mode"):
        mlp.train().fold_batch_norm()

import numpy as np
import pytest

from hypliloc.data.sampling import farthest_point_sampling, random_sampling


def brute_force_fps(points, k, start):
    """The definition, literally: each step recomputes the distance to every chosen point."""
    chosen = [start]
    for _ in range(k - 1):
        d = ((points[:, None, :3] - points[None, chosen, :3]) ** 2).sum(-1).min(axis=1)
        chosen.append(int(np.argmax(d)))
    return np.array(chosen)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_matches_brute_force(seed):
    # Coordinates on a 1/64 grid are exact in float32, so distances are exact and the argmax ties identical.
    pts = np.round(np.random.default_rng(seed).normal(size=(500, 4)) * 64) / 64
    for start in (0, 123):
        np.testing.assert_array_equal(farthest_point_sampling(pts, 60, start=start), brute_force_fps(pts, 60, start))


def test_fps_known_layout_and_ties():
    # Centre and square corners, starting at corner 1: the opposite corner 3 first (squared distance 8), then the
    # two remaining corners tie at 4 (the lower index, 2, wins), then corner 4, then the centre.
    pts = np.array([[0, 0, 0], [1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]], dtype=np.float64)
    np.testing.assert_array_equal(farthest_point_sampling(pts, 5, start=1), [1, 3, 2, 4, 0])
    np.testing.assert_array_equal(farthest_point_sampling(pts, 2), [0, 1])
    # k = N returns every index once.
    assert sorted(farthest_point_sampling(pts, 5, start=2)) == [0, 1, 2, 3, 4]


def test_fps_errors():
    pts = np.zeros((10, 3))
    with pytest.raises(ValueError, match="cannot sample 11 points from a scan of 10"):
        farthest_point_sampling(pts, 11)
    with pytest.raises(ValueError, match="start index 10"):
        farthest_point_sampling(pts, 3, start=10)
    with pytest.raises(ValueError, match=r"\(N, 3\+\)"):
        farthest_point_sampling(np.zeros((10, 2)), 3)


def test_random_sampling_distinct_and_seeded():
    pts = np.zeros((1000, 3))
    a = random_sampling(pts, 100, np.random.default_rng(5))
    b = random_sampling(pts, 100, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a)) == 100 and np.all(np.diff(a) > 0)
    with pytest.raises(ValueError, match="cannot sample"):
        random_sampling(pts, 1001, np.random.default_rng(0))


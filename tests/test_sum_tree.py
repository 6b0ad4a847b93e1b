"""The sum tree against a brute-force prefix search on random priorities."""
import numpy as np
import pytest

from replay.sum_tree import SumTree


@pytest.mark.parametrize("size", [1, 5, 64, 1000])
def test_find_matches_a_brute_force_prefix_search(size):
    rng = np.random.default_rng(size)
    tree = SumTree(size)
    weights = np.zeros(size)
    for _ in range(20):
        idx = rng.integers(0, size, rng.integers(1, size + 1))
        values = rng.random(len(idx)) * rng.choice([0.0, 1.0, 100.0], len(idx))
        tree.set(idx, values)
        for i, v in zip(idx, values):  # repeats: the last value wins
            weights[i] = v
        assert tree.total == pytest.approx(weights.sum())
        np.testing.assert_allclose(tree.get(np.arange(size)), weights)
        if weights.sum() == 0:
            continue
        mass = rng.random(200) * weights.sum()
        cum = np.cumsum(weights)
        expected = np.searchsorted(cum, mass, side="right")  # first leaf whose range holds it
        got = tree.find(mass)
        # Float sums may put a mass right on a boundary: then either neighbour is right.
        ok = (got == expected) | np.isclose(mass, cum[np.minimum(got, size - 1)] - weights[got])
        assert ok.all(), (mass[~ok], got[~ok], expected[~ok])
        assert (weights[got] > 0).all(), "a leaf of weight 0 is never found"

"""A sum tree over ring slots, for proportional prioritized sampling (vectorized numpy)."""
from __future__ import annotations

import numpy as np


class SumTree:
    """Leaf i holds a non-negative weight; sampling picks leaves in proportion to them."""

    def __init__(self, size: int) -> None:
        self._leaves = 1 << max(0, (size - 1).bit_length())
        self._tree = np.zeros(2 * self._leaves, np.float64)

    @property
    def total(self) -> float:
        return float(self._tree[1])

    def get(self, idx: np.ndarray) -> np.ndarray:
        return self._tree[self._leaves + np.asarray(idx)]

    def set(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``idx`` (repeats: the last value wins) and refresh their ancestors."""
        node = self._leaves + np.asarray(idx, np.int64)
        if node.size == 0:
            return
        self._tree[node] = values
        node = np.unique(node >> 1)
        while node[0] >= 1:
            self._tree[node] = self._tree[2 * node] + self._tree[2 * node + 1]
            if node[0] == 1:
                break
            node = np.unique(node >> 1)

    def find(self, mass: np.ndarray) -> np.ndarray:
        """For each value in [0, total), the leaf whose cumulative range contains it."""
        node = np.ones(len(mass), np.int64)
        mass = np.array(mass, np.float64)
        while node[0] < self._leaves:
            left = self._tree[2 * node]
            right = mass >= left
            mass -= np.where(right, left, 0.0)
            node = 2 * node + right
        return node - self._leaves

    def state(self) -> np.ndarray:
        return self._tree

    def load(self, tree: np.ndarray) -> None:
        if tree.shape != self._tree.shape:
            raise ValueError("sum tree of another size")
        self._tree[:] = tree

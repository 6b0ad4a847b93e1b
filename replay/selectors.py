"""Which stored transitions a batch is drawn from (Reverb's selectors): uniform or by priority.

A selector sees the ring through ``Ring``, the few questions it asks of it, and hears of
every slot written or freed from the table.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from .sum_tree import SumTree

_REJECTION_ROUNDS = 8


class Ring(Protocol):
    """What a selector may ask of the storage (``storage.FrameRing``)."""

    slots: int

    @property
    def size(self) -> int: ...

    @property
    def id_span(self) -> tuple[int, int]: ...

    def slot_of(self, ids: np.ndarray) -> np.ndarray: ...

    def sampleable(self, slot: np.ndarray) -> np.ndarray: ...

    def sampleable_slots(self) -> np.ndarray: ...

    def held(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class Selector(Protocol):
    """Draws slots for a batch, and keeps whatever it needs in step with the ring."""

    prioritized: bool

    def draw(self, batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Slots of ``batch`` transitions and the probability with which each was drawn."""

    def inserted(self, slots: np.ndarray, transitions: np.ndarray) -> None:
        """Slots written; ``transitions`` says which hold a transition."""

    def freed(self, slots: np.ndarray) -> None:
        """Slots whose frames were evicted."""

    def update(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        """New priorities of transitions (by id); returns how many are still held."""

    def state(self) -> tuple[dict, dict]:
        """What a snapshot keeps: scalar fields and arrays."""

    def restore(self, meta: dict, arrays) -> None:
        """Takes back what ``state`` gave."""


class Uniform:
    """Every sampleable transition equally likely, drawn with replacement."""

    prioritized = False

    def __init__(self, ring: Ring) -> None:
        self.ring = ring

    def draw(self, batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        return self.slots(batch, rng), np.full(batch, 1.0 / self.ring.size)

    def slots(self, batch: int, rng: np.random.Generator) -> np.ndarray:
        """``batch`` sampleable slots, uniformly: ids drawn from the span held, those that
        are no sampleable transition redrawn."""
        ring = self.ring
        lo, hi = ring.id_span
        accept = ring.size / (hi - lo)
        if accept >= 0.25:
            draws = int(batch / accept * 1.25) + 16
            got: list[np.ndarray] = []
            have = 0
            for _ in range(_REJECTION_ROUNDS):
                slot = ring.slot_of(rng.integers(lo, hi, size=draws))
                slot = slot[ring.sampleable(slot)]
                got.append(slot)
                have += len(slot)
                if have >= batch:
                    return np.concatenate(got)[:batch]
        # Few sampleable transitions in the window: list them instead of rejecting.
        valid = ring.sampleable_slots()
        return valid[rng.integers(0, len(valid), size=batch)]

    def inserted(self, slots: np.ndarray, transitions: np.ndarray) -> None:
        pass

    def freed(self, slots: np.ndarray) -> None:
        pass

    def update(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        return 0

    def state(self) -> tuple[dict, dict]:
        return {}, {}

    def restore(self, meta: dict, arrays) -> None:
        pass


class Prioritized:
    """Proportional prioritized sampling: transition i with probability p_i^alpha / sum.

    New transitions get the highest priority seen so far; evicted ones get 0.
    """

    prioritized = True

    def __init__(self, ring: Ring, alpha: float) -> None:
        self.ring = ring
        self._uniform = Uniform(ring)  # for the draws left after its rejection rounds
        self.alpha = alpha
        self._tree = SumTree(ring.slots)
        self._max_priority = 1.0

    def draw(self, batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Slots drawn in proportion to their priority; stale leaves are zeroed and redrawn."""
        out = np.empty(batch, np.int64)
        todo = np.arange(batch)
        for _ in range(_REJECTION_ROUNDS):
            total = self._tree.total
            if total <= 0:
                break
            # Stratified: one draw in each of len(todo) equal slices of the total mass.
            mass = (np.arange(len(todo)) + rng.random(len(todo))) * (total / len(todo))
            slot = self._tree.find(np.minimum(mass, np.nextafter(total, 0)))
            ok = self.ring.sampleable(slot) & (self._tree.get(slot) > 0)
            out[todo[ok]] = slot[ok]
            if not ok.all():
                self._tree.set(slot[~ok], 0.0)  # a transition whose older frames are gone
            todo = todo[~ok]
            if len(todo) == 0:
                break
        if len(todo):
            out[todo] = self._uniform.slots(len(todo), rng)
        return out, self._tree.get(out) / self._tree.total

    def inserted(self, slots: np.ndarray, transitions: np.ndarray) -> None:
        self._tree.set(slots, np.where(transitions, self._max_priority ** self.alpha, 0.0))

    def freed(self, slots: np.ndarray) -> None:
        self._tree.set(slots, 0.0)

    def update(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        slot, held = self.ring.held(ids)
        if held.any():
            p = np.asarray(priorities, np.float64)[held]
            self._max_priority = max(self._max_priority, float(p.max()))
            self._tree.set(slot[held], p ** self.alpha)
        return int(held.sum())

    def state(self) -> tuple[dict, dict]:
        return {"max_priority": self._max_priority}, {"tree": self._tree.state()}

    def restore(self, meta: dict, arrays) -> None:
        self._tree.load(arrays["tree"])
        self._max_priority = meta["max_priority"]

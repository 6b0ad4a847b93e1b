"""Frame-deduplicated replay storage: one ring of frames shared by all actors."""
from __future__ import annotations

import numpy as np

from proto.messages import FRAME_H, FRAME_W, STACK, Batch

NO_ACTION = 255
"""``Batch.next_actions`` value where the next action is unknown or the episode ended."""

_REJECTION_ROUNDS = 8


class FrameRing:
    """The newest transitions of many actors, each frame stored once.

    Every stored frame gets a write id ``wid`` (0, 1, 2, ...) and lives in slot
    ``wid % slots``; the frames held are exactly the wids in ``[oldest, next_wid)``.
    Per slot it keeps the wids of the STACK-frame stack ending at that frame (padded at
    the start of the episode by repeating its first frame) and, for a transition,
    ``need``: the oldest wid its s and s' use. A transition can be sampled iff
    ``need >= oldest``; every slot that holds no transition has ``need < oldest``.
    """

    def __init__(self, capacity: int, headroom: int | None = None) -> None:
        if headroom is None:
            headroom = capacity // 32 + 64
        if capacity < 1 or headroom < 0:
            raise ValueError(f"capacity {capacity}, headroom {headroom}")
        self._capacity = capacity
        self._slots = slots = capacity + headroom
        self._frames = np.zeros((slots, FRAME_H, FRAME_W), np.uint8)
        self._stack = np.zeros((slots, STACK), np.int64)
        self._need = np.full(slots, -1, np.int64)  # -1: not a transition
        self._next = np.full(slots, -1, np.int64)  # wid of the episode's next frame, -1: none
        self._actions = np.zeros(slots, np.uint8)
        self._rewards = np.zeros(slots, np.float32)
        self._terminals = np.zeros(slots, np.uint8)
        self._epsilons = np.zeros(slots, np.float32)
        self._oldest = 0
        self._next_wid = 0
        self._held = 0  # transitions whose own frame is held, sampleable or not
        self._last: dict[str, int] = {}  # actor -> wid of its newest frame
        self._size: int | None = 0  # cached until the next add

    @property
    def capacity(self) -> int:
        """The number of transitions asked to be kept."""
        return self._capacity

    @property
    def size(self) -> int:
        """The number of transitions that can be sampled now."""
        if self._size is None:
            self._size = int(np.count_nonzero(self._need >= self._oldest))
        return self._size

    def nbytes(self) -> int:
        """Bytes held by the numpy arrays."""
        return sum(a.nbytes for a in (self._frames, self._stack, self._need, self._next,
                                      self._actions, self._rewards, self._terminals,
                                      self._epsilons))

    def add(self, actor: str, frames: np.ndarray, first: np.ndarray, actions: np.ndarray,
            rewards: np.ndarray, terminals: np.ndarray, epsilons: np.ndarray,
            continues: bool = True) -> int:
        """Store one chunk of ``actor``'s steps; return the number of transitions added.

        ``continues=False`` says steps were lost since the actor's previous chunk, so its
        first frame does not follow the previous one. A chunk longer than the ring keeps
        only its newest steps, as if the older ones were lost.
        """
        n = len(first)
        if not (len(frames) == len(actions) == len(rewards) == len(terminals)
                == len(epsilons) == n):
            raise ValueError("chunk arrays differ in length")
        if n > self._slots:
            cut = n - self._slots
            frames, first, actions = frames[cut:], first[cut:], actions[cut:]
            rewards, terminals, epsilons = rewards[cut:], terminals[cut:], epsilons[cut:]
            n, continues = self._slots, False
        if n == 0:
            return 0
        slots, base = self._slots, self._next_wid
        self._evict_before(base + n - self._slots)

        first_l = first.tolist()
        # A reset frame's terminal flag is unused; store 0 so that it never breaks a link.
        ends = np.where(first != 0, 0, terminals).astype(np.uint8)
        ends_l = ends.tolist()
        prev = self._last.get(actor, -1) if continues else -1
        if prev >= 0 and (prev < self._oldest or self._terminals[prev % slots]):
            prev = -1
        prev_stack = self._stack[prev % slots].tolist() if prev >= 0 else []
        stacks: list[list[int]] = []
        need: list[int] = []
        preds: list[int] = []
        succs: list[int] = []
        for i in range(n):
            wid = base + i
            if first_l[i] or prev < 0:
                stack = [wid] * STACK
                need.append(-1)
            else:
                stack = prev_stack[1:] + [wid]
                need.append(prev_stack[0])
                preds.append(prev)
                succs.append(wid)
            prev = -1 if ends_l[i] else wid
            prev_stack = stack
            stacks.append(stack)

        idx = np.arange(base, base + n) % slots
        self._frames[idx] = frames
        self._stack[idx] = stacks
        self._need[idx] = need
        self._next[idx] = -1
        self._actions[idx] = actions
        self._rewards[idx] = rewards
        self._terminals[idx] = ends
        self._epsilons[idx] = epsilons
        if preds:
            self._next[np.asarray(preds) % slots] = succs
        self._next_wid = base + n
        self._last[actor] = base + n - 1
        self._held += len(succs)
        self._evict_excess()
        self._size = None
        return len(succs)

    def sample(self, batch: int, rng: np.random.Generator) -> Batch:
        """``batch`` transitions drawn uniformly with replacement; empty if none are held."""
        if self.size == 0 or batch <= 0:
            return _empty_batch()
        sel = self._draw(batch, rng)
        chain = np.empty((batch, STACK + 1), np.int64)
        chain[:, 0] = self._need[sel]
        chain[:, 1:] = self._stack[sel]
        terminals = self._terminals[sel]
        nxt = self._next[sel]
        # A terminal frame never gets a next frame, and a next frame is newer than its
        # transition, so it is held whenever the transition is.
        has_next = nxt >= 0
        nslot = nxt % self._slots
        epsilons = self._epsilons[sel]
        return Batch(
            frames=self._frames[chain % self._slots],
            actions=self._actions[sel],
            rewards=self._rewards[sel],
            terminals=terminals,
            next_actions=np.where(has_next, self._actions[nslot], NO_ACTION).astype(np.uint8),
            next_epsilons=np.where(has_next, self._epsilons[nslot], epsilons).astype(np.float32),
        )

    def _draw(self, batch: int, rng: np.random.Generator) -> np.ndarray:
        """Slots of ``batch`` sampleable transitions, uniform with replacement."""
        window = self._next_wid - self._oldest
        accept = self.size / window
        if accept >= 0.25:
            draws = int(batch / accept * 1.25) + 16
            got: list[np.ndarray] = []
            have = 0
            for _ in range(_REJECTION_ROUNDS):
                slot = rng.integers(self._oldest, self._next_wid, size=draws) % self._slots
                slot = slot[self._need[slot] >= self._oldest]
                got.append(slot)
                have += len(slot)
                if have >= batch:
                    return np.concatenate(got)[:batch]
        # Few sampleable transitions in the window: list them instead of rejecting.
        valid = np.flatnonzero(self._need >= self._oldest)
        return valid[rng.integers(0, len(valid), size=batch)]

    def _evict_excess(self) -> None:
        """Drop the oldest frames until at most ``capacity`` transitions are held."""
        while self._held > self._capacity:
            excess = self._held - self._capacity
            # Reset frames are few, so the excess-th oldest transition is usually close.
            end = min(self._next_wid, self._oldest + 2 * excess + 64)
            pos = np.flatnonzero(self._need[np.arange(self._oldest, end) % self._slots] >= 0)
            if len(pos) >= excess:
                end = self._oldest + int(pos[excess - 1]) + 1
            self._evict_before(end)

    def _evict_before(self, wid: int) -> None:
        """Drop every frame older than ``wid``."""
        if wid <= self._oldest:
            return
        idx = np.arange(self._oldest, wid) % self._slots
        self._held -= int(np.count_nonzero(self._need[idx] >= 0))
        self._oldest = wid


def _empty_batch() -> Batch:
    return Batch(frames=np.zeros((0, STACK + 1, FRAME_H, FRAME_W), np.uint8),
                 actions=np.zeros(0, np.uint8), rewards=np.zeros(0, np.float32),
                 terminals=np.zeros(0, np.uint8), next_actions=np.zeros(0, np.uint8),
                 next_epsilons=np.zeros(0, np.float32))

"""Frame-deduplicated replay storage: one ring of frames shared by all actors.

Storage only: it holds frames and transitions, links them into episodes, evicts the
oldest and gathers batches from the slots a selector (``selectors.py``) picks.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from proto.messages import FRAME_H, FRAME_W, STACK, UNKNOWN_ACTION, Batch


class Written(NamedTuple):
    """What one ``FrameRing.add`` did to the ring's slots, in order: the slots it freed to
    make room, the slots it wrote (and which of them hold a transition), the slots it freed
    after them to keep to its capacity."""

    added: int  # transitions added
    freed_before: np.ndarray
    slots: np.ndarray
    transitions: np.ndarray
    freed_after: np.ndarray


_NO_SLOTS = np.zeros(0, np.int64)


class FrameRing:
    """The newest transitions of many actors, each frame stored once.

    Every stored frame gets a write id ``wid`` (0, 1, 2, ...) and lives in slot
    ``wid % slots``; the frames held are exactly the wids in ``[oldest, next_wid)``.
    Per slot it keeps the wids of the STACK-frame stack ending at that frame (padded at
    the start of the episode by repeating its first frame) and, for a transition,
    ``need``: the oldest wid its s and s' use. A transition can be sampled iff
    ``need >= oldest``; every slot that holds no transition has ``need < oldest``.
    """

    ARRAYS = ("_frames", "_stack", "_need", "_next", "_actions", "_rewards", "_terminals",
              "_epsilons")

    def __init__(self, capacity: int, headroom: int | None = None) -> None:
        if capacity < 1 or (headroom is not None and headroom < 0):
            raise ValueError(f"capacity {capacity}, headroom {headroom}")
        self._capacity = capacity
        self.slots = slots = self.slots_for(capacity, headroom)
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

    @staticmethod
    def slots_for(capacity: int, headroom: int | None = None) -> int:
        """Frame slots of a ring that keeps ``capacity`` transitions: headroom holds the
        frames that are no transition (each episode's reset frame)."""
        return capacity + (capacity // 32 + 64 if headroom is None else headroom)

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

    @property
    def id_span(self) -> tuple[int, int]:
        """The wids of the frames held: ``[oldest, newest + 1)``."""
        return self._oldest, self._next_wid

    def slot_of(self, ids: np.ndarray) -> np.ndarray:
        """The slots of frame ids (wids)."""
        return np.asarray(ids, np.int64) % self.slots

    def nbytes(self) -> int:
        """Bytes held by the numpy arrays."""
        return sum(getattr(self, name).nbytes for name in self.ARRAYS)

    def sampleable(self, slot: np.ndarray) -> np.ndarray:
        """Which of these slots hold a transition that can be sampled now."""
        return self._need[slot] >= self._oldest

    def sampleable_slots(self) -> np.ndarray:
        return np.flatnonzero(self._need >= self._oldest)

    def held(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The slots of transition ids (wids) and which of them are still held."""
        ids = np.asarray(ids, np.int64)
        slot = ids % self.slots
        return slot, (ids >= self._oldest) & (ids < self._next_wid) & self.sampleable(slot)

    def add(self, actor: str, frames: np.ndarray, first: np.ndarray, actions: np.ndarray,
            rewards: np.ndarray, terminals: np.ndarray, epsilons: np.ndarray,
            continues: bool = True, newest: bool = True) -> Written:
        """Store one chunk of ``actor``'s steps; return what it wrote and freed.

        ``continues=False`` says steps were lost since the actor's previous chunk, so its
        first frame does not follow the previous one. ``newest=False`` (a chunk that came
        late, with ``continues=False``): the actor's next chunk follows its frames stored
        before this one. A chunk longer than the ring keeps only its newest steps, as if
        the older ones were lost.
        """
        n = len(first)
        if not (len(frames) == len(actions) == len(rewards) == len(terminals)
                == len(epsilons) == n):
            raise ValueError("chunk arrays differ in length")
        if n > self.slots:
            cut = n - self.slots
            frames, first, actions = frames[cut:], first[cut:], actions[cut:]
            rewards, terminals, epsilons = rewards[cut:], terminals[cut:], epsilons[cut:]
            n, continues = self.slots, False
        if n == 0:
            return Written(0, _NO_SLOTS, _NO_SLOTS, np.zeros(0, bool), _NO_SLOTS)
        slots, base = self.slots, self._next_wid
        freed_before = self._evict_before(base + n - self.slots)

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
        if newest:
            self._last[actor] = base + n - 1
        self._held += len(succs)
        freed_after = self._evict_excess()
        self._size = None
        return Written(len(succs), freed_before, idx, np.asarray(need) >= 0, freed_after)

    def gather(self, sel: np.ndarray, n_step: int, probs: np.ndarray, prioritized: bool) -> Batch:
        """The batch of the transitions in slots ``sel``, each followed for up to ``n_step``
        steps along its episode."""
        batch, slots = len(sel), self.slots
        chain = np.empty((batch, STACK + n_step), np.int64)
        chain[:, 0] = self._need[sel]
        chain[:, 1:STACK + 1] = self._stack[sel]
        rewards = np.zeros((batch, n_step), np.float32)
        rewards[:, 0] = self._rewards[sel]
        steps = np.ones(batch, np.uint8)
        cur = sel.copy()  # slot of the last frame reached so far
        for k in range(1, n_step):
            nxt = self._next[cur]
            # A terminal frame never gets a next frame, and a next frame is newer than its
            # transition, so it is held whenever the transition is.
            go = nxt >= 0
            cur = np.where(go, nxt % slots, cur)
            chain[:, STACK + k] = np.where(go, nxt, chain[:, STACK + k - 1])
            rewards[:, k] = np.where(go, self._rewards[cur], 0.0)
            steps += go
        nxt = self._next[cur]
        has_next = nxt >= 0
        nslot = nxt % slots
        return Batch(
            frames=self._frames[chain % slots],
            actions=self._actions[sel],
            rewards=rewards,
            steps=steps,
            terminals=self._terminals[cur],
            next_actions=np.where(has_next, self._actions[nslot], UNKNOWN_ACTION).astype(np.uint8),
            next_epsilons=np.where(has_next, self._epsilons[nslot], self._epsilons[cur]).astype(np.float32),
            ids=self._stack[sel, -1],
            probs=probs.astype(np.float32),
            size=self.size, prioritized=prioritized,
        )

    def _held_spans(self) -> list[tuple[int, int]]:
        """The slots of the frames held, as at most two [start, stop) ranges, oldest first."""
        n, first = self._next_wid - self._oldest, self._oldest % self.slots
        if n <= 0:
            return []
        if first + n <= self.slots:
            return [(first, first + n)]
        return [(first, self.slots), (0, first + n - self.slots)]

    def state(self) -> tuple[dict, dict]:
        """What a snapshot keeps: scalar fields, and the arrays' slots of the frames held
        (``<array>_0`` and ``<array>_1``, the second where they wrap around), so that it is
        as large as what the ring holds, not as its capacity."""
        meta = {"capacity": self._capacity, "slots": self.slots, "oldest": self._oldest,
                "next_wid": self._next_wid, "held": self._held, "last": self._last}
        return meta, {f"{name}_{k}": getattr(self, name)[a:b] for name in self.ARRAYS
                      for k, (a, b) in enumerate(self._held_spans())}

    def restore(self, meta: dict, arrays) -> None:
        if (meta["capacity"], meta["slots"]) != (self._capacity, self.slots):
            raise ValueError(f"snapshot holds capacity {meta['capacity']}, this replay {self._capacity}")
        self._oldest, self._next_wid = meta["oldest"], meta["next_wid"]
        for name in self.ARRAYS:
            if name in arrays:  # a snapshot of every slot, as they were written before
                getattr(self, name)[:] = arrays[name]
                continue
            for k, (a, b) in enumerate(self._held_spans()):
                getattr(self, name)[a:b] = arrays[f"{name}_{k}"]
        self._held = meta["held"]
        self._last = {k: int(v) for k, v in meta["last"].items()}
        self._size = None

    def _evict_excess(self) -> np.ndarray:
        """Drop the oldest frames until at most ``capacity`` transitions are held; returns
        the slots freed."""
        freed = []
        while self._held > self._capacity:
            excess = self._held - self._capacity
            # Reset frames are few, so the excess-th oldest transition is usually close.
            end = min(self._next_wid, self._oldest + 2 * excess + 64)
            pos = np.flatnonzero(self._need[np.arange(self._oldest, end) % self.slots] >= 0)
            if len(pos) >= excess:
                end = self._oldest + int(pos[excess - 1]) + 1
            freed.append(self._evict_before(end))
        return np.concatenate(freed) if freed else _NO_SLOTS

    def _evict_before(self, wid: int) -> np.ndarray:
        """Drop every frame older than ``wid``; returns the slots freed."""
        if wid <= self._oldest:
            return _NO_SLOTS
        idx = np.arange(self._oldest, wid) % self.slots
        self._held -= int(np.count_nonzero(self._need[idx] >= 0))
        self._oldest = wid
        return idx[-self.slots:]


def empty_batch(n_step: int = 1, status: str = "ok") -> Batch:
    return Batch(frames=np.zeros((0, STACK + n_step, FRAME_H, FRAME_W), np.uint8),
                 actions=np.zeros(0, np.uint8), rewards=np.zeros((0, n_step), np.float32),
                 steps=np.zeros(0, np.uint8), terminals=np.zeros(0, np.uint8),
                 next_actions=np.zeros(0, np.uint8), next_epsilons=np.zeros(0, np.float32),
                 ids=np.zeros(0, np.int64), probs=np.zeros(0, np.float32), status=status)

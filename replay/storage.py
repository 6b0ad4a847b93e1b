"""Frame-deduplicated replay storage: one ring of frames shared by all actors."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from proto.messages import FRAME_H, FRAME_W, STACK, Batch

from .sum_tree import SumTree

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

    def __init__(self, capacity: int, headroom: int | None = None, prioritized: bool = False,
                 alpha: float = 0.6) -> None:
        """``prioritized``: sample in proportion to priority ** ``alpha``, else uniformly."""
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
        self.prioritized = prioritized
        self.alpha = alpha
        self._tree = SumTree(slots) if prioritized else None
        self._max_priority = 1.0  # new transitions get the highest priority seen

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
        if self._tree is not None:
            self._tree.set(idx, np.where(np.asarray(need) >= 0, self._max_priority ** self.alpha, 0.0))
        self._next_wid = base + n
        self._last[actor] = base + n - 1
        self._held += len(succs)
        self._evict_excess()
        self._size = None
        return len(succs)

    def sample(self, batch: int, rng: np.random.Generator, n_step: int = 1) -> Batch:
        """``batch`` transitions of up to ``n_step`` steps, drawn with replacement
        (uniformly, or by priority); empty if none are held."""
        if self.size == 0 or batch <= 0:
            return empty_batch(n_step)
        sel = self._draw_prioritized(batch, rng) if self._tree is not None else self._draw(batch, rng)
        slots = self._slots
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
        own_wid = self._stack[sel, -1]
        weights = self._tree.get(sel) / self._tree.total if self._tree is not None else None
        return Batch(
            frames=self._frames[chain % slots],
            actions=self._actions[sel],
            rewards=rewards,
            steps=steps,
            terminals=self._terminals[cur],
            next_actions=np.where(has_next, self._actions[nslot], NO_ACTION).astype(np.uint8),
            next_epsilons=np.where(has_next, self._epsilons[nslot], self._epsilons[cur]).astype(np.float32),
            ids=own_wid,
            probs=(weights if weights is not None else np.full(batch, 1.0 / self.size)).astype(np.float32),
            size=self.size, prioritized=self._tree is not None,
        )

    def update_priorities(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        """Set the priorities of transitions still held; returns how many were."""
        if self._tree is None:
            return 0
        ids = np.asarray(ids, np.int64)
        slot = ids % self._slots
        held = (ids >= self._oldest) & (ids < self._next_wid) & (self._need[slot] >= self._oldest)
        if held.any():
            p = np.asarray(priorities, np.float64)[held]
            self._max_priority = max(self._max_priority, float(p.max()))
            self._tree.set(slot[held], p ** self.alpha)
        return int(held.sum())

    def _draw_prioritized(self, batch: int, rng: np.random.Generator) -> np.ndarray:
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
            ok = (self._need[slot] >= self._oldest) & (self._tree.get(slot) > 0)
            out[todo[ok]] = slot[ok]
            if not ok.all():
                self._tree.set(slot[~ok], 0.0)  # a transition whose older frames are gone
            todo = todo[~ok]
            if len(todo) == 0:
                return out
        out[todo] = self._draw(len(todo), rng)
        return out

    _ARRAYS = ("_frames", "_stack", "_need", "_next", "_actions", "_rewards", "_terminals",
               "_epsilons")

    def save(self, path: Path, extra: dict) -> None:
        """Write everything to ``path`` atomically (a temporary file, then a rename)."""
        meta = {"capacity": self._capacity, "slots": self._slots, "oldest": self._oldest,
                "next_wid": self._next_wid, "held": self._held, "last": self._last,
                "prioritized": self.prioritized, "alpha": self.alpha,
                "max_priority": self._max_priority, "extra": extra}
        arrays = {name: getattr(self, name) for name in self._ARRAYS}
        if self._tree is not None:
            arrays["tree"] = self._tree.state()
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    def load(self, path: Path) -> dict:
        """Restore a snapshot written by ``save`` into this (empty) ring; returns its extra."""
        with np.load(path) as data:
            meta = json.loads(data["meta"].tobytes())
            if (meta["capacity"], meta["slots"], meta["prioritized"]) != (
                    self._capacity, self._slots, self.prioritized):
                raise ValueError(
                    f"snapshot holds capacity {meta['capacity']} (prioritized: "
                    f"{meta['prioritized']}), this replay {self._capacity} (prioritized: "
                    f"{self.prioritized})")
            for name in self._ARRAYS:
                getattr(self, name)[:] = data[name]
            if self._tree is not None:
                self._tree.load(data["tree"])
        self._oldest, self._next_wid, self._held = meta["oldest"], meta["next_wid"], meta["held"]
        self._last = {k: int(v) for k, v in meta["last"].items()}
        self._max_priority = meta["max_priority"]
        self._size = None
        return meta["extra"]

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
        if self._tree is not None and len(idx):
            self._tree.set(idx[-self._slots:], 0.0)


def empty_batch(n_step: int = 1, status: str = "ok") -> Batch:
    return Batch(frames=np.zeros((0, STACK + n_step, FRAME_H, FRAME_W), np.uint8),
                 actions=np.zeros(0, np.uint8), rewards=np.zeros((0, n_step), np.float32),
                 steps=np.zeros(0, np.uint8), terminals=np.zeros(0, np.uint8),
                 next_actions=np.zeros(0, np.uint8), next_epsilons=np.zeros(0, np.float32),
                 ids=np.zeros(0, np.int64), probs=np.zeros(0, np.float32), status=status)

"""The replay table (FrameRing storage and its selectors): stacks, episode boundaries,
eviction, memory and sampling."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from proto.messages import FRAME_H, FRAME_W, STACK
from proto.messages import UNKNOWN_ACTION as NO_ACTION
from replay.table import Table

Key = tuple[int, int, int]  # (actor, episode, step)


def make_frame(key: Key) -> np.ndarray:
    """A frame whose first pixels encode ``key`` and whose other pixels depend on it."""
    a, e, s = key
    f = np.full((FRAME_H, FRAME_W), (a * 31 + e * 7 + s) % 256, np.uint8)
    f[0, :5] = (a, e >> 8, e & 255, s >> 8, s & 255)
    return f


def frame_key(f: np.ndarray) -> Key:
    p = f[0, :5].astype(int)
    return int(p[0]), int(p[1] << 8 | p[2]), int(p[3] << 8 | p[4])


def action_of(key: Key) -> int:
    return sum(key) % 3


def reward_of(key: Key) -> float:
    return float(np.float32(key[2] * 0.5 + key[0]))


def epsilon_of(key: Key) -> float:
    return float(np.float32(0.01 * (sum(key) % 50)))


@dataclass
class Step:
    key: Key
    seg: int  # step at which the linked run containing this frame starts
    terminal: bool

    @property
    def is_transition(self) -> bool:
        return self.key[2] > self.seg


@dataclass
class Actor:
    """Emits the steps of consecutive episodes; episode e lasts lengths[e % len] steps."""

    aid: int
    lengths: list[int]
    ep: int = 0
    step: int = 0

    @property
    def name(self) -> str:
        return f"actor-{self.aid}"

    def emit(self, n: int) -> list[tuple[Key, bool, bool]]:
        out = []
        for _ in range(n):
            length = self.lengths[self.ep % len(self.lengths)]
            out.append(((self.aid, self.ep, self.step), self.step == 0, self.step == length))
            if self.step == length:
                self.ep, self.step = self.ep + 1, 0
            else:
                self.step += 1
        return out


class Feeder:
    """Feeds actors' chunks to a ring and models what the ring should hold.

    The model follows the specification, not the ring's internals: frames get global
    write ids; before a chunk is linked, the oldest frames go so that the chunk fits in
    the ring's slots; after it, the oldest frames go until at most ``capacity``
    transitions are held.
    """

    def __init__(self, capacity: int, headroom: int | None = None) -> None:
        self.ring = Table(capacity, headroom)
        self.capacity = capacity
        self.slots = capacity + (capacity // 32 + 64 if headroom is None else headroom)
        self.steps: dict[Key, Step] = {}
        self.wid: dict[Key, int] = {}
        self.order: list[Key] = []  # transitions in insertion order
        self.last: dict[str, Key] = {}
        self.broken: set[str] = set()
        self.next_wid = 0
        self.oldest = 0

    def feed(self, actor: Actor, n: int, drop: bool = False) -> int | None:
        emitted = actor.emit(n)
        if drop:
            self.broken.add(actor.name)
            return None
        continues = actor.name not in self.broken
        keys = [k for k, _, _ in emitted]
        first = np.array([f for _, f, _ in emitted], np.uint8)
        terminals = np.array([t for _, _, t in emitted], np.uint8)
        added = self.ring.add(
            actor.name,
            np.stack([make_frame(k) for k in keys]),
            first,
            np.array([action_of(k) for k in keys], np.uint8),
            np.array([reward_of(k) for k in keys], np.float32),
            terminals,
            np.array([epsilon_of(k) for k in keys], np.float32),
            continues=continues,
        )
        if len(emitted) > self.slots:
            emitted, continues = emitted[-self.slots:], False
        self.oldest = max(self.oldest, self.next_wid + len(emitted) - self.slots)
        prev = self.last.get(actor.name) if continues else None
        if prev is not None and (self.wid[prev] < self.oldest or self.steps[prev].terminal):
            prev = None
        count = 0
        for key, is_first, terminal in emitted:
            if is_first:
                seg = key[2]
            elif prev is None:
                seg = key[2]
            else:
                seg = self.steps[prev].seg
            step = Step(key, seg, bool(terminal) and not is_first)
            self.steps[key] = step
            self.wid[key] = self.next_wid
            self.next_wid += 1
            if step.is_transition:
                self.order.append(key)
                count += 1
            prev = None if step.terminal else key
        self.last[actor.name] = emitted[-1][0]
        self.broken.discard(actor.name)
        held = [k for k in self.order[-self.capacity - len(emitted):] if self.wid[k] >= self.oldest]
        if len(held) > self.capacity:
            self.oldest = self.wid[held[-self.capacity - 1]] + 1
        assert added == count
        assert self.ring.size == len(self.sampleable())
        return added

    def oldest_frame(self, key: Key) -> Key:
        a, e, s = key
        return a, e, max(self.steps[key].seg, s - STACK)

    def sampleable(self) -> set[Key]:
        return {k for k in self.order[-self.capacity:]
                if self.wid[k] >= self.oldest and self.wid[self.oldest_frame(k)] >= self.oldest}

    def successor(self, step: Step) -> Step | None:
        a, e, s = step.key
        nxt = self.steps.get((a, e, s + 1))
        if step.terminal or nxt is None or nxt.seg != step.seg:
            return None
        return nxt

    def check(self, batch) -> list[Key]:
        """Assert every sampled transition is exactly right; return their keys."""
        allowed = self.sampleable()
        all_keys = [[frame_key(f) for f in stack] for stack in batch.frames]
        expected = np.array([[make_frame(k) for k in keys] for keys in all_keys], np.uint8)
        assert np.array_equal(batch.frames, expected.reshape(batch.frames.shape))
        out = []
        for i, keys in enumerate(all_keys):
            a, e, s = keys[-1]
            step = self.steps[keys[-1]]
            assert keys[-1] in allowed, keys
            assert keys == [(a, e, max(step.seg, s - k)) for k in range(STACK, -1, -1)]
            assert batch.actions[i] == action_of(keys[-1])
            assert batch.rewards[i, 0] == reward_of(keys[-1])
            assert batch.terminals[i] == step.terminal
            nxt = self.successor(step)
            if nxt is None:
                assert batch.next_actions[i] == NO_ACTION
                assert batch.next_epsilons[i] == epsilon_of(keys[-1])
            else:
                assert batch.next_actions[i] == action_of(nxt.key)
                assert batch.next_epsilons[i] == epsilon_of(nxt.key)
            out.append(keys[-1])
        return out


def test_empty_ring_samples_empty_batch():
    ring = Table(100)
    b = ring.sample(16, np.random.default_rng(0))
    assert ring.size == 0 and len(b) == 0
    assert b.frames.shape == (0, STACK + 1, FRAME_H, FRAME_W)


def test_stack_inside_episode_and_padding_at_start():
    feeder = Feeder(100)
    ring = feeder.ring
    actor = Actor(1, [50])
    assert feeder.feed(actor, 8) == 7  # the reset frame is not a transition
    assert ring.size == 7
    rng = np.random.default_rng(1)
    by_step = {}
    for _ in range(20):
        b = ring.sample(16, rng)
        for i, key in enumerate(feeder.check(b)):
            by_step[key[2]] = [frame_key(f)[2] for f in b.frames[i]]
    assert by_step[1] == [0, 0, 0, 0, 1]
    assert by_step[2] == [0, 0, 0, 1, 2]
    assert by_step[4] == [0, 1, 2, 3, 4]
    assert by_step[7] == [3, 4, 5, 6, 7]
    assert sorted(by_step) == list(range(1, 8))


def test_stacks_follow_links_across_chunks():
    feeder = Feeder(100)
    ring = feeder.ring
    a, b = Actor(1, [40]), Actor(2, [40])
    for n in (3, 1, 2, 5, 1):  # steps of a and b interleave chunk by chunk
        feeder.feed(a, n)
        feeder.feed(b, n)
    rng = np.random.default_rng(2)
    seen = set()
    for _ in range(40):
        seen.update(feeder.check(ring.sample(16, rng)))
    assert seen == set(feeder.order)
    assert ring.size == len(feeder.order) == 2 * 11


def test_stacks_never_mix_episodes_or_actors():
    feeder = Feeder(2000)
    ring = feeder.ring
    actors = [Actor(1, [3, 9, 1]), Actor(2, [5, 2, 12]), Actor(3, [7])]
    rng = np.random.default_rng(3)
    for _ in range(60):
        feeder.feed(actors[rng.integers(3)], int(rng.integers(1, 9)))
    assert ring.size == len(feeder.order)
    for _ in range(30):
        b = ring.sample(64, rng)
        feeder.check(b)  # one actor and episode, consecutive steps, padded at the start
        for stack in b.frames:
            keys = [frame_key(f) for f in stack]
            assert len({k[:2] for k in keys}) == 1
            steps = [k[2] for k in keys]
            assert all(0 <= y - x <= 1 for x, y in zip(steps, steps[1:]))


def test_terminal_rewards_and_next_fields():
    feeder = Feeder(100)
    ring = feeder.ring
    actor = Actor(4, [3])
    feeder.feed(actor, 4)  # steps 0..3, step 3 terminal
    feeder.feed(actor, 3)  # next episode: steps 0..2, step 2 has no successor yet
    rng = np.random.default_rng(4)
    got = {}
    for _ in range(20):
        b = ring.sample(16, rng)
        for i, key in enumerate(feeder.check(b)):
            got[key] = (int(b.terminals[i]), int(b.next_actions[i]), float(b.next_epsilons[i]),
                        float(b.rewards[i, 0]), int(b.actions[i]))
    assert got[(4, 0, 3)][:3] == (1, NO_ACTION, epsilon_of((4, 0, 3)))
    assert got[(4, 0, 2)][:3] == (0, action_of((4, 0, 3)), epsilon_of((4, 0, 3)))
    assert got[(4, 1, 2)][:3] == (0, NO_ACTION, epsilon_of((4, 1, 2)))
    assert got[(4, 1, 1)][3:] == (reward_of((4, 1, 1)), action_of((4, 1, 1)))
    assert len(got) == 5


def test_frame_after_terminal_never_links_even_without_reset_flag():
    ring = Table(100)
    zeros = np.zeros(3, np.uint8)
    frames = np.stack([make_frame((5, 0, s)) for s in range(3)])
    ring.add("x", frames, np.array([1, 0, 0], np.uint8), zeros, np.zeros(3, np.float32),
             np.array([0, 1, 0], np.uint8), np.zeros(3, np.float32))
    assert ring.size == 1  # step 2 followed a terminal step: not a transition


def test_continues_false_breaks_the_link():
    feeder = Feeder(100)
    ring = feeder.ring
    actor = Actor(6, [100])
    assert feeder.feed(actor, 6) == 5  # steps 0..5
    assert feeder.feed(actor, 4, drop=True) is None  # steps 6..9 lost
    assert feeder.feed(actor, 6) == 5  # steps 10..15, step 10 starts a new run
    assert ring.size == 10
    rng = np.random.default_rng(5)
    by_step, next_action = {}, {}
    for _ in range(30):
        b = ring.sample(16, rng)
        for i, key in enumerate(feeder.check(b)):
            by_step[key[2]] = [frame_key(f)[2] for f in b.frames[i]]
            next_action[key[2]] = int(b.next_actions[i])
    assert 10 not in by_step
    assert by_step[11] == [10, 10, 10, 10, 11]
    assert by_step[14] == [10, 11, 12, 13, 14]
    assert by_step[5] == [1, 2, 3, 4, 5]
    assert next_action[5] == NO_ACTION  # its successor was lost
    assert next_action[4] == action_of((6, 0, 5))


def test_unknown_actor_or_evicted_predecessor_starts_a_run():
    ring = Table(10, headroom=0)

    def add(actor: str, aid: int, steps: range) -> int:
        n = len(steps)
        u8, f32 = np.zeros(n, np.uint8), np.zeros(n, np.float32)
        frames = np.stack([make_frame((aid, 0, s)) for s in steps])
        return ring.add(actor, frames, u8, u8, f32, u8, f32)

    assert add("new", 7, range(5, 9)) == 3  # unknown actor: step 5 has no predecessor
    assert add("new", 7, range(9, 11)) == 2  # known and still held: step 9 links to 8
    assert add("other", 8, range(100, 110)) == 9  # fills the ring, "new" is gone
    assert add("new", 7, range(11, 14)) == 2  # step 11's predecessor was evicted
    b = ring.sample(64, np.random.default_rng(10))
    keys = [[frame_key(f) for f in stack] for stack in b.frames]
    assert {k[-1] for k in keys if k[-1][0] == 7} == {(7, 0, 12), (7, 0, 13)}
    assert [(7, 0, 11)] * 4 + [(7, 0, 12)] in keys


def test_eviction_keeps_newest_and_stays_consistent():
    capacity = 50
    feeder = Feeder(capacity)
    ring = feeder.ring
    actors = [Actor(1, [30, 45]), Actor(2, [60])]
    rng = np.random.default_rng(6)
    for _ in range(80):
        feeder.feed(actors[rng.integers(2)], int(rng.integers(1, 12)))
        assert ring.size <= capacity
        feeder.check(ring.sample(8, rng))
    assert len(feeder.order) > 4 * capacity
    # At most STACK transitions per actor near the oldest frame miss part of a stack.
    assert ring.size >= capacity - STACK * len(actors)
    seen = set()
    for _ in range(20):
        seen.update(feeder.check(ring.sample(128, rng)))
    assert len(seen) == ring.size
    assert seen <= set(feeder.order[-capacity:])


@pytest.mark.parametrize("capacity,headroom", [(40, 0), (40, 8), (300, None)])
def test_random_streams_with_losses(capacity, headroom):
    feeder = Feeder(capacity, headroom)
    ring = feeder.ring
    actors = [Actor(i, [int(x) for x in np.random.default_rng(i).integers(1, 25, 6)])
              for i in range(3)]
    rng = np.random.default_rng(capacity + (headroom or 0))
    for _ in range(150):
        actor = actors[rng.integers(3)]
        feeder.feed(actor, int(rng.integers(1, 10)), drop=rng.random() < 0.1)
        assert ring.size <= capacity
        feeder.check(ring.sample(8, rng))


def test_chunk_longer_than_ring_keeps_newest_steps():
    feeder = Feeder(8, headroom=0)
    ring = feeder.ring
    added = feeder.feed(Actor(9, [100]), 20)
    assert added == 7 and ring.size == 7  # the oldest kept frame has no predecessor
    b = ring.sample(32, np.random.default_rng(7))
    assert min(frame_key(f)[2] for f in b.frames[:, 0]) == 12


def test_memory_for_50k_transitions():
    ring = Table(50_000)
    assert ring.capacity == 50_000
    assert ring.ring.nbytes() <= 350e6


def test_sampling_is_uniform():
    feeder = Feeder(1000)
    ring = feeder.ring
    actors = [Actor(1, [13, 40]), Actor(2, [25])]
    for i in range(14):
        feeder.feed(actors[i % 2], 8)
    n = ring.size
    assert n == len(feeder.order) == 106
    rng = np.random.default_rng(8)
    draws = 20_000
    counts = dict.fromkeys(feeder.order, 0)
    for _ in range(draws // 1000):
        b = ring.sample(1000, rng)
        for stack in b.frames:
            counts[frame_key(stack[-1])] += 1
    expected = draws / n
    chi2 = sum((c - expected) ** 2 / expected for c in counts.values())
    # chi-square with n - 1 degrees of freedom: mean n - 1, standard deviation about 14.
    assert chi2 < n - 1 + 5 * np.sqrt(2 * (n - 1))
    assert min(counts.values()) > 0


def _episode(ring: Table, actor: str, rewards: list[float], terminal: bool, tag: int) -> None:
    """One episode in one chunk: a reset frame, then one frame per reward; frame i is filled with tag + i."""
    n = len(rewards) + 1
    frames = np.stack([np.full((FRAME_H, FRAME_W), tag + i, np.uint8) for i in range(n)])
    first = np.zeros(n, np.uint8)
    first[0] = 1
    terminals = np.zeros(n, np.uint8)
    terminals[-1] = terminal
    ring.add(actor, frames, first, np.arange(n, dtype=np.uint8) % 2,
             np.asarray([0.0, *rewards], np.float32), terminals, np.full(n, 0.25, np.float32))


def test_n_step_sums_and_next_states():
    ring = Table(100)
    _episode(ring, "a", [1.0, 2.0, 3.0, 4.0, -10.0], terminal=True, tag=0)
    rng = np.random.default_rng(0)
    seen = {}
    for _ in range(30):
        b = ring.sample(8, rng, n_step=3)
        assert b.frames.shape == (8, STACK + 3, FRAME_H, FRAME_W)
        for i in range(len(b)):
            j = int(b.frames[i, STACK - 1, 0, 0]) + 1  # index of the transition's own frame
            seen[j] = (b.rewards[i].tolist(), int(b.steps[i]), int(b.terminals[i]),
                       [int(f[0, 0]) for f in b.frames[i, b.steps[i]:b.steps[i] + STACK]])
    assert sorted(seen) == [1, 2, 3, 4, 5]
    assert seen[1] == ([1.0, 2.0, 3.0], 3, 0, [0, 1, 2, 3])  # s' = stack ending at frame 3
    assert seen[3] == ([3.0, 4.0, -10.0], 3, 1, [2, 3, 4, 5])
    assert seen[4] == ([4.0, -10.0, 0.0], 2, 1, [2, 3, 4, 5])  # the episode ends after 2 steps
    assert seen[5] == ([-10.0, 0.0, 0.0], 1, 1, [2, 3, 4, 5])


def test_n_step_stops_at_the_newest_frame():
    ring = Table(100)
    _episode(ring, "a", [1.0, 1.0], terminal=False, tag=0)  # no successor of frame 2 yet
    b = ring.sample(64, np.random.default_rng(1), n_step=4)
    by_frame = {int(b.frames[i, STACK - 1, 0, 0]) + 1: int(b.steps[i]) for i in range(len(b))}
    assert by_frame == {1: 2, 2: 1}
    assert not b.terminals.any()


def test_prioritized_frequencies_follow_priorities():
    ring = Table(100, prioritized=True, alpha=1.0)
    _episode(ring, "a", [0.0] * 4, terminal=False, tag=0)
    rng = np.random.default_rng(2)
    all_ids = np.arange(1, 5)  # write ids of the 4 transitions (id 0 is the reset frame)
    assert set(ring.sample(100, rng).ids.tolist()) == set(all_ids.tolist())
    priorities = np.array([1.0, 2.0, 3.0, 4.0])
    assert ring.update_priorities(all_ids, priorities) == 4
    counts = dict.fromkeys(all_ids.tolist(), 0)
    draws = 40_000
    for _ in range(draws // 1000):
        b = ring.sample(1000, rng)
        for i, probability in zip(b.ids.tolist(), b.probs.tolist()):
            counts[i] += 1
            assert probability == pytest.approx(priorities[all_ids.tolist().index(i)] / priorities.sum())
    expected = draws * priorities / priorities.sum()
    observed = np.array([counts[i] for i in all_ids.tolist()])
    assert np.all(np.abs(observed - expected) < 5 * np.sqrt(expected))


def test_alpha_flattens_priorities_and_stale_ids_are_ignored():
    ring = Table(10, headroom=0, prioritized=True, alpha=0.5)
    _episode(ring, "a", [0.0] * 3, terminal=False, tag=0)
    b = ring.sample(64, np.random.default_rng(3))
    ids = np.unique(b.ids)
    ring.update_priorities(ids, np.array([1.0, 4.0, 9.0]))
    b = ring.sample(1, np.random.default_rng(3))
    assert sorted(set(np.round(ring.selector._tree.get(ids % ring.ring.slots), 6))) == [1.0, 2.0, 3.0]
    for _ in range(3):
        _episode(ring, "a", [0.0] * 3, terminal=False, tag=100)  # evicts the first episode
    assert ring.update_priorities(ids, np.array([5.0, 5.0, 5.0])) == 0


def test_snapshot_round_trip(tmp_path):
    ring = Table(200, prioritized=True)
    for k in range(5):
        _episode(ring, f"a{k % 2}", [0.1] * 30, terminal=k % 2 == 0, tag=k * 40)
    b = ring.sample(8, np.random.default_rng(0))
    ring.update_priorities(b.ids, np.full(len(b), 7.0))
    path = tmp_path / "replay.npz"
    ring.save(path, {"streams": {"a0": {}}})
    assert [p.name for p in tmp_path.iterdir()] == ["replay.npz"]

    copy = Table(200, prioritized=True)
    assert copy.load(path) == {"streams": {"a0": {}}}
    assert copy.size == ring.size
    assert (copy.inserted, copy.sampled) == (ring.inserted, ring.sampled) == (ring.inserted, 8)
    x = ring.sample(32, np.random.default_rng(5))
    y = copy.sample(32, np.random.default_rng(5))
    for name in ("frames", "actions", "rewards", "terminals", "ids", "probs"):
        assert np.array_equal(getattr(x, name), getattr(y, name)), name
    with pytest.raises(ValueError, match="capacity"):
        Table(300).load(path)


def test_a_snapshot_is_as_large_as_what_is_held_and_wraps_around(tmp_path):
    big = Table(100_000)
    _episode(big, "a", [0.1] * 40, terminal=True, tag=0)
    path = tmp_path / "replay.npz"
    big.save(path, {})
    assert path.stat().st_size < 50 * 80 * 80 + 200_000, "40 frames, not 100,000 slots"
    # A small ring gone round more than once: the frames held wrap past its last slot.
    ring = Table(50, headroom=4)
    for k in range(7):
        _episode(ring, "a", [0.1] * 13, terminal=True, tag=k * 20)
    assert ring.ring._oldest % ring.ring.slots > ring.ring._next_wid % ring.ring.slots
    ring.save(path, {})
    copy = Table(50, headroom=4)
    copy.load(path)
    x = ring.sample(64, np.random.default_rng(1))
    y = copy.sample(64, np.random.default_rng(1))
    for name in ("frames", "actions", "rewards", "terminals", "ids", "steps"):
        assert np.array_equal(getattr(x, name), getattr(y, name)), name
    assert copy.size == ring.size


def test_a_snapshot_of_every_slot_as_written_before_still_loads(tmp_path):
    import json

    ring = Table(60, headroom=4)
    for k in range(3):
        _episode(ring, "a", [0.1] * 13, terminal=True, tag=k * 20)
    meta, _ = ring.ring.state()
    meta = {**meta, "prioritized": False, "alpha": 0.6, "max_priority": 1.0,
            "extra": {"inserted": ring.inserted, "sampled": 0}}
    path = tmp_path / "old.npz"
    np.savez(path, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8),
             **{name: getattr(ring.ring, name) for name in ring.ring.ARRAYS})
    copy = Table(60, headroom=4)
    copy.load(path)
    assert copy.size == ring.size
    x, y = (t.sample(16, np.random.default_rng(2)) for t in (ring, copy))
    assert np.array_equal(x.frames, y.frames) and np.array_equal(x.ids, y.ids)

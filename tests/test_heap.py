"""Freed heap goes back to the OS at most once every TRIM_EVERY_S, at once when asked."""
import msgpack
import numpy as np

from proto import heap
from proto.messages import Batch, Weights, decode, encode


class _Libc:
    def __init__(self) -> None:
        self.trims = 0

    def malloc_trim(self, pad: int) -> None:
        self.trims += 1


def test_trims_are_spaced_unless_asked_for_now(monkeypatch):
    libc, clock = _Libc(), [1000.0]
    monkeypatch.setattr(heap, "_LIBC", libc)
    monkeypatch.setattr(heap, "_last_trim", -heap.TRIM_EVERY_S)
    monkeypatch.setattr(heap.time, "monotonic", lambda: clock[0])
    heap.release_free_memory()
    while clock[0] + 1.0 < 1000.0 + heap.TRIM_EVERY_S:  # a service calling each second
        clock[0] += 1.0
        heap.release_free_memory()
    assert libc.trims == 1
    heap.release_free_memory(now=True)  # a large rejected payload: at once
    assert libc.trims == 2
    clock[0] += heap.TRIM_EVERY_S
    heap.release_free_memory()
    assert libc.trims == 3


def test_a_sized_buffer_encodes_the_same_bytes():
    rng = np.random.default_rng(0)
    n, k = 64, 3
    batch = Batch(frames=rng.integers(0, 256, (n, 4 + k, 80, 80), np.uint8),
                  actions=np.zeros(n, np.uint8), rewards=np.zeros((n, k), np.float32),
                  steps=np.ones(n, np.uint8), terminals=np.zeros(n, np.uint8),
                  next_actions=np.zeros(n, np.uint8), next_epsilons=np.zeros(n, np.float32),
                  ids=np.arange(n, dtype=np.int64), probs=np.full(n, 1 / n, np.float32))
    payload = encode(batch)
    plain = msgpack.packb(msgpack.unpackb(payload), use_bin_type=True)
    assert payload == plain
    assert np.array_equal(decode(payload, Batch).frames, batch.frames)
    weights = Weights(1, "a", {"w": ("<f4", (2, 3), np.arange(6, dtype="<f4").tobytes())})
    assert decode(encode(weights), Weights).tensors == weights.tensors

"""Hostile payloads: what a broken or malicious peer might send to a decoder."""
import msgpack
import numpy as np
import zstandard

from proto import messages as m


def hostile_payloads(valid: bytes, kind, count: int, seed: int = 0):
    """Random bytes, truncations, bit flips, wrong structures and oversized payloads."""
    rng = np.random.default_rng(seed)
    fields = msgpack.unpackb(valid)
    junk_values = [None, -1, 2**64 - 1, -(2**63), 1.5, "x", b"\x00" * 3, [], {}, True, "a/b"]
    for i in range(count):
        mode = i % 6
        if mode == 0:
            yield rng.bytes(int(rng.integers(0, 200)))
        elif mode == 1:
            yield valid[: int(rng.integers(0, len(valid)))]
        elif mode == 2:
            b = bytearray(valid)
            for pos in rng.integers(0, len(b), int(rng.integers(1, 8))):
                b[pos] = int(rng.integers(0, 256))
            yield bytes(b)
        elif mode == 3:
            d = dict(fields)
            key = list(d)[int(rng.integers(0, len(d)))]
            d[key] = junk_values[int(rng.integers(0, len(junk_values)))]
            yield msgpack.packb(d, use_bin_type=True)
        elif mode == 4:
            d = dict(fields)
            d.pop(list(d)[int(rng.integers(0, len(d)))])
            yield msgpack.packb(d, use_bin_type=True)
        elif i % 600 == 5:
            yield b"\x00" * (kind.MAX_BYTES + 1)
        else:
            yield msgpack.packb(rng.integers(0, 9, int(rng.integers(0, 20))).tolist())


def _example(kind):
    """One valid message of each type, the seed of the hostile payloads."""
    n, z8, z32 = 3, np.zeros(3, np.uint8), np.zeros(3, np.float32)
    return {
        m.TransitionChunk: m.TransitionChunk("a0", 1, 5, 2, np.ones((n, 80, 80), np.uint8), z8, z8, z32, z8, z32),
        m.Episode: m.Episode("a0", 120, 300, False),
        m.ActorStatus: m.ActorStatus("a0", 1, 1000, 4, 2, 0.1, {"wrong_arch": 1}, 0.5),
        m.Progress: m.Progress(1000, 0.05, 3),
        m.EvalRequest: m.EvalRequest("a0", 2, 40, 2000, 5, 10_000),
        m.Evaluation: m.Evaluation("a0", 2, 40, 2000, 10_000, np.array([400, 12_000]),
                                   np.array([310, 10_000])),
        m.SampleRequest: m.SampleRequest(16, 3),
        m.Batch: m.Batch(np.ones((n, m.STACK + 2, 80, 80), np.uint8), z8, np.zeros((n, 2), np.float32),
                         np.ones(n, np.uint8), z8, z8, z32, np.arange(n), z32 + 0.5, 9, True),
        m.PriorityUpdate: m.PriorityUpdate(np.arange(n), z32 + 1),
        m.CreditRequest: m.CreditRequest("a0", 32),
        m.Credit: m.Credit(True),
        m.ReplayStats: m.ReplayStats(10, 50, 12, 30, {"bad": 1}, {"a0": {"lost": 0}}, {"sample": 2}),
        m.Weights: m.Weights(4, "tiny", {"w": ("<f4", (2, 3), np.ones(6, "<f4").tobytes())}),
    }[kind]


def sample_payload(kind) -> bytes:
    return m.encode(_example(kind))


BOMB_BYTES = 64 << 20


def hostile_frames() -> dict[str, tuple[bytes, str]]:
    """Chunks of 3 steps whose frames are a hostile zstd frame, by what is wrong with it:
    (payload, the reason a receiver counts it under)."""
    fields = msgpack.unpackb(sample_payload(m.TransitionChunk))
    size = 3 * m.FRAME_BYTES
    bomb = zstandard.ZstdCompressor(level=1).compress(bytes(BOMB_BYTES))  # about 2 KB
    # The same frame, its header's 4-byte content size (after magic, descriptor and window)
    # changed to the chunk's size: it would inflate past what it declares.
    liar = bomb[:6] + size.to_bytes(4, "little") + bomb[10:]
    unsized = zstandard.ZstdCompressor(level=1, write_content_size=False).compress(bytes(BOMB_BYTES))
    valid = zstandard.ZstdCompressor(level=1, write_checksum=True).compress(bytes(size))
    flipped = bytearray(valid)
    flipped[-6] ^= 0xFF  # in the last block, before the checksum
    frames = {"bomb": (bomb, "bad_shape"), "lying_header": (liar, "bad_field_value"),
              "no_content_size": (unsized, "bad_field_value"),
              "truncated": (valid[:-5], "bad_field_value"),
              "corrupt": (bytes(flipped), "bad_field_value"),
              "trailing_data": (valid + b"\x00", "bad_field_value"),
              "not_zstd": (bytes(size), "bad_field_value"),
              "one_frame_short": (zstandard.ZstdCompressor().compress(bytes(size - m.FRAME_BYTES)),
                                  "bad_shape")}
    return {name: (msgpack.packb({**fields, "codec": "zstd", "frames": data}, use_bin_type=True), reason)
            for name, (data, reason) in frames.items()}

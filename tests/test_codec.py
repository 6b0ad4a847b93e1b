"""Messages: property-based round trips, and 10,000 hostile payloads per decoder."""
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from hostile import BOMB_BYTES, hostile_frames, hostile_payloads, sample_payload
from proto import messages as m

ids = st.text(st.characters(codec="ascii", categories=["L", "N"]), min_size=1, max_size=64)
u32 = st.integers(0, 2**32)
f32 = st.floats(-1e6, 1e6, width=32)
nonneg = st.floats(0, 1e6, width=32)
unit = st.floats(0, 1, width=32)


def _game_like(rng, n: int) -> np.ndarray:
    """Mostly blank frames with a few shapes, which compress as the game's do."""
    frames = np.zeros((n, 80, 80), np.uint8)
    for f in frames:
        for _ in range(int(rng.integers(0, 4))):
            y, x = rng.integers(0, 76, 2)
            f[y:y + int(rng.integers(1, 20)), x:x + int(rng.integers(1, 20))] = rng.integers(1, 256)
    return frames


@st.composite
def chunks(draw):
    n = draw(st.integers(1, 8))
    rng = np.random.default_rng(draw(u32))
    frames = (_game_like(rng, n) if draw(st.booleans())
              else rng.integers(0, 256, (n, 80, 80), dtype=np.uint8))
    return m.TransitionChunk(
        draw(ids), draw(u32), draw(u32), draw(u32), frames,
        rng.integers(0, 2, n).astype(np.uint8), rng.integers(0, 3, n).astype(np.uint8),
        rng.normal(size=n).astype(np.float32), rng.integers(0, 2, n).astype(np.uint8),
        rng.random(n).astype(np.float32))


@st.composite
def batches(draw):
    n, k = draw(st.integers(0, 6)), draw(st.integers(1, 4))
    rng = np.random.default_rng(draw(u32))
    return m.Batch(rng.integers(0, 256, (n, m.STACK + k, 80, 80), dtype=np.uint8),
                   rng.integers(0, 3, n).astype(np.uint8), rng.normal(size=(n, k)).astype(np.float32),
                   rng.integers(1, k + 1, n).astype(np.uint8), rng.integers(0, 2, n).astype(np.uint8),
                   rng.choice([0, 1, 2, 255], n).astype(np.uint8), rng.random(n).astype(np.float32),
                   rng.integers(0, 2**40, n), rng.random(n).astype(np.float32),
                   draw(u32), draw(st.booleans()), draw(st.sampled_from(m.BATCH_STATUSES)))


@st.composite
def weights(draw):
    rng = np.random.default_rng(draw(u32))
    shapes = draw(st.lists(st.lists(st.integers(0, 5), min_size=1, max_size=3), min_size=1, max_size=4))
    tensors = {f"layer{i}.weight": ("<f4", tuple(s), rng.normal(size=s).astype("<f4").tobytes())
               for i, s in enumerate(shapes)}
    return m.Weights(draw(u32), draw(ids), tensors)


MESSAGES = {
    m.TransitionChunk: chunks(),
    m.Episode: st.builds(m.Episode, ids, u32, u32, st.booleans(), nonneg, st.sampled_from(["", "CACTUS_SMALL", "PTERODACTYL_75"])),
    m.ActorStatus: st.builds(m.ActorStatus, ids, u32, u32, u32, u32, unit,
                             st.dictionaries(ids, u32, max_size=3), nonneg),
    m.Progress: st.builds(m.Progress, u32, unit, u32),
    m.EvalRequest: st.builds(m.EvalRequest, ids, st.integers(1, 2**40), u32, u32,
                             st.integers(1, m.MAX_EVAL_EPISODES), st.integers(1, 2**40)),
    m.Evaluation: st.builds(lambda actor, r, v, seed, n, rng: m.Evaluation(
        actor, r, v, seed, 10_000, np.random.default_rng(rng).integers(0, 50_000, n),
        np.random.default_rng(rng).integers(1, 10_001, n)),
        ids, st.integers(1, 2**40), u32, u32, st.integers(1, m.MAX_EVAL_EPISODES), u32),
    m.SampleRequest: st.builds(m.SampleRequest, st.integers(1, m.MAX_BATCH), st.integers(1, m.MAX_N_STEP)),
    m.Batch: batches(),
    m.PriorityUpdate: st.builds(lambda n, seed: m.PriorityUpdate(
        np.arange(n, dtype=np.int64), np.random.default_rng(seed).random(n).astype(np.float32)),
        st.integers(1, 50), u32),
    m.CreditRequest: st.builds(m.CreditRequest, ids, st.integers(1, m.MAX_CHUNK_STEPS)),
    m.Credit: st.builds(m.Credit, st.booleans()),
    m.ReplayStats: st.builds(m.ReplayStats, u32, u32, u32, u32,
                             st.dictionaries(ids, u32, max_size=3),
                             st.dictionaries(ids, st.dictionaries(ids, u32, max_size=3), max_size=3),
                             st.dictionaries(ids, u32, max_size=2), u32),
    m.Weights: weights(),
}


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def test_every_message_type_is_covered():
    assert set(MESSAGES) == set(m.MESSAGE_TYPES.values())


@pytest.mark.parametrize("kind", list(MESSAGES), ids=lambda k: k.TYPE)
def test_round_trip(kind):
    @settings(max_examples=60, deadline=None)
    @given(MESSAGES[kind])
    def check(msg):
        back = m.decode(m.encode(msg), kind)
        assert all(_same(getattr(msg, f), getattr(back, f)) for f in msg.__dataclass_fields__)

    check()


@pytest.mark.parametrize("kind", list(MESSAGES), ids=lambda k: k.TYPE)
def test_hostile_payloads_raise_only_wire_errors(kind):
    valid = sample_payload(kind)
    reasons = {}
    for payload in hostile_payloads(valid, kind, 10_000):
        try:
            m.decode(payload, kind)
        except m.WireError as exc:
            reasons[exc.reason] = reasons.get(exc.reason, 0) + 1
    assert sum(reasons.values()) > 5_000, reasons
    assert "too_large" in reasons and "not_msgpack" in reasons


def _chunk_fields(**change) -> bytes:
    import msgpack
    d = msgpack.unpackb(sample_payload(m.TransitionChunk))
    d.update(change)
    return msgpack.packb(d, use_bin_type=True)


def _reason(payload: bytes, kind=m.TransitionChunk) -> str:
    with pytest.raises(m.WireError) as exc:
        m.decode(payload, kind)
    return exc.value.reason


@pytest.mark.parametrize("change, reason", [
    ({"actions": bytes([0, 7, 1])}, "bad_field_value"),  # only 0, 1, 2
    ({"terminals": bytes([0, 2, 0])}, "bad_field_value"),
    ({"first": bytes([2, 0, 0])}, "bad_field_value"),
    ({"rewards": np.array([0.1, np.nan, 0.1], "<f4").tobytes()}, "bad_field_value"),
    ({"rewards": np.array([0.1, np.inf, 0.1], "<f4").tobytes()}, "bad_field_value"),
    ({"epsilons": np.array([0.1, -1, 0.1], "<f4").tobytes()}, "bad_field_value"),
    ({"epsilons": np.array([0.1, 1.5, 0.1], "<f4").tobytes()}, "bad_field_value"),
    ({"n": 2000}, "bad_field_value"),
    ({"seq": -1}, "bad_field_value"),
    ({"seq": 1.0}, "bad_field_type"),
    ({"seq": True}, "bad_field_type"),
    ({"v": True}, "wrong_version"),
    ({"v": 2.0}, "wrong_version"),
    ({"actor": "é" * 33}, "bad_field_value"),  # 33 characters, 66 bytes
    ({"actor": "a*"}, "bad_field_value"),
    ({"actor": ""}, "bad_field_value"),
    ({"actions": b"\x00"}, "bad_shape"),
])
def test_each_value_is_checked_against_its_domain(change, reason):
    assert _reason(_chunk_fields(**change)) == reason


def test_frames_cross_as_one_zstd_frame_and_the_raw_forms_are_still_accepted():
    """v4 writes zstd; a v4 chunk in `raw`, a v3 one (without `resent`) and a v2 chunk (raw,
    without `codec`), decode to the same message."""
    import msgpack
    import zstandard

    chunk = m.decode(sample_payload(m.TransitionChunk), m.TransitionChunk)
    wire = msgpack.unpackb(m.encode(chunk))
    assert (wire["v"], wire["codec"], wire["resent"]) == (4, "zstd", False)
    assert zstandard.ZstdDecompressor().decompress(wire["frames"]) == chunk.frames.tobytes()
    raw = chunk.frames.tobytes()
    for change in ({"codec": "raw", "frames": raw}, {"v": 3, "resent": "ignored"},
                   {"v": 2, "frames": raw},
                   {"v": 2, "codec": "zstd", "frames": raw}):  # v2 knows no codec: raw
        back = m.decode(_chunk_fields(**change), m.TransitionChunk)
        assert all(_same(getattr(chunk, f), getattr(back, f)) for f in chunk.__dataclass_fields__)
    wire.pop("codec")
    assert _reason(msgpack.packb(wire)) == "bad_field_type"
    assert _reason(_chunk_fields(codec="lz4")) == "bad_field_value"
    assert _reason(_chunk_fields(v=1)) == "wrong_version"
    assert _reason(_chunk_fields(v=2, frames=raw[:-1])) == "bad_shape"


@pytest.mark.parametrize("name", list(hostile_frames()))
def test_a_hostile_zstd_frame_is_refused_before_it_allocates(name):
    """A bomb (64 MiB of zeros in 2 KB), a header that lies about the size, a frame without
    its size, cut, corrupt or followed by more: each refused with its reason, having
    allocated no more than the chunk's n x 6,400 bytes."""
    import tracemalloc

    import msgpack
    import zstandard

    def peak(fn) -> int:
        tracemalloc.start()
        try:
            fn()
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    payload, reason = hostile_frames()[name]
    if name == "bomb":  # what decompressing it would take: tracemalloc sees zstd's output
        frames = msgpack.unpackb(payload)["frames"]
        assert peak(lambda: zstandard.ZstdDecompressor().decompress(frames)) >= BOMB_BYTES
    got: list[str] = []
    assert peak(lambda: got.append(_reason(payload))) < 3 * m.FRAME_BYTES + 64 * 1024
    assert got == [reason]


def test_a_hostile_zstd_frame_is_counted_under_its_reason():
    from proto.rejections import Rejections, defended

    class Sample:
        def __init__(self, payload):
            self.key_expr, self.payload = "dino/r/transitions/a0", zenoh.ZBytes(payload)

    got, rejections = [], Rejections("test")
    callback = defended(m.TransitionChunk, lambda msg, where: got.append(msg), rejections)
    cases = hostile_frames().values()
    for payload, _ in cases:
        callback(Sample(payload))
    expected = {}
    for _, reason in cases:
        expected[reason] = expected.get(reason, 0) + 1
    assert not got and rejections.snapshot() == expected


def test_real_game_frames_cross_in_a_twentieth_of_their_raw_size():
    """The recorded frames (tests/fixtures/), as an actor's chunks of 32 steps: every chunk
    round-trips, and the whole payloads come to at most 320 B per transition."""
    from bench import game_frames

    chunks = game_frames.chunks(game_frames.load(), 32)
    payloads = [m.encode(c) for c in chunks]
    for c, p in zip(chunks, payloads):
        np.testing.assert_array_equal(m.decode(p, m.TransitionChunk).frames, c.frames)
    assert sum(map(len, payloads)) / sum(map(len, chunks)) <= m.FRAME_BYTES / 20


def test_arrays_cross_as_raw_little_endian_bytes_in_c_order():
    """What proto/README.md declares, whatever the array's layout in memory: a transposed
    frame stack and a strided slice of floats go out as their C-order bytes."""
    import msgpack

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (80, 80, 3), dtype=np.uint8).transpose(2, 0, 1)
    rewards = rng.normal(size=6).astype(">f4")[::2]
    chunk = m.TransitionChunk("a0", 1, 0, 0, frames, np.zeros(3, np.uint8), np.zeros(3, np.uint8),
                              rewards, np.zeros(3, np.uint8), np.zeros(3, np.float32))
    import zstandard

    wire = msgpack.unpackb(m.encode(chunk))
    assert zstandard.ZstdDecompressor().decompress(wire["frames"]) == np.ascontiguousarray(frames).tobytes()
    assert wire["rewards"] == rewards.astype("<f4").tobytes()
    back = m.decode(m.encode(chunk), m.TransitionChunk)
    np.testing.assert_array_equal(back.frames, frames)
    np.testing.assert_array_equal(back.rewards, rewards)


def test_valid_edges_pass():
    m.decode(_chunk_fields(actor="é" * 32), m.TransitionChunk)  # 64 bytes
    m.decode(_chunk_fields(epsilons=np.array([0, 1, 0.5], "<f4").tobytes()), m.TransitionChunk)


def test_small_messages_may_be_a_kilobyte():
    import msgpack
    request = msgpack.packb({"t": "credit_request", "v": 1, "actor": "a0", "steps": 32,
                             "padding": "x" * 900})
    assert 256 < len(request) <= 1024
    assert m.decode(request, m.CreditRequest).steps == 32
    assert _reason(b"\x00" * 1025, m.CreditRequest) == "too_large"


def test_a_message_on_another_actors_key_is_rejected():
    from proto.rejections import Rejections, defended

    class Sample:
        def __init__(self, key, payload):
            self.key_expr, self.payload = key, zenoh.ZBytes(payload)

    got, rejections = [], Rejections("test")
    callback = defended(m.TransitionChunk, lambda msg, where: got.append(msg), rejections)
    callback(Sample("dino/r/transitions/a0", sample_payload(m.TransitionChunk)))
    callback(Sample("dino/r/transitions/intruder", sample_payload(m.TransitionChunk)))
    assert len(got) == 1 and rejections.snapshot() == {"wrong_actor": 1}


def test_the_readme_tables_are_the_declarations():
    from proto import doc
    text = doc.README.read_text()
    assert doc.update(text) == text, "proto/README.md is stale: run python -m proto.doc"
    assert set(doc.block_names(text)) == set(m.MESSAGE_TYPES)


def _weights_with(name: str, spec: list) -> bytes:
    """A Weights payload whose tensor ``name`` is ``spec``, its checksum right."""
    import msgpack
    import zlib

    d = msgpack.unpackb(sample_payload(m.Weights))
    d["tensors"][name] = spec
    crc = 0
    for key in sorted(d["tensors"]):
        data = d["tensors"][key][2]
        crc = zlib.crc32(data if isinstance(data, bytes) else b"", crc)
    d["checksum"] = crc
    return msgpack.packb(d, use_bin_type=True)


@pytest.mark.parametrize("spec, reason", [
    (["<f8", [2], np.zeros(2, "<f8").tobytes()], "bad_field_value"),  # dtype is a value: <f4
    (["<f4", [3], np.zeros(2, "<f8").tobytes()], "bad_shape"),
    ([4, [2], np.zeros(2, "<f4").tobytes()], "bad_field_type"),  # not a str
    (["<f4", [2], np.array([0, np.nan], "<f4").tobytes()], "bad_field_value"),
    (["<f4", [2], np.array([np.inf, 0], "<f4").tobytes()], "bad_field_value"),
    (["<f4", [2], np.zeros(2, "<f4").tobytes()], None),
])
def test_each_tensor_is_checked_against_its_dtype_shape_and_values(spec, reason):
    payload = _weights_with("extra.weight", spec)
    if reason is None:
        assert m.decode(payload, m.Weights).tensors["extra.weight"][1] == (2,)
    else:
        assert _reason(payload, m.Weights) == reason

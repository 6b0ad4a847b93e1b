"""``dino bench codec``: what each codec of the frames makes of an actor's chunks of real
game frames, on the wire and in CPU.

The frames are the recorded fixture (bench/game_frames.py), cut into chunks as an actor
of S steps per chunk sends them (each episode's last chunk flushed early at its end), for
each S of ``--chunk-steps``. Candidates for the frames: raw, zstd at levels 1 and 3, lz4
(its block format), and each frame's difference from the one before it (mod 256, a
chunk's first frame as it is) followed by zstd 1 or lz4. For each: bytes per transition
(every chunk's whole payload, the msgpack map with its other fields, over the frames);
CPU per transition to encode (the actor's side: compress and pack) and to decode (the
replay's side: unpack and decompress to the (n, 80, 80) array), as thread CPU time,
medians of ``--rounds`` passes over the fixture, the candidates in turn within each
round. ``proto`` is the chunk's own ``encode``/``decode`` (proto/messages.py, every field
checked), with the codec it writes.

Zenoh's transport compression (``transport/unicast/compression``, lz4 per batch of a
link): raw chunks of the default size published through a loopback relay that counts the
bytes into a router in this process, with it off and on at both ends (``--no-zenoh``
skips it). ``--record`` records the fixture again from the browser game first.
"""
from __future__ import annotations

import argparse
import socket
import threading
import time

import lz4.block
import msgpack
import numpy as np
import zstandard

from proto.messages import FRAME_BYTES, FRAME_CODEC, TransitionChunk, decode, encode
from proto.schema import to_wire

from . import game_frames
from .common import emit, median

ACTOR_STEP_MS = 2.0  # an actor's loop per step (docs/benchmarks.md, "dino bench env")
TARGET_OF_RAW = 1 / 20  # bytes per transition, at most this share of raw
TARGET_SHARE = 0.05  # encoding, at most this share of the actor's step


def _delta(frames: np.ndarray) -> np.ndarray:
    d = frames.copy()
    d[1:] -= frames[:-1]
    return d


def _undelta(d: np.ndarray) -> np.ndarray:
    return np.cumsum(d, axis=0, dtype=np.uint8)


def _zstd(level: int):
    c, d = zstandard.ZstdCompressor(level=level, write_checksum=True), zstandard.ZstdDecompressor()
    return (lambda b: c.compress(b)), (lambda z, size: d.decompress(z, max_output_size=size))


_LZ4 = (lambda b: lz4.block.compress(b, store_size=False),
        lambda z, size: lz4.block.decompress(z, uncompressed_size=size))


def _candidates() -> dict:
    """name -> (frames array -> bytes, (bytes, n) -> frames array)."""
    shape = (-1, 80, 80)

    def plain(pack, unpack):
        return (lambda f: pack(f.tobytes()),
                lambda z, n: np.frombuffer(unpack(z, n * FRAME_BYTES), np.uint8).reshape(shape))

    def delta(pack, unpack):
        return (lambda f: pack(_delta(f).tobytes()),
                lambda z, n: _undelta(np.frombuffer(unpack(z, n * FRAME_BYTES), np.uint8).reshape(shape)))

    raw = (lambda b: b, lambda z, size: z)
    return {"raw": plain(*raw), "zstd1": plain(*_zstd(1)), "zstd3": plain(*_zstd(3)),
            "lz4": plain(*_LZ4), "delta_zstd1": delta(*_zstd(1)), "delta_lz4": delta(*_LZ4)}


def _rest(chunk: TransitionChunk) -> dict:
    """The chunk's wire map but for ``codec`` and ``frames``."""
    wire = {"t": TransitionChunk.TYPE, "v": TransitionChunk.VERSION, **to_wire(chunk)}
    del wire["codec"], wire["frames"]
    return wire


def _pass(fn, items) -> float:
    start = time.thread_time()
    for item in items:
        fn(item)
    return time.thread_time() - start


def measure(chunks: list[TransitionChunk], rounds: int) -> dict:
    """Per candidate: bytes, encode and decode CPU per transition (medians of rounds)."""
    frames = sum(len(c) for c in chunks)
    rests = [_rest(c) for c in chunks]
    candidates = _candidates()
    payloads = {name: [msgpack.packb({**r, "codec": name, "frames": pack(c.frames)}, use_bin_type=True)
                       for r, c in zip(rests, chunks)] for name, (pack, _) in candidates.items()}
    payloads["proto"] = [encode(c) for c in chunks]
    v2 = [msgpack.packb({**r, "v": 2, "frames": c.frames.tobytes()}, use_bin_type=True)
          for r, c in zip(rests, chunks)]
    for c, p in zip(chunks, payloads["proto"]):  # the codec decodes what it encoded
        np.testing.assert_array_equal(decode(p, TransitionChunk).frames, c.frames)
    for name, (_, unpack) in candidates.items():
        for c, p in zip(chunks, payloads[name]):
            np.testing.assert_array_equal(unpack(msgpack.unpackb(p)["frames"], len(c)), c.frames)
    times: dict[str, dict[str, list[float]]] = {n: {"encode": [], "decode": []} for n in payloads}
    v2_decode = []
    for _ in range(rounds):
        for name, (pack, unpack) in candidates.items():
            times[name]["encode"].append(_pass(lambda rc: msgpack.packb(
                {**rc[0], "codec": name, "frames": pack(rc[1].frames)}, use_bin_type=True),
                list(zip(rests, chunks))))
            times[name]["decode"].append(_pass(lambda p: unpack(
                (d := msgpack.unpackb(p))["frames"], len(d["first"])), payloads[name]))
        times["proto"]["encode"].append(_pass(encode, chunks))
        times["proto"]["decode"].append(_pass(lambda p: decode(p, TransitionChunk), payloads["proto"]))
        v2_decode.append(_pass(lambda p: decode(p, TransitionChunk), v2))
    raw = sum(map(len, payloads["raw"])) / frames
    out = {}
    for name, ps in payloads.items():
        per = sum(map(len, ps)) / frames
        enc, dec = (_us_per_transition(times[name][k], frames) for k in ("encode", "decode"))
        out[name] = {"bytes_per_transition": round(per, 1), "of_raw": round(per / raw, 4),
                     "encode_us_per_transition": enc, "decode_us_per_transition": dec,
                     "encode_share_of_actor_step": round(enc / (ACTOR_STEP_MS * 1e3), 4)}
    out["proto"]["decode_v2_raw_us_per_transition"] = _us_per_transition(v2_decode, frames)
    return out


def _us_per_transition(seconds: list[float], frames: int) -> float:
    return median([s / frames * 1e6 for s in seconds], 2)


class _CountingRelay:
    """A TCP relay from a local port to ``target``, counting the bytes each way."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target, self.up, self.down = target, 0, 0
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._server.accept()
            except OSError:
                return
            server = socket.create_connection(self.target)
            threading.Thread(target=self._pump, args=(client, server, "up"), daemon=True).start()
            threading.Thread(target=self._pump, args=(server, client, "down"), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, way: str) -> None:
        try:
            while data := src.recv(1 << 16):
                setattr(self, way, getattr(self, way) + len(data))
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                s.close()

    def close(self) -> None:
        self._server.close()


def _zenoh_config(mode: str, endpoint: str, compression: bool):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", f'"{mode}"')
    c.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints", f'["{endpoint}"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")  # every byte over the link
    c.insert_json5("transport/unicast/compression/enabled", "true" if compression else "false")
    return c


def zenoh_link_bytes(payloads: list[bytes], frames: int, compression: bool) -> float:
    """Bytes per transition that ``payloads`` cost on a publisher's link to its router."""
    import zenoh

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(_zenoh_config("router", endpoint, compression))
    relay = _CountingRelay(("127.0.0.1", port))
    got = threading.Semaphore(0)
    sub_session = zenoh.open(_zenoh_config("client", endpoint, compression))
    pub_session = zenoh.open(_zenoh_config("client", f"tcp/127.0.0.1:{relay.port}", compression))
    try:
        sub = sub_session.declare_subscriber("bench/codec", lambda sample: got.release())
        pub = pub_session.declare_publisher("bench/codec", congestion_control=zenoh.CongestionControl.BLOCK,
                                            reliability=zenoh.Reliability.RELIABLE)
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        start = relay.up
        for p in payloads:
            pub.put(p)
        for _ in payloads:
            if not got.acquire(timeout=30):
                raise RuntimeError("the subscriber did not get every chunk")
        sent = relay.up - start
        sub.undeclare()
        pub.undeclare()
    finally:
        for s in (pub_session, sub_session, router):
            s.close()
        relay.close()
    return round(sent / frames, 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench codec", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--chunk-steps", default="1,8,32,128,1024",
                        help="steps per chunk to measure (default 1,8,32,128,1024)")
    parser.add_argument("--rounds", type=int, default=5, help="passes per figure (default 5)")
    parser.add_argument("--no-zenoh", action="store_true", help="skip Zenoh's compression")
    parser.add_argument("--record", action="store_true",
                        help=f"record the frames from the browser game first ({game_frames.FIXTURE.name})")
    a = parser.parse_args(argv)
    try:
        sizes = [int(s) for s in a.chunk_steps.split(",")]
    except ValueError:
        sizes = []
    if not sizes or any(not 1 <= s <= 1024 for s in sizes) or a.rounds < 1:
        parser.error("--chunk-steps takes steps in 1..1024, comma-separated; --rounds is >= 1")
    if a.record:
        game_frames.record()
    try:
        arrays = game_frames.load()
    except FileNotFoundError as exc:
        parser.error(str(exc))
    covered = game_frames.summary(arrays)
    print(f"{covered['frames']} frames: " + "; ".join(
        f"{e['frames']} ({'crash' if e['crashed'] else 'cap'}, speed to {e['max_speed']}, "
        f"{e['frames_at_top_speed']} at top speed, {e['night_frames']} at night)"
        for e in covered["episodes"]), flush=True)
    figures: dict = {"bench": "codec", "rounds": a.rounds, "frames": covered, "writes": FRAME_CODEC,
                     "actor_step_ms": ACTOR_STEP_MS, "chunk_steps": {}}
    for steps in sizes:
        figures["chunk_steps"][str(steps)] = rows = measure(game_frames.chunks(arrays, steps), a.rounds)
        print(f"chunks of {steps} steps: B/transition, of raw, encode / decode us per transition")
        for name, r in rows.items():
            print(f"  {name:12} {r['bytes_per_transition']:8.1f} {r['of_raw']:7.4f} "
                  f"{r['encode_us_per_transition']:7.2f} {r['decode_us_per_transition']:7.2f}", flush=True)
    default = figures["chunk_steps"].get("32")
    if default is not None:
        proto = default["proto"]
        figures["targets_met"] = (proto["of_raw"] <= TARGET_OF_RAW and
                                  proto["encode_share_of_actor_step"] <= TARGET_SHARE)
    if not a.no_zenoh:
        chunks = game_frames.chunks(arrays, 32)
        raw = [msgpack.packb({**_rest(c), "codec": "raw", "frames": c.frames.tobytes()}, use_bin_type=True)
               for c in chunks]
        frames = sum(len(c) for c in chunks)
        figures["zenoh_link_bytes_per_transition"] = z = {
            "raw_chunks": zenoh_link_bytes(raw, frames, False),
            "raw_chunks_zenoh_compression": zenoh_link_bytes(raw, frames, True),
            f"{FRAME_CODEC}_chunks": zenoh_link_bytes([encode(c) for c in chunks], frames, False)}
        print("Zenoh link, B/transition at 32 steps: " + ", ".join(f"{k} {v}" for k, v in z.items()))
    emit(figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""10,000 hostile payloads on every key of a training `dino up`, built here as raw msgpack from
proto/README.md alone (none of the code's encoders or decoders): every service stays up,
counts each payload under the reason the contract gives, and training goes on."""
import json
import math
import signal
import struct
import zlib
from collections import Counter

import msgpack
import pytest
import zenoh
import zstandard

from conftest import dino, wait_for
from proto.keys import Keys
from proto.transport import open_client

pytestmark = pytest.mark.slow

PER_KEY = 10_000
ME = "fuzz-x"  # the actor id in the keys the payloads go to
ACTOR = "actor-0"  # dino up's actor, the one an eval_request is for


def _bin(fmt: str, values) -> bytes:
    return struct.pack(f"<{len(values)}{fmt}", *values)


def _valid() -> dict[str, dict]:
    """One valid message of each type, as the README describes it."""
    n = 2
    tensor = _bin("f", [0.0] * 6)
    return {
        "chunk": {"t": "chunk", "v": 3, "actor": ME, "incarnation": 1, "seq": 0,
                  "policy_version": 1, "n": n, "codec": "zstd",
                  "frames": zstandard.ZstdCompressor().compress(bytes(n * 6400)), "first": bytes([1, 0]),
                  "actions": bytes([0, 1]), "rewards": _bin("f", [0, 0.1]),
                  "terminals": bytes([0, 0]), "epsilons": _bin("f", [0.1, 0.1])},
        "priorities": {"t": "priorities", "v": 1, "n": n, "ids": _bin("q", [10**12, 10**12 + 1]),
                       "priorities": _bin("f", [1.0, 2.0])},
        "sample_request": {"t": "sample_request", "v": 1, "batch": 4, "n_step": 1},
        "credit_request": {"t": "credit_request", "v": 1, "actor": ME, "steps": 32},
        "episode": {"t": "episode", "v": 2, "actor": ME, "score": 5, "length": 10,
                    "truncated": False, "speed": 6.0, "obstacle": "CACTUS_SMALL"},
        "actor_status": {"t": "actor_status", "v": 2, "actor": ME, "incarnation": 1,
                         "env_steps": 10, "episodes": 1, "policy_version": 1, "epsilon": 0.1,
                         "rejected": {}, "waited_s": 0.0},
        "replay_stats": {"t": "replay_stats", "v": 3, "size": 1, "capacity": 10, "inserted": 1,
                         "sampled": 0, "rejected": {}, "actors": {}, "rate_limited": {},
                         "priorities_updated": 0, "streams": {}, "incarnation": 1,
                         "inserted_at_start": 0, "sampled_at_start": 0},
        "weights": {"t": "weights", "v": 1, "version": 10**9, "arch": "tiny",
                    "tensors": {"w": ["<f4", [2, 3], tensor]}, "checksum": zlib.crc32(tensor)},
        "progress": {"t": "progress", "v": 1, "env_steps": 10, "epsilon": 0.1, "weights_version": 1},
        "eval_request": {"t": "eval_request", "v": 1, "actor": ACTOR, "round": 10**9,
                         "weights_version": 1, "seed": 2000, "episodes": 1, "max_steps": 10},
        "evaluation": {"t": "evaluation", "v": 1, "actor": ME, "round": 1, "policy_version": 1,
                       "seed": 2000, "max_steps": 100, "n": n, "scores": _bin("q", [5, 6]),
                       "lengths": _bin("q", [10, 100])},
    }


# A field of each type set out of its domain (a bad_field_value), and an array field to cut.
OUT_OF_DOMAIN = {"chunk": ("actions", bytes([0, 7])), "priorities": ("priorities", _bin("f", [1, math.nan])),
                 "sample_request": ("batch", 0), "credit_request": ("steps", 0),
                 "episode": ("score", -1), "actor_status": ("epsilon", 2.0),
                 "replay_stats": ("size", -1), "weights": ("version", -1),
                 "progress": ("epsilon", -1.0), "eval_request": ("episodes", 0),
                 "evaluation": ("round", 0)}
ARRAY = {"chunk": "first", "priorities": "ids", "evaluation": "scores"}
LIMIT = {"chunk": 1024 * 6416 + 4096, "priorities": 512 * 12 + 1024, "replay_stats": 256 * 1024,
         "weights": 32 * 2**20, "evaluation": 1024 + 16 * 100}  # the others: 1 KB


def hostile(kind: str, count: int):
    """(payload, the reason a receiver must count it under), ``count`` of them."""
    valid = _valid()[kind]
    field = next(k for k in valid if k not in ("t", "v"))
    cases = [
        (b"\xc1" + bytes(range(20)), "not_msgpack"),
        (msgpack.packb([1, 2, 3]), "not_a_map"),
        (msgpack.packb({**valid, "t": "nope"}), "wrong_type"),
        (msgpack.packb({**valid, "v": True}), "wrong_version"),
        (msgpack.packb({**valid, "v": float(valid["v"])}), "wrong_version"),
        (msgpack.packb({k: v for k, v in valid.items() if k != field}), "bad_field_type"),
        (msgpack.packb({**valid, field: [None]}), "bad_field_type"),
        (msgpack.packb({**valid, OUT_OF_DOMAIN[kind][0]: OUT_OF_DOMAIN[kind][1]}), "bad_field_value"),
    ]
    if kind in ARRAY:
        cases.append((msgpack.packb({**valid, ARRAY[kind]: valid[ARRAY[kind]][:-1]}), "bad_shape"))
    if "actor" in valid and kind != "credit_request":
        cases.append((msgpack.packb({**valid, "actor": "someone-else"}), "wrong_actor"))
    if kind == "chunk":  # frames that would inflate past n x 6,400 bytes, cut, or raw and short
        bomb = zstandard.ZstdCompressor().compress(bytes(64 << 20))
        cases += [(msgpack.packb({**valid, "frames": bomb}), "bad_shape"),
                  (msgpack.packb({**valid, "frames": valid["frames"][:-1]}), "bad_field_value"),
                  (msgpack.packb({**valid, "v": 2, "frames": bytes(6400)}), "bad_shape")]
    if kind == "weights":
        cases.append((msgpack.packb({**valid, "checksum": valid["checksum"] ^ 1}), "bad_checksum"))
        cases.append((msgpack.packb(valid), "wrong_arch"))  # "tiny" is no network of the actor's
    for i in range(count):
        if i % 1000 == 999:  # a few over the type's size limit (still under the links')
            yield b"\x00" * (LIMIT.get(kind, 1024) + 1), "too_large"
        else:
            yield cases[i % len(cases)]


def test_hostile_payloads_on_every_key_while_training(tmp_path, router_endpoint):
    keys = Keys("fuzz")
    metrics = tmp_path / "fuzz" / "metrics.jsonl"
    up = dino("up", "--run", "fuzz", "--router", router_endpoint, "--runs-dir", str(tmp_path),
              "--preset", "paper", "--min-size", "300", "--log-interval-s", "1",
              "--snapshot-interval-s", "0", "--auth", "off")  # every key open to the fuzzer

    def last():
        lines = metrics.read_text().splitlines() if metrics.exists() else []
        return json.loads(lines[-1]) if lines else None

    plan = [("replay", "put", keys.transitions(ME), "chunk"),
            ("replay", "put", keys.priorities, "priorities"),
            ("replay", "get", keys.sample, "sample_request"),
            ("replay", "get", keys.credit, "credit_request"),
            ("learner", "put", keys.episodes(ME), "episode"),
            ("learner", "put", keys.actor_status(ME), "actor_status"),
            ("learner", "put", keys.replay_stats, "replay_stats"),
            ("actor", "put", keys.weights, "weights"),
            ("learner", "put", keys.evaluations(ME), "evaluation"),
            ("actor", "put", keys.progress, "progress"),
            ("actor", "put", keys.evaluate(ACTOR), "eval_request")]
    expected = {"replay": Counter(), "learner": Counter(), "actor": Counter()}
    try:
        assert wait_for(lambda: (last() or {}).get("updates", 0) > 50, 150, 1), "no training"
        with open_client(router_endpoint) as session:
            for service, how, key, kind in plan:
                if how == "put":
                    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                    reliability=zenoh.Reliability.RELIABLE)
                for payload, reason in hostile(kind, PER_KEY):
                    expected[service][reason] += 1
                    if how == "put":
                        pub.put(payload)
                    else:
                        replies = list(session.get(key, payload=payload, timeout=5))
                        assert replies and all(r.err is not None for r in replies), reason
                if how == "put":
                    pub.undeclare()
            before = last()

            def counted():
                row = last()
                got = {"replay": Counter(row["replay_rejected"]), "learner": Counter(row["rejected"]),
                       "actor": Counter(row["actors_rejected"])}
                return row if got == expected and row["env_steps"] > before["env_steps"] else None

            # Counted while the session is open: closing it would drop what it still holds.
            row = wait_for(counted, 60)
            final = last()
        got = {"replay": final["replay_rejected"], "learner": final["rejected"],
               "actor": final["actors_rejected"]}
        assert row, {s: {"missing": dict(expected[s] - Counter(got[s])),
                         "extra": dict(Counter(got[s]) - expected[s])} for s in expected}
        assert up.poll() is None, "dino up stopped"
        assert row["actors_alive"] == 1 and row["updates"] > before["updates"]
        assert all(math.isfinite(row[k]) for k in ("loss", "q_values", "env_steps_per_s", "updates_per_s"))
    finally:
        up.send_signal(signal.SIGTERM)
        out, _ = up.communicate(timeout=30)
    assert "Traceback" not in out, out[-3000:]

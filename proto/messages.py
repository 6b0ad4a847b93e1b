"""Every message the services exchange, each declared once (``proto.schema``).

Every payload is a msgpack map with ``t`` (message type) and ``v`` (its version) plus the
fields below. ``decode`` checks the size, the map, ``t``, ``v`` and every field against
its declaration before it builds anything, and raises ``WireError`` with a short reason
otherwise. ``proto/README.md``'s field tables are generated from these declarations
(``python -m proto.doc``).
"""
from __future__ import annotations

import zlib

import msgpack
import numpy as np

from .schema import (CODECS, Array, Bool, Counts, Encoded, Field, Float, Int, Str, WireError, build,
                     from_wire, to_wire)

FRAME_H = 80
FRAME_W = 80
FRAME_BYTES = FRAME_H * FRAME_W
STACK = 4
"""Frames per observation; a transition's s and s' share STACK - 1 of them."""

MAX_CHUNK_STEPS = 1024
MAX_BATCH = 512
MAX_N_STEP = 16
MAX_ACTIONS = 3  # 0 noop, 1 jump, 2 duck
UNKNOWN_ACTION = 255
KB = 1024
SMALL_BYTES = KB  # every message without arrays
STATS_BYTES = 256 * KB

REASONS = ("too_large", "not_msgpack", "not_a_map", "wrong_type", "wrong_version",
           "bad_field_type", "bad_field_value", "bad_shape", "bad_checksum", "wrong_actor",
           "empty", "handler_error", "wrong_arch")
"""Every rejection reason a receiver counts (wrong_arch: at the actor only)."""

ACTOR = Field("actor", Str(1, 64, ident=True), "actor id, unique in the run")
EPSILON = Float(0.0, 1.0)


def _steps(lo: int, hi: int, of: str, doc: str) -> Field:
    return Field("n", Int(lo, hi), doc, computed=lambda m: len(getattr(m, of)))


FRAME_CODEC = "zstd"
"""The codec this side writes a chunk's frames in (proto/README.md, "Frame codec")."""

TransitionChunk = build("TransitionChunk", "chunk", 4, MAX_CHUNK_STEPS * (FRAME_BYTES + 16) + 4 * KB,
        "Consecutive steps of one actor; each 80x80 frame crosses the wire once, compressed.", [
    ACTOR,
    Field("incarnation", Int(), "the actor process's life: chosen at process start, larger "
          "than every earlier incarnation of the same id (its start time in ns since the "
          "Unix epoch), constant until the process ends"),
    Field("seq", Int(), "chunk sequence number within the incarnation, 0, 1, 2, ..."),
    Field("policy_version", Int(), "weights version the actor used for these steps"),
    _steps(1, MAX_CHUNK_STEPS, "first", "steps in the chunk"),
    Field("codec", Str(choices=CODECS), "how `frames` is written: `raw`, its bytes as they "
          "are, or `zstd`, one zstd frame of them (\"Frame codec\" below)",
          computed=lambda m: FRAME_CODEC),
    Field("frames", Encoded(Array("u1", ("n", FRAME_H, FRAME_W)), "codec", FRAME_CODEC),
          "the frame observed after each step's action"),
    Field("first", Array("u1", ("n",), 0, 1), "1 marks the reset frame of a new episode"),
    Field("actions", Array("u1", ("n",), 0, MAX_ACTIONS - 1), "0 noop, 1 jump, 2 duck"),
    Field("rewards", Array("<f4", ("n",)), "+0.1 alive, -1 crash"),
    Field("terminals", Array("u1", ("n",), 0, 1), "1 if the game ended (crash) at this step"),
    Field("epsilons", Array("<f4", ("n",), 0.0, 1.0), "the epsilon that chose each action"),
    Field("resent", Bool(), "sent again: the replay had not acknowledged it (\"Resending\" "
          "below)", False),
], {"__len__": lambda self: len(self.first)},
   older={2: {"codec": "raw", "resent": False}, 3: {"resent": False}})

Episode = build("Episode", "episode", 2, SMALL_BYTES,
        "One finished episode of one actor.", [
    ACTOR,
    Field("score", Int(), "the game's own score, as shown on screen"),
    Field("length", Int(), "agent steps"),
    Field("truncated", Bool(), "ended by a step cap, a browser restart or an evaluation "
          "round (`eval_request`), not a crash"),
    Field("speed", Float(0.0), "the game's speed at the end", 0.0),
    Field("obstacle", Str(0, 64), "what the dino ran into, by the game's own type name: "
          "`cactusSmall`, `cactusLarge` or `pterodactyl_<y>` (its height, 50, 75 or 100); empty "
          "when truncated", ""),
])

ActorStatus = build("ActorStatus", "actor_status", 3, SMALL_BYTES,
        "An actor's cumulative counters, published about once a second.", [
    ACTOR,
    Field("incarnation", Int(), "as in its chunks; the counters start again with each"),
    Field("env_steps", Int(), "steps since the process started, evaluation rounds' included"),
    Field("episodes", Int(), "`episode` messages sent since the process started (an "
          "evaluation round's episodes are in its `evaluation`)"),
    Field("policy_version", Int(), "weights version in use"),
    Field("epsilon", EPSILON, "the epsilon it acts with"),
    Field("rejected", Counts(), "payloads the actor refused, per reason", {}),
    Field("waited_s", Float(0.0), "seconds held by the rate limiter", 0.0),
    Field("unsent", Int(), "steps played (in `env_steps`) not yet published: the chunk being "
          "filled, or waiting for credit", 0),
    Field("unacked", Int(), "chunks published that the replay has not yet acknowledged, kept "
          "to be resent", 0),
    Field("dropped", Int(), "chunks given up unacknowledged: the oldest, past the actor's "
          "memory limit for them", 0),
], older={2: {"unsent": 0, "unacked": 0, "dropped": 0}})

Progress = build("Progress", "progress", 1, SMALL_BYTES,
        "The learner's schedule for actors: epsilon to act with and the newest weights.", [
    Field("env_steps", Int(), "the run's total"),
    Field("epsilon", EPSILON, "the epsilon actors act with"),
    Field("weights_version", Int(), "newest published"),
])

MAX_EVAL_EPISODES = 100

EvalRequest = build("EvalRequest", "eval_request", 1, SMALL_BYTES,
        "The learner asks one actor to play greedy episodes with given weights, for its "
        "evaluation while training.", [
    ACTOR,
    Field("round", Int(1), "the learner's count of evaluations asked for in the run, 1, 2, "
          "...; an actor plays each round once"),
    Field("weights_version", Int(), "the version to play: the actor waits until it holds "
          "this one or a newer"),
    Field("seed", Int(), "episode i is played from game seed `seed` + i"),
    Field("episodes", Int(1, MAX_EVAL_EPISODES), "episodes to play"),
    Field("max_steps", Int(1), "each episode is truncated after this many steps"),
])

Evaluation = build("Evaluation", "evaluation", 1, SMALL_BYTES + 16 * MAX_EVAL_EPISODES,
        "The greedy episodes an actor played for an `eval_request`.", [
    ACTOR,
    Field("round", Int(1), "the request's"),
    Field("policy_version", Int(), "the weights version played, the same for every episode"),
    Field("seed", Int(), "the request's"),
    Field("max_steps", Int(1), "the request's"),
    _steps(1, MAX_EVAL_EPISODES, "scores", "episodes played"),
    Field("scores", Array("<i8", ("n",), 0), "each episode's score, as the game shows it"),
    Field("lengths", Array("<i8", ("n",), 1), "each episode's steps, at most `max_steps` (which "
          "means that it reached the cap)"),
])

SampleRequest = build("SampleRequest", "sample_request", 1, SMALL_BYTES,
        "The learner asks the replay for ``batch`` transitions of ``n_step`` steps each.", [
    Field("batch", Int(1, MAX_BATCH), "transitions wanted"),
    Field("n_step", Int(1, MAX_N_STEP), "steps per transition", 1),
])

BATCH_STATUSES = ("ok", "min_size", "rate_limited")

Batch = build("Batch", "batch", 1, MAX_BATCH * ((STACK + MAX_N_STEP) * FRAME_BYTES + 128) + 4 * KB,
        "Sampled transitions of up to ``n_step`` steps each.", [
    Field("frames", Array("u1", ("n", f"{STACK} + n_step", FRAME_H, FRAME_W)),
          "s = frames[i, 0:4]; s' = frames[i, k:k+4] with k = steps[i]; frames past the "
          "episode's end repeat its last frame"),
    Field("actions", Array("u1", ("n",), 0, MAX_ACTIONS - 1), "the action taken in s"),
    Field("rewards", Array("<f4", ("n", "n_step")), "the k-th reward after s; 0 past steps[i]"),
    Field("steps", Array("u1", ("n",), 1, "n_step"), "steps actually taken (fewer at an "
          "episode's end or the newest data)"),
    Field("terminals", Array("u1", ("n",), 0, 1), "1 if the episode ended within those steps"),
    Field("next_actions", Array("u1", ("n",), 0, MAX_ACTIONS - 1, (UNKNOWN_ACTION,)),
          "the action the actor took in s' (255: unknown or ended)"),
    Field("next_epsilons", Array("<f4", ("n",), 0.0, 1.0), "the epsilon the actor used in s' "
          "(Expected SARSA)"),
    Field("ids", Array("<i8", ("n",), 0), "transition ids, for `priorities`"),
    Field("probs", Array("<f4", ("n",), 0.0, 1.0), "probability with which each was drawn"),
    Field("size", Int(), "transitions the draw was made from", 0),
    Field("prioritized", Bool(), "drawn by priority (the learner then weights by importance "
          "sampling)", False),
    Field("status", Str(choices=BATCH_STATUSES), "`ok`; `min_size`: fewer transitions stored "
          "than the replay's minimum; `rate_limited`: the learner is ahead of the "
          "samples-per-insert ratio, ask again", "ok"),
    Field("n", Int(0, MAX_BATCH), "transitions (0 when `status` is not `ok`)",
          computed=lambda m: len(m.actions)),
    Field("n_step", Int(1, MAX_N_STEP), "as requested", computed=lambda m: m.rewards.shape[1]),
], {"__len__": lambda self: len(self.actions),
     "n_step": property(lambda self: self.rewards.shape[1])})

PriorityUpdate = build("PriorityUpdate", "priorities", 1, MAX_BATCH * 12 + KB,
        "New priorities (e.g. |TD error|) for sampled transitions, by their batch ``ids``.", [
    _steps(1, MAX_BATCH, "ids", "priorities in the message"),
    Field("ids", Array("<i8", ("n",), 0), "ids from a batch; ids no longer held are ignored"),
    Field("priorities", Array("<f4", ("n",), 0.0), "the learner sends the absolute TD error + 0.001"),
])

CreditRequest = build("CreditRequest", "credit_request", 2, SMALL_BYTES,
        "An actor asks the replay's rate limiter whether it may insert ``steps`` more, and "
        "which of its chunks the replay holds.", [
    ACTOR,
    Field("steps", Int(1, MAX_CHUNK_STEPS), "the most steps the next chunk will hold"),
    Field("incarnation", Int(), "the incarnation of the actor's chunks; 0: no acknowledgement "
          "wanted (the reply is a `credit` of version 1)", 0),
    Field("oldest", Int(), "the oldest `seq` the actor still keeps to resend (its next `seq` "
          "when it keeps none)", 0),
], older={1: {"incarnation": 0, "oldest": 0}})

Credit = build("Credit", "credit", 2, SMALL_BYTES,
        "The rate limiter's answer, and the replay's acknowledgement of the asker's chunks.", [
    Field("granted", Bool(), "insert now, or wait and ask again"),
    Field("received", Int(), "the first `seq` from the request's `oldest` on that the replay "
          "has not received: the actor resends its chunks from there", 0),
    Field("held", Int(), "the first `seq` from `oldest` on that the replay does not hold for "
          "good (in its log, flushed, or its snapshot): the actor forgets every chunk below it",
          0),
], older={1: {"received": 0, "held": 0}})

ReplayStats = build("ReplayStats", "replay_stats", 4, STATS_BYTES,
        "The replay's cumulative counters, published about once a second.", [
    Field("size", Int(), "transitions that can be sampled"),
    Field("capacity", Int(), "transitions it keeps at most"),
    Field("inserted", Int(), "transitions accepted in the run (a restarted replay counts on "
          "from its snapshot's count)"),
    Field("sampled", Int(), "transitions handed out in batches in the run (likewise)"),
    Field("rejected", Counts(), "payloads refused, per reason", {}),
    Field("actors", Counts(nested=True), "per actor id seen in the last 60 s: `chunks`, "
          "`lost`, `duplicated`, `resent`, `recovered`, `out_of_order`, `restarts` (new "
          "incarnations after the first), `policy_version`, `incarnation`, `last_seq`", {}),
    Field("rate_limited", Counts(), "`sample`, `insert`: requests told to wait", {}),
    Field("priorities_updated", Int(), "transitions whose priority the learner set", 0),
    Field("streams", Counts(), "`chunks`, `lost`, `duplicated`, `resent`, `recovered`, "
          "`out_of_order`, `restarts` summed over every actor id ever seen", {}),
    Field("incarnation", Int(), "the replay process's life: its start time in ns since the "
          "Unix epoch, larger than every earlier one; a new one means a restart: what the "
          "previous one had accepted beyond the new one's `inserted_at_start` is lost", 0),
    Field("inserted_at_start", Int(), "`inserted` when this incarnation started (its "
          "snapshot's count, 0 without one)", 0),
    Field("sampled_at_start", Int(), "`sampled` when this incarnation started", 0),
    Field("log", Counts(), "its chunk log: `chunks` read back from it at start, `torn` torn "
          "records dropped then, `bytes` its size now", {}),
], older={3: {"log": {}}})


def _tensors_checksum(tensors: dict) -> int:
    crc = 0
    for name in sorted(tensors):
        crc = zlib.crc32(tensors[name][2], crc)
    return crc


def not_finite(tensors: dict) -> list[str]:
    """The names of the tensors (a Weights message's) that hold a NaN or an infinity."""
    return [name for name, (_, _, raw) in tensors.items()
            if not np.isfinite(np.frombuffer(raw, "<f4")).all()]


class _Tensors:
    """A map of parameter name to [dtype, shape, raw bytes], dtype always ``<f4``, every
    value finite."""

    def load(self, raw, name, sizes):
        if not isinstance(raw, dict) or not raw:
            raise WireError("bad_field_type", name)
        tensors = {}
        for key, spec in raw.items():
            if not isinstance(key, str) or not isinstance(spec, list) or len(spec) != 3:
                raise WireError("bad_field_type", name)
            dtype, shape, data = spec
            if not isinstance(dtype, str) or not isinstance(shape, list) or not isinstance(data, bytes):
                raise WireError("bad_field_type", f"tensor {key}")
            if dtype != "<f4":  # a value of the field, as its table gives it
                raise WireError("bad_field_value", f"tensor {key}: dtype {dtype[:16]!r}")
            if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape):
                raise WireError("bad_shape", f"tensor {key}")
            count = 1
            for s in shape:
                count *= s
            if count * 4 != len(data):
                raise WireError("bad_shape", f"tensor {key}")
            tensors[key] = (dtype, tuple(shape), data)
        bad = not_finite(tensors)
        if bad:
            raise WireError("bad_field_value", f"tensor {bad[0]}: not finite")
        return tensors

    def dump(self, value):
        return {k: [dt, list(shape), raw] for k, (dt, shape, raw) in value.items()}

    def doc(self) -> tuple[str, str]:
        return "map str → [dtype str, shape list of int, bin]", "dtype `<f4`, finite"


def _weights_post_init(self) -> None:
    if self.checksum == -1:
        self.checksum = _tensors_checksum(self.tensors)


Weights = build("Weights", "weights", 1, 32 * KB * KB,
        "Q-network parameters with a strictly increasing version.", [
    Field("version", Int(), "strictly increasing within a run, never backwards (a resumed "
          "or restarted learner goes on counting)"),
    Field("arch", Str(1, 64, ident=True), "architecture id, e.g. `nature-cnn-4x80x80-a2` or "
          "`dueling-nature-cnn-4x80x80-a3`; a receiver with another architecture rejects it"),
    Field("tensors", _Tensors(), "every parameter of the network (PyTorch `state_dict` names)"),
    Field("checksum", Int(0, 2**32 - 1), "CRC-32 (zlib, unsigned) over the tensors' raw bytes, "
          "concatenated in the order of their names sorted by Unicode code point", -1),
], {"__post_init__": _weights_post_init,
     "compute_checksum": lambda self: _tensors_checksum(self.tensors)})

MAX_PAYLOAD = max(Batch.MAX_BYTES, Weights.MAX_BYTES, TransitionChunk.MAX_BYTES)
"""The largest valid payload; the Zenoh links refuse anything larger before it is stored."""

MESSAGE_TYPES = {m.TYPE: m for m in (TransitionChunk, Episode, ActorStatus, Progress,
                                     EvalRequest, Evaluation, SampleRequest, Batch,
                                     PriorityUpdate, CreditRequest, Credit, ReplayStats,
                                     Weights)}


def _binary_bytes(value) -> int:
    """The bytes that a wire value's binary parts hold, nested ones too."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return len(value)
    if isinstance(value, dict):
        return sum(map(_binary_bytes, value.values()))
    if isinstance(value, list):
        return sum(map(_binary_bytes, value))
    return 0


def wire(msg, version: int | None = None) -> dict:
    """A message as the map its payload holds; ``version``: an older one of its type, for a
    receiver that reads only that (the fields that version lacks left out)."""
    d = {"t": msg.TYPE, "v": msg.VERSION, **to_wire(msg)}
    if version is not None and version != msg.VERSION:
        for name in msg.OLDER[version]:
            del d[name]
        d["v"] = version
    return d


def encode(msg, version: int | None = None) -> bytes:
    """The msgpack bytes of a message (``wire``'s map)."""
    return pack(wire(msg, version))


def pack(d: dict) -> bytes:
    """The msgpack bytes of a message's map ``d``."""
    # msgpack grows its buffer by doubling: a 2.9 MB batch passed 4 MB, where glibc maps a
    # buffer (proto/transport.py) instead of reusing heap, and faulted in all of its pages
    # again for every batch (2.8 ms instead of 0.3 on a 2-core VM). Sized at the outset, the
    # buffer is allocated once, at the message's size.
    return msgpack.Packer(use_bin_type=True, buf_size=_binary_bytes(d) + 4096).pack(d)


def decode(payload, kind):
    """Decode ``payload`` (bytes, or a Zenoh payload: anything with len() and bytes()) as a
    message of class ``kind`` or raise WireError. Its size is checked before it is copied:
    a payload in shared memory never passed the links' size limit."""
    if len(payload) > kind.MAX_BYTES:
        raise WireError("too_large", f"{len(payload)} bytes")
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        payload = bytes(payload)
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError("not_msgpack", type(exc).__name__) from None
    if not isinstance(d, dict):
        raise WireError("not_a_map")
    if d.get("t") != kind.TYPE:
        raise WireError("wrong_type", repr(d.get("t"))[:40])
    v = d.get("v")
    if not isinstance(v, int) or isinstance(v, bool) or (v != kind.VERSION and v not in kind.OLDER):
        raise WireError("wrong_version", repr(v)[:40])
    if v != kind.VERSION:
        d.update(kind.OLDER[v])
    msg = from_wire(kind, d)
    if kind is Weights and msg.compute_checksum() != msg.checksum:
        raise WireError("bad_checksum", f"weights v{msg.version}")
    return msg

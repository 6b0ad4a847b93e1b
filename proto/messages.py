"""Versioned msgpack messages exchanged by the services, with defended decoders.

Every message is a msgpack map with ``t`` (message type) and ``v`` (version) plus its
fields. ``decode`` checks size, type, version, field types and array sizes before it
builds anything, and raises ``WireError`` with a short reason otherwise.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar

import msgpack
import numpy as np

FRAME_H = 80
FRAME_W = 80
FRAME_BYTES = FRAME_H * FRAME_W
STACK = 4
"""Frames per observation; a transition's s and s' share STACK - 1 of them."""

MAX_CHUNK_STEPS = 1024
MAX_BATCH = 4096
MAX_N_STEP = 16
MAX_ID_LEN = 64


class WireError(ValueError):
    """A payload that is not a valid message. ``reason`` is a short, countable label."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _array(raw: Any, dtype: str, count: int, name: str) -> np.ndarray:
    if not isinstance(raw, bytes):
        raise WireError("bad_field_type", name)
    dt = np.dtype(dtype)
    if len(raw) != count * dt.itemsize:
        raise WireError("bad_shape", f"{name}: {len(raw)} bytes for {count} x {dtype}")
    return np.frombuffer(raw, dtype=dt)


def _raw(a: np.ndarray, dtype) -> bytes:
    """The little-endian, row-major bytes of an array, as they travel."""
    return np.ascontiguousarray(a, dtype).tobytes()


def _ident(raw: Any, name: str) -> str:
    if not isinstance(raw, str) or not raw or len(raw) > MAX_ID_LEN or "/" in raw:
        raise WireError("bad_field_type", name)
    return raw


def _int(raw: Any, name: str, lo: int = 0) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int) or raw < lo:
        raise WireError("bad_field_type", name)
    return raw


def _float(raw: Any, name: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise WireError("bad_field_type", name)
    return float(raw)


@dataclass
class TransitionChunk:
    """Consecutive steps of one actor. Each 80x80 frame crosses the wire once.

    Step i carries the frame observed after ``actions[i]``; ``first[i] == 1`` marks the
    reset frame of a new episode (its action, reward and terminal are unused).
    The replay rebuilds the stacks of STACK frames from these.
    """

    TYPE: ClassVar[str] = "chunk"
    VERSION: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = MAX_CHUNK_STEPS * (FRAME_BYTES + 16) + 4096

    actor: str
    incarnation: int  # this actor process's life; seq counts from 0 within it
    seq: int
    policy_version: int
    frames: np.ndarray  # (n, 80, 80) uint8
    first: np.ndarray  # (n,) uint8
    actions: np.ndarray  # (n,) uint8
    rewards: np.ndarray  # (n,) float32
    terminals: np.ndarray  # (n,) uint8
    epsilons: np.ndarray  # (n,) float32, the epsilon that chose actions[i]

    def __len__(self) -> int:
        return len(self.first)

    def fields(self) -> dict:
        return {
            "actor": self.actor, "incarnation": self.incarnation, "seq": self.seq,
            "policy_version": self.policy_version,
            "n": len(self),
            "frames": _raw(self.frames, np.uint8),
            "first": _raw(self.first, np.uint8),
            "actions": _raw(self.actions, np.uint8),
            "rewards": _raw(self.rewards, np.float32),
            "terminals": _raw(self.terminals, np.uint8),
            "epsilons": _raw(self.epsilons, np.float32),
        }

    @classmethod
    def from_fields(cls, d: dict) -> "TransitionChunk":
        n = _int(d.get("n"), "n", 1)
        if n > MAX_CHUNK_STEPS:
            raise WireError("too_large", f"{n} steps")
        return cls(
            actor=_ident(d.get("actor"), "actor"),
            incarnation=_int(d.get("incarnation"), "incarnation"),
            seq=_int(d.get("seq"), "seq"),
            policy_version=_int(d.get("policy_version"), "policy_version"),
            frames=_array(d.get("frames"), "u1", n * FRAME_BYTES, "frames").reshape(n, FRAME_H, FRAME_W),
            first=_array(d.get("first"), "u1", n, "first"),
            actions=_array(d.get("actions"), "u1", n, "actions"),
            rewards=_array(d.get("rewards"), "<f4", n, "rewards"),
            terminals=_array(d.get("terminals"), "u1", n, "terminals"),
            epsilons=_array(d.get("epsilons"), "<f4", n, "epsilons"),
        )


@dataclass
class Episode:
    """One finished episode of one actor; ``score`` is the game's own, as shown."""

    TYPE: ClassVar[str] = "episode"
    VERSION: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = 1024

    actor: str
    score: int
    length: int  # agent steps
    truncated: bool
    speed: float = 0.0  # the game's speed at the end
    obstacle: str = ""  # what the dino ran into ("" when truncated)

    def fields(self) -> dict:
        return {"actor": self.actor, "score": self.score, "length": self.length,
                "truncated": self.truncated, "speed": self.speed, "obstacle": self.obstacle}

    @classmethod
    def from_fields(cls, d: dict) -> "Episode":
        truncated, obstacle = d.get("truncated"), d.get("obstacle")
        if not isinstance(truncated, bool):
            raise WireError("bad_field_type", "truncated")
        if not isinstance(obstacle, str) or len(obstacle) > MAX_ID_LEN:
            raise WireError("bad_field_type", "obstacle")
        return cls(_ident(d.get("actor"), "actor"), _int(d.get("score"), "score"),
                   _int(d.get("length"), "length"), truncated, _float(d.get("speed"), "speed"),
                   obstacle)


@dataclass
class ActorStatus:
    """An actor's cumulative counters, published about once a second."""

    TYPE: ClassVar[str] = "actor_status"
    VERSION: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = 1024

    actor: str
    incarnation: int  # as in its chunks: counters restart at 0 with each incarnation
    env_steps: int
    episodes: int
    policy_version: int
    epsilon: float
    rejected: int = 0  # payloads this actor rejected since start
    waited_s: float = 0.0  # seconds spent waiting for the replay's rate limiter

    def fields(self) -> dict:
        return {"actor": self.actor, "incarnation": self.incarnation,
                "env_steps": self.env_steps, "episodes": self.episodes,
                "policy_version": self.policy_version, "epsilon": self.epsilon,
                "rejected": self.rejected, "waited_s": self.waited_s}

    @classmethod
    def from_fields(cls, d: dict) -> "ActorStatus":
        return cls(_ident(d.get("actor"), "actor"), _int(d.get("incarnation"), "incarnation"),
                   _int(d.get("env_steps"), "env_steps"),
                   _int(d.get("episodes"), "episodes"),
                   _int(d.get("policy_version"), "policy_version"),
                   _float(d.get("epsilon"), "epsilon"), _int(d.get("rejected"), "rejected"),
                   _float(d.get("waited_s"), "waited_s"))


@dataclass
class Progress:
    """The learner's schedule for actors: epsilon to act with and the newest weights."""

    TYPE: ClassVar[str] = "progress"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 1024

    env_steps: int
    epsilon: float
    weights_version: int

    def fields(self) -> dict:
        return {"env_steps": self.env_steps, "epsilon": self.epsilon,
                "weights_version": self.weights_version}

    @classmethod
    def from_fields(cls, d: dict) -> "Progress":
        return cls(_int(d.get("env_steps"), "env_steps"), _float(d.get("epsilon"), "epsilon"),
                   _int(d.get("weights_version"), "weights_version"))


@dataclass
class SampleRequest:
    """The learner asks the replay for ``batch`` transitions of ``n_step`` steps each."""

    TYPE: ClassVar[str] = "sample_request"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 256

    batch: int
    n_step: int = 1

    def fields(self) -> dict:
        return {"batch": self.batch, "n_step": self.n_step}

    @classmethod
    def from_fields(cls, d: dict) -> "SampleRequest":
        batch = _int(d.get("batch"), "batch", 1)
        n_step = _int(d.get("n_step"), "n_step", 1)
        if batch > MAX_BATCH or n_step > MAX_N_STEP:
            raise WireError("too_large", f"batch {batch}, n_step {n_step}")
        return cls(batch, n_step)


BATCH_STATUSES = ("ok", "min_size", "rate_limited")


@dataclass
class Batch:
    """Sampled transitions of up to ``n_step`` steps each.

    ``frames[i]`` holds STACK + n_step frames of one episode: s is ``frames[i, :STACK]``
    and s' is ``frames[i, steps[i]:steps[i] + STACK]`` (frames after an episode's end
    repeat its last frame). ``rewards[i, k]`` is the k-th reward (0 past ``steps[i]``);
    ``terminals[i]`` says the episode ended within those steps. ``next_actions`` and
    ``next_epsilons`` are the action the actor took in s' and the epsilon it used there
    (255 and the last known epsilon where unknown). ``ids`` name the transitions for
    priority updates; ``probs`` are their sampling probabilities and ``size`` the number
    of transitions they were drawn from. An empty batch carries the reason in ``status``.
    """

    TYPE: ClassVar[str] = "batch"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = MAX_BATCH * ((STACK + MAX_N_STEP) * FRAME_BYTES + 128) + 4096

    frames: np.ndarray  # (n, STACK + n_step, 80, 80) uint8
    actions: np.ndarray  # (n,) uint8
    rewards: np.ndarray  # (n, n_step) float32
    steps: np.ndarray  # (n,) uint8, 1..n_step
    terminals: np.ndarray  # (n,) uint8
    next_actions: np.ndarray  # (n,) uint8
    next_epsilons: np.ndarray  # (n,) float32
    ids: np.ndarray  # (n,) int64
    probs: np.ndarray  # (n,) float32
    size: int = 0
    prioritized: bool = False
    status: str = "ok"

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def n_step(self) -> int:
        return self.rewards.shape[1]

    def fields(self) -> dict:
        return {
            "n": len(self), "n_step": self.n_step, "size": self.size,
            "prioritized": self.prioritized, "status": self.status,
            "frames": _raw(self.frames, np.uint8), "actions": _raw(self.actions, np.uint8),
            "rewards": _raw(self.rewards, "<f4"), "steps": _raw(self.steps, np.uint8),
            "terminals": _raw(self.terminals, np.uint8),
            "next_actions": _raw(self.next_actions, np.uint8),
            "next_epsilons": _raw(self.next_epsilons, "<f4"), "ids": _raw(self.ids, "<i8"),
            "probs": _raw(self.probs, "<f4"),
        }

    @classmethod
    def from_fields(cls, d: dict) -> "Batch":
        n = _int(d.get("n"), "n")
        k = _int(d.get("n_step"), "n_step", 1)
        if n > MAX_BATCH or k > MAX_N_STEP:
            raise WireError("too_large", f"batch {n}, n_step {k}")
        status, prioritized = d.get("status"), d.get("prioritized")
        if status not in BATCH_STATUSES or not isinstance(prioritized, bool):
            raise WireError("bad_field_type", "status/prioritized")
        steps = _array(d.get("steps"), "u1", n, "steps")
        if n and (steps.min() < 1 or steps.max() > k):
            raise WireError("bad_field_value", "steps")
        per = (STACK + k) * FRAME_BYTES
        return cls(
            frames=_array(d.get("frames"), "u1", n * per, "frames").reshape(n, STACK + k, FRAME_H, FRAME_W),
            actions=_array(d.get("actions"), "u1", n, "actions"),
            rewards=_array(d.get("rewards"), "<f4", n * k, "rewards").reshape(n, k),
            steps=steps,
            terminals=_array(d.get("terminals"), "u1", n, "terminals"),
            next_actions=_array(d.get("next_actions"), "u1", n, "next_actions"),
            next_epsilons=_array(d.get("next_epsilons"), "<f4", n, "next_epsilons"),
            ids=_array(d.get("ids"), "<i8", n, "ids"),
            probs=_array(d.get("probs"), "<f4", n, "probs"),
            size=_int(d.get("size"), "size"), prioritized=prioritized, status=status,
        )


@dataclass
class PriorityUpdate:
    """New priorities (e.g. |TD error|) for sampled transitions, by their batch ``ids``."""

    TYPE: ClassVar[str] = "priorities"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = MAX_BATCH * 12 + 256

    ids: np.ndarray  # (n,) int64
    priorities: np.ndarray  # (n,) float32, >= 0

    def fields(self) -> dict:
        return {"n": len(self.ids), "ids": _raw(self.ids, "<i8"),
                "priorities": _raw(self.priorities, "<f4")}

    @classmethod
    def from_fields(cls, d: dict) -> "PriorityUpdate":
        n = _int(d.get("n"), "n", 1)
        if n > MAX_BATCH:
            raise WireError("too_large", f"{n} priorities")
        priorities = _array(d.get("priorities"), "<f4", n, "priorities")
        if not np.all(np.isfinite(priorities)) or priorities.min() < 0:
            raise WireError("bad_field_value", "priorities")
        return cls(_array(d.get("ids"), "<i8", n, "ids"), priorities)


@dataclass
class CreditRequest:
    """An actor asks the replay's rate limiter whether it may insert ``steps`` more."""

    TYPE: ClassVar[str] = "credit_request"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 256

    actor: str
    steps: int

    def fields(self) -> dict:
        return {"actor": self.actor, "steps": self.steps}

    @classmethod
    def from_fields(cls, d: dict) -> "CreditRequest":
        steps = _int(d.get("steps"), "steps", 1)
        if steps > MAX_CHUNK_STEPS:
            raise WireError("too_large", f"{steps} steps")
        return cls(_ident(d.get("actor"), "actor"), steps)


@dataclass
class Credit:
    """The rate limiter's answer: insert now, or wait and ask again."""

    TYPE: ClassVar[str] = "credit"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 256

    granted: bool

    def fields(self) -> dict:
        return {"granted": self.granted}

    @classmethod
    def from_fields(cls, d: dict) -> "Credit":
        granted = d.get("granted")
        if not isinstance(granted, bool):
            raise WireError("bad_field_type", "granted")
        return cls(granted)


@dataclass
class ReplayStats:
    """The replay's cumulative counters, published about once a second."""

    TYPE: ClassVar[str] = "replay_stats"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 256 * 1024

    size: int
    capacity: int
    inserted: int  # transitions accepted since start
    sampled: int  # transitions handed out in batches since start
    rejected: dict = field(default_factory=dict)  # reason -> count
    actors: dict = field(default_factory=dict)  # actor id -> {"chunks", "lost", ...: int}
    rate_limited: dict = field(default_factory=dict)  # "sample" / "insert" -> requests told to wait
    priorities_updated: int = 0  # transitions whose priority the learner set

    def fields(self) -> dict:
        return {"size": self.size, "capacity": self.capacity, "inserted": self.inserted,
                "sampled": self.sampled, "rejected": self.rejected, "actors": self.actors,
                "rate_limited": self.rate_limited, "priorities_updated": self.priorities_updated}

    @classmethod
    def from_fields(cls, d: dict) -> "ReplayStats":
        rejected, actors, limited = d.get("rejected"), d.get("actors"), d.get("rate_limited")
        for name, counts in (("rejected", rejected), ("rate_limited", limited)):
            if not isinstance(counts, dict) or not all(
                    isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool)
                    for k, v in counts.items()):
                raise WireError("bad_field_type", name)
        if not isinstance(actors, dict):
            raise WireError("bad_field_type", "actors")
        for k, v in actors.items():
            if not isinstance(k, str) or not isinstance(v, dict) or not all(
                    isinstance(x, str) and isinstance(y, int) and not isinstance(y, bool)
                    for x, y in v.items()):
                raise WireError("bad_field_type", "actors")
        return cls(_int(d.get("size"), "size"), _int(d.get("capacity"), "capacity"),
                   _int(d.get("inserted"), "inserted"), _int(d.get("sampled"), "sampled"),
                   rejected, actors, limited, _int(d.get("priorities_updated"), "priorities_updated"))


@dataclass
class Weights:
    """Q-network parameters with a strictly increasing version.

    ``tensors`` maps a parameter name to (dtype, shape, raw little-endian bytes);
    ``checksum`` is the CRC-32 of all raw bytes in name order.
    """

    TYPE: ClassVar[str] = "weights"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 256 * 1024 * 1024

    version: int
    arch: str
    tensors: dict  # name -> (dtype str, shape tuple, bytes)
    checksum: int = -1

    def __post_init__(self) -> None:
        if self.checksum == -1:
            self.checksum = self.compute_checksum()

    def compute_checksum(self) -> int:
        crc = 0
        for name in sorted(self.tensors):
            crc = zlib.crc32(self.tensors[name][2], crc)
        return crc

    def fields(self) -> dict:
        return {"version": self.version, "arch": self.arch, "checksum": self.checksum,
                "tensors": {k: [dt, list(shape), raw] for k, (dt, shape, raw) in self.tensors.items()}}

    @classmethod
    def from_fields(cls, d: dict) -> "Weights":
        raw = d.get("tensors")
        if not isinstance(raw, dict) or not raw:
            raise WireError("bad_field_type", "tensors")
        tensors = {}
        for name, spec in raw.items():
            if not isinstance(name, str) or not isinstance(spec, list) or len(spec) != 3:
                raise WireError("bad_field_type", "tensors")
            dtype, shape, data = spec
            if dtype not in ("<f4",) or not isinstance(shape, list) or not isinstance(data, bytes):
                raise WireError("bad_field_type", f"tensor {name}")
            if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape):
                raise WireError("bad_shape", f"tensor {name}")
            if int(np.prod(shape, dtype=np.int64)) * 4 != len(data):
                raise WireError("bad_shape", f"tensor {name}")
            tensors[name] = (dtype, tuple(shape), data)
        checksum = _int(d.get("checksum"), "checksum")
        msg = cls(_int(d.get("version"), "version"), _ident(d.get("arch"), "arch"), tensors, checksum)
        if msg.compute_checksum() != checksum:
            raise WireError("bad_checksum", f"weights v{msg.version}")
        return msg


MESSAGE_TYPES = {m.TYPE: m for m in (TransitionChunk, Episode, ActorStatus, Progress,
                                     SampleRequest, Batch, PriorityUpdate, CreditRequest,
                                     Credit, ReplayStats, Weights)}


def encode(msg) -> bytes:
    """The msgpack bytes of a message."""
    return msgpack.packb({"t": msg.TYPE, "v": msg.VERSION, **msg.fields()}, use_bin_type=True)


def decode(payload: bytes, kind):
    """Decode ``payload`` as a message of class ``kind`` or raise WireError."""
    if len(payload) > kind.MAX_BYTES:
        raise WireError("too_large", f"{len(payload)} bytes")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError("not_msgpack", type(exc).__name__) from None
    if not isinstance(d, dict):
        raise WireError("not_a_map")
    if d.get("t") != kind.TYPE:
        raise WireError("wrong_type", repr(d.get("t"))[:40])
    if d.get("v") != kind.VERSION:
        raise WireError("wrong_version", repr(d.get("v"))[:40])
    return kind.from_fields(d)

"""The replay service: stores every actor's transitions and answers batch requests."""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from proto.keys import Keys
from proto.messages import (Batch, ReplayStats, SampleRequest, TransitionChunk, WireError,
                            decode, encode)
from proto.transport import DEFAULT_ROUTER, MSGPACK, Rejections, defended, open_client, status_publisher

from .storage import FrameRing

log = logging.getLogger("replay")


@dataclass
class ReplaySettings:
    router: str = DEFAULT_ROUTER
    """Zenoh router endpoint to connect to."""
    run: str = "dino"
    """Run id: namespaces every key of this run."""
    capacity: int = 50_000
    """Transitions kept; the oldest are evicted first."""
    min_size: int = 1_000
    """No batch is served before this many transitions are stored (the paper's OBSERVATION)."""
    seed: int = 0
    """Seed of the sampler."""
    stats_interval_s: float = 1.0
    """Seconds between two published stats messages."""


class _ActorStream:
    """Sequence bookkeeping of one actor's chunks."""

    def __init__(self) -> None:
        self.last_seq = -1
        self.chunks = 0
        self.lost = 0
        self.duplicated = 0
        self.policy_version = 0

    def as_dict(self) -> dict:
        return {"chunks": self.chunks, "lost": self.lost, "duplicated": self.duplicated,
                "policy_version": self.policy_version}


class Replay:
    """Storage plus the bookkeeping the service reports; safe to call from Zenoh threads."""

    def __init__(self, settings: ReplaySettings) -> None:
        self.settings = settings
        self.ring = FrameRing(settings.capacity)
        self.rng = np.random.default_rng(settings.seed)
        self.rejections = Rejections("replay")
        self.streams: dict[str, _ActorStream] = {}
        self.inserted = 0
        self.sampled = 0
        self._lock = threading.Lock()

    def insert(self, chunk: TransitionChunk, _where: str = "") -> None:
        with self._lock:
            stream = self.streams.setdefault(chunk.actor, _ActorStream())
            if chunk.seq <= stream.last_seq:
                stream.duplicated += 1  # a repeat or a late chunk: its steps are already linked past
                return
            gap = chunk.seq - stream.last_seq - 1
            continues = gap == 0
            if stream.last_seq >= 0:
                stream.lost += gap
            stream.last_seq = chunk.seq
            stream.chunks += 1
            stream.policy_version = chunk.policy_version
            self.inserted += self.ring.add(chunk.actor, chunk.frames, chunk.first, chunk.actions,
                                           chunk.rewards, chunk.terminals, chunk.epsilons,
                                           continues=continues)

    def sample(self, request: SampleRequest) -> Batch:
        with self._lock:
            if self.ring.size < self.settings.min_size:
                return self.ring.sample(0, self.rng)
            batch = self.ring.sample(request.batch, self.rng)
            self.sampled += len(batch)
            return batch

    def stats(self) -> ReplayStats:
        with self._lock:
            return ReplayStats(size=self.ring.size, capacity=self.ring.capacity,
                               inserted=self.inserted, sampled=self.sampled,
                               rejected=self.rejections.snapshot(),
                               actors={k: s.as_dict() for k, s in self.streams.items()})


def _answer(replay: Replay, query: zenoh.Query) -> None:
    where = str(query.key_expr)
    try:
        payload = query.payload
        if payload is None:
            raise WireError("empty")
        request = decode(payload.to_bytes(), SampleRequest)
        query.reply(query.key_expr, encode(replay.sample(request)), encoding=MSGPACK)
    except WireError as exc:
        replay.rejections.add(exc.reason, where)
        query.reply_err(f"rejected: {exc.reason}")
    except Exception:
        replay.rejections.add("handler_error", where)
        log.exception("sample request failed")


def run(settings: ReplaySettings, stop: threading.Event) -> None:
    keys = Keys(settings.run)
    replay = Replay(settings)
    with open_client(settings.router) as session:
        session.declare_subscriber(keys.all_transitions,
                                   defended(TransitionChunk, replay.insert, replay.rejections))
        session.declare_queryable(keys.sample, lambda q: _answer(replay, q))
        stats_pub = status_publisher(session, keys.replay_stats)
        token = session.liveliness().declare_token(keys.alive("replay", "0"))
        log.info("replay up: run %s, capacity %d, serving batches from %d transitions",
                 settings.run, settings.capacity, settings.min_size)
        while not stop.wait(settings.stats_interval_s):
            stats_pub.put(encode(replay.stats()))
        token.undeclare()
        s = replay.stats()
        log.info("replay stopping: %d stored, %d inserted, %d sampled", s.size, s.inserted, s.sampled)

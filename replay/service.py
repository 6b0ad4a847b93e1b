"""The replay service: stores every actor's transitions and answers batch requests."""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from proto.keys import Keys
from proto.runs import resumes
from proto.messages import (Credit, CreditRequest, PriorityUpdate, ReplayStats, SampleRequest,
                            TransitionChunk, WireError, decode, encode)
from proto.transport import (MSGPACK, Rejections, defended, open_client, release_free_memory,
                             status_publisher)

from .rate_limiter import SampleToInsertRatio
from .settings import ReplaySettings
from .storage import empty_batch
from .table import Table

log = logging.getLogger("replay")

SNAPSHOT_FILE = "replay.npz"
ACTIVE_S = 60.0  # an actor not heard from for this long drops out of the published stats


class _ActorStream:
    """Sequence bookkeeping of one actor id's chunks, across its incarnations.

    Each incarnation (one actor process) numbers its chunks from 0; a newer incarnation
    starts a new stream, and chunks of an older one that arrive after it are late.
    """

    MAX_MISSING = 1024
    COUNTERS = ("chunks", "lost", "duplicated", "out_of_order", "restarts")

    def __init__(self) -> None:
        self.incarnation = 0  # none seen yet: an actor's incarnations are larger
        self.last_seq = -1
        self.chunks = 0
        self.lost = 0
        self.duplicated = 0
        self.out_of_order = 0
        self.restarts = 0
        self.policy_version = 0
        self.missing: set[int] = set()
        self.seen = time.monotonic()  # when its last chunk arrived

    def accept(self, incarnation: int, seq: int) -> bool | None:
        """True: follows the previous chunk; False: starts a stream (a new incarnation) or
        follows a gap; None: drop it (late or repeated)."""
        self.seen = time.monotonic()
        if incarnation < self.incarnation:
            self.out_of_order += 1  # a departed process's chunk, after its successor's
            return None
        new_life = incarnation > self.incarnation
        if new_life:
            self.restarts += self.chunks > 0
            self.incarnation, self.last_seq = incarnation, -1
            self.missing.clear()
        if seq <= self.last_seq:
            if seq in self.missing:  # counted lost when the gap was seen; it came late
                self.missing.discard(seq)
                self.lost -= 1
                self.out_of_order += 1
            else:
                self.duplicated += 1
            return None
        gap = seq - self.last_seq - 1  # each incarnation's first chunk is seq 0
        if gap and len(self.missing) + gap <= self.MAX_MISSING:
            self.missing.update(range(self.last_seq + 1, seq))
        self.lost += gap
        self.last_seq = seq
        self.chunks += 1
        return gap == 0 and not new_life

    def as_dict(self) -> dict:
        return {"chunks": self.chunks, "lost": self.lost, "duplicated": self.duplicated,
                "out_of_order": self.out_of_order, "restarts": self.restarts,
                "policy_version": self.policy_version, "incarnation": self.incarnation,
                "last_seq": self.last_seq}

    @classmethod
    def from_dict(cls, d: dict) -> "_ActorStream":
        s = cls()
        for name, value in d.items():
            setattr(s, name, value)
        return s


class Replay:
    """Storage, rate limiter and bookkeeping; safe to call from Zenoh threads."""

    def __init__(self, settings: ReplaySettings) -> None:
        self.settings = settings
        self.table = Table(settings.capacity, prioritized=settings.prioritized,
                              alpha=settings.alpha)
        self.limiter = SampleToInsertRatio(settings.samples_per_insert, settings.min_size,
                                           settings.rate_tolerance)
        self.rng = np.random.default_rng(settings.seed)
        self.rejections = Rejections("replay")
        self.streams: dict[str, _ActorStream] = {}
        self.incarnation = time.time_ns()
        self.inserted = self.inserted_at_start = 0
        self.sampled = self.sampled_at_start = 0
        self.waits = {"sample": 0, "insert": 0}  # requests the rate limiter told to wait
        self.priorities_updated = 0
        self._lock = threading.Lock()

    def insert(self, chunk: TransitionChunk, _where: str = "") -> None:
        with self._lock:
            stream = self.streams.setdefault(chunk.actor, _ActorStream())
            continues = stream.accept(chunk.incarnation, chunk.seq)
            if continues is None:
                return
            stream.policy_version = chunk.policy_version
            self.inserted += self.table.add(chunk.actor, chunk.frames, chunk.first, chunk.actions,
                                           chunk.rewards, chunk.terminals, chunk.epsilons,
                                           continues=continues)

    def sample(self, request: SampleRequest):
        with self._lock:
            size = self.table.size
            if not self.limiter.can_sample(size, self.inserted, self.sampled, request.batch):
                status = "min_size" if size < self.limiter.min_size else "rate_limited"
                self.waits["sample"] += status == "rate_limited"
                return empty_batch(request.n_step, status)
            batch = self.table.sample(request.batch, self.rng, request.n_step)
            self.sampled += len(batch)
            return batch

    def credit(self, request: CreditRequest) -> Credit:
        with self._lock:
            granted = self.limiter.can_insert(self.table.size, self.inserted, self.sampled,
                                              request.steps)
            self.waits["insert"] += not granted
            return Credit(granted)

    def update_priorities(self, msg: PriorityUpdate, _where: str = "") -> None:
        with self._lock:
            self.priorities_updated += self.table.update_priorities(msg.ids, msg.priorities)

    def stats(self) -> ReplayStats:
        """Counters; ``actors`` only those heard from in the last ACTIVE_S seconds, the
        totals over every actor ever seen."""
        with self._lock:
            recent = time.monotonic() - ACTIVE_S
            return ReplayStats(size=self.table.size, capacity=self.table.capacity,
                               inserted=self.inserted, sampled=self.sampled,
                               rejected=self.rejections.snapshot(),
                               actors={k: s.as_dict() for k, s in self.streams.items()
                                       if s.seen >= recent},
                               rate_limited=dict(self.waits),
                               priorities_updated=self.priorities_updated,
                               streams={c: sum(getattr(s, c) for s in self.streams.values())
                                        for c in _ActorStream.COUNTERS},
                               incarnation=self.incarnation,
                               inserted_at_start=self.inserted_at_start,
                               sampled_at_start=self.sampled_at_start)

    def save(self, path: Path) -> None:
        with self._lock:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.table.save(path, {"inserted": self.inserted, "sampled": self.sampled,
                                  "streams": {k: s.as_dict() for k, s in self.streams.items()}})

    def load(self, path: Path) -> None:
        with self._lock:
            extra = self.table.load(path)
            self.inserted = self.inserted_at_start = extra["inserted"]
            self.sampled = self.sampled_at_start = extra["sampled"]
            self.streams = {k: _ActorStream.from_dict(v) for k, v in extra["streams"].items()}


class SnapshotError(RuntimeError):
    pass


def _queryable(replay: Replay, kind, answer):
    """A queryable callback that decodes ``kind``, replies ``answer(msg)``, never raises."""

    def callback(query: zenoh.Query) -> None:
        where = str(query.key_expr)
        try:
            if query.payload is None:
                raise WireError("empty")
            reply = answer(decode(query.payload, kind))
            query.reply(query.key_expr, encode(reply), encoding=MSGPACK)
        except WireError as exc:
            replay.rejections.add(exc.reason, where)
            query.reply_err(f"rejected: {exc.reason}")
        except Exception:
            replay.rejections.add("handler_error", where)
            log.exception("query on %s failed", where)

    return callback


def run(settings: ReplaySettings, stop: threading.Event) -> None:
    keys = Keys(settings.run)
    replay = Replay(settings)
    snapshot = Path(settings.runs_dir) / settings.run / "replay" / SNAPSHOT_FILE
    if resumes(settings.resume, snapshot.is_file()):
        if not snapshot.is_file():
            raise SnapshotError(f"no replay snapshot at {snapshot}; start without --resume, or "
                                f"pass the --run and --runs-dir of the run to continue")
        try:
            replay.load(snapshot)
        except (ValueError, KeyError, OSError) as exc:
            raise SnapshotError(f"cannot resume from {snapshot}: {exc}") from None
        log.info("replay resumed %d transitions from %s", replay.table.size, snapshot)
    with open_client(settings.router, credentials=settings.credentials,
                     shm_pool=settings.shm_mb << 20) as session:
        session.declare_subscriber(keys.all_transitions,
                                   defended(TransitionChunk, replay.insert, replay.rejections))
        session.declare_subscriber(keys.priorities,
                                   defended(PriorityUpdate, replay.update_priorities, replay.rejections))
        session.declare_queryable(keys.sample, _queryable(replay, SampleRequest, replay.sample))
        session.declare_queryable(keys.credit, _queryable(replay, CreditRequest, replay.credit))
        stats_pub = status_publisher(session, keys.replay_stats)
        token = session.liveliness().declare_token(keys.alive("replay", "0"))
        log.info("replay up: run %s, capacity %d, %s sampling from %d transitions, "
                 "samples per insert %s", settings.run, settings.capacity,
                 "prioritized" if settings.prioritized else "uniform", settings.min_size,
                 settings.samples_per_insert if replay.limiter.enabled else "unlimited")
        next_snapshot = time.monotonic() + settings.snapshot_interval_s
        while not stop.wait(settings.stats_interval_s):
            stats_pub.put(encode(replay.stats()))
            release_free_memory()
            if settings.snapshot_interval_s > 0 and time.monotonic() >= next_snapshot:
                replay.save(snapshot)
                next_snapshot = time.monotonic() + settings.snapshot_interval_s
        token.undeclare()
    if settings.snapshot_interval_s > 0:
        replay.save(snapshot)
    s = replay.stats()
    log.info("replay stopped: %d stored, %d inserted, %d sampled; snapshot %s", s.size,
             s.inserted, s.sampled, snapshot if settings.snapshot_interval_s > 0 else "off")

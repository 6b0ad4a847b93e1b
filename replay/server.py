"""The replay's state and operations, free of Zenoh: its table, the actors' streams, its
stats, its snapshot and its chunk log."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from proto.messages import (Batch, Credit, CreditRequest, PriorityUpdate, ReplayStats,
                            SampleRequest, TransitionChunk, WireError, decode, encode)
from proto.rejections import Rejections

from . import chunk_log
from .chunk_log import ChunkLog
from .rate_limiter import CreditLine, SampleToInsertRatio
from .settings import ReplaySettings
from .streams import EVERY, Streams, Take
from .table import Table

ACTIVE_S = 60.0  # an actor not heard from for this long drops out of the published stats


class SnapshotError(RuntimeError):
    pass


class Replay:
    """Table and streams behind one lock; safe to call from Zenoh threads."""

    def __init__(self, settings: ReplaySettings) -> None:
        self.settings = settings
        limiter = SampleToInsertRatio(settings.samples_per_insert, settings.min_size,
                                      settings.rate_tolerance)
        self.table = Table(settings.capacity, prioritized=settings.prioritized,
                           alpha=settings.alpha, limiter=limiter)
        self.rng = np.random.default_rng(settings.seed)
        self.rejections = Rejections("replay")
        self.streams = Streams()
        self.incarnation = time.time_ns()
        self.inserted_at_start = self.sampled_at_start = 0
        self.priorities_updated = 0
        self.credit_line = CreditLine()
        self._sampling_held = False  # the learner's last request was told to wait
        self.log: ChunkLog | None = None  # without one, a chunk is held once stored
        self.log_counts = {"chunks": 0, "torn": 0}  # read back from the log at start
        self._flush = 1  # the log flush that chunks stored now go to disk with
        self._durable = 0  # every flush up to this one is on disk
        self._lock = threading.Lock()

    def insert(self, chunk: TransitionChunk, _where: str = "", payload: bytes | None = None) -> None:
        """Store a chunk unless it is held already; ``payload``: its bytes as they came, for
        the log (else encoded again)."""
        with self._lock:
            take = self.streams.accept(chunk.actor, chunk.incarnation, chunk.seq,
                                       chunk.policy_version, chunk.resent, self._flush,
                                       self._durable)
            if take is Take.DROP:
                return
            self.table.add(chunk.actor, chunk.frames, chunk.first, chunk.actions, chunk.rewards,
                           chunk.terminals, chunk.epsilons, continues=take is Take.CONTINUES,
                           newest=take is not Take.FILLS)
            if self.log is not None:
                self.log.append(payload if payload is not None else encode(chunk))

    def sample(self, request: SampleRequest) -> Batch:
        with self._lock:
            batch = self.table.sample(request.batch, self.rng, request.n_step)
            self._sampling_held = batch.status == "rate_limited"
            return batch

    def credit(self, request: CreditRequest) -> Credit:
        """The rate limiter's answer, first come first served (``CreditLine``): no actor's
        request is granted while another's, refused earlier, still waits, unless the learner
        waits too (a request wider than the limiter's window would then hold everyone for
        good)."""
        now = time.monotonic()
        with self._lock:
            received, held = self.streams.acknowledge(
                request.actor, request.incarnation, request.oldest,
                self._durable if self.log is not None else EVERY)
            if self.credit_line.ahead_of(request.actor, now) and not self._sampling_held:
                self.table.waits["insert"] += 1
                return Credit(False, received, held)
            granted = self.table.can_insert(request.steps)
            self.credit_line.answered(request.actor, granted, now)
            return Credit(granted, received, held)

    def update_priorities(self, msg: PriorityUpdate, _where: str = "") -> None:
        with self._lock:
            self.priorities_updated += self.table.update_priorities(msg.ids, msg.priorities)

    @property
    def inserted(self) -> int:
        return self.table.inserted

    def stats(self) -> ReplayStats:
        """Counters; ``actors`` only those heard from in the last ACTIVE_S seconds, the
        totals over every actor ever seen."""
        with self._lock:
            t = self.table
            return ReplayStats(size=t.size, capacity=t.capacity, inserted=t.inserted,
                               sampled=t.sampled, rejected=self.rejections.snapshot(),
                               actors=self.streams.recent(ACTIVE_S), rate_limited=dict(t.waits),
                               priorities_updated=self.priorities_updated,
                               streams=self.streams.totals(), incarnation=self.incarnation,
                               inserted_at_start=self.inserted_at_start,
                               sampled_at_start=self.sampled_at_start,
                               log={**self.log_counts, "bytes": self.log.size} if self.log else {})

    def flush_log(self) -> None:
        """Write the log's new records to disk; the chunks in them count as held once it
        has them. Inserts go on while it writes."""
        with self._lock:
            data, flush = self.log.take(), self._flush
            self._flush += 1
        self.log.write(data)
        with self._lock:
            self._durable = flush

    def save(self, path: Path) -> None:
        """Write a snapshot; the log, whose chunks it holds, starts again empty."""
        with self._lock:
            path.parent.mkdir(parents=True, exist_ok=True)
            base = str(time.time_ns())
            self.table.save(path, {"streams": self.streams.state(), "log_base": base})
            if self.log is not None:
                self.log.start(base)
                self._durable, self._flush = self._flush, self._flush + 1

    def start_log(self, log: ChunkLog) -> None:
        """Log from now on, from an empty replay."""
        log.start("")
        self.log = log

    def load(self, path: Path, log: ChunkLog | None = None) -> None:
        """Restore a snapshot, then the chunks of ``log`` that go on from it, and log on
        there; SnapshotError names the fix where there is nothing to read."""
        there = log is not None and log.path.is_file()
        if not path.is_file() and not there:
            raise SnapshotError(f"no replay snapshot at {path}; start without --resume, or "
                                f"pass the --run and --runs-dir of the run to continue")
        with self._lock:
            base = ""
            if path.is_file():
                try:
                    extra = self.table.load(path)
                except (ValueError, KeyError, OSError) as exc:
                    raise SnapshotError(f"cannot resume from {path}: {exc}") from None
                self.streams = Streams(extra["streams"])
                base = extra.get("log_base", "")
        if log is not None:
            self._replay_log(log, base)
        with self._lock:
            self.inserted_at_start, self.sampled_at_start = self.table.inserted, self.table.sampled
            self._durable, self._flush = self._flush, self._flush + 1  # all read back is held

    def _replay_log(self, log: ChunkLog, base: str) -> None:
        """Store again the chunks of the log that goes on from snapshot ``base``, and log on
        after them (after its torn tail is cut off)."""
        found = chunk_log.read(log.path)
        if found.base != base:
            log.start(base)  # none, torn at its head, or older than the snapshot
            self.log_counts["torn"] += found.torn
            self.log = log
            return
        for payload in found.payloads:
            try:
                self.insert(decode(payload, TransitionChunk))
            except WireError:
                self.log_counts["torn"] += 1
                continue
            self.log_counts["chunks"] += 1
        self.log_counts["torn"] += found.torn
        log.resume(found.good_bytes)
        self.log = log

"""The replay's state and operations, free of Zenoh: its table, the actors' streams, its
stats and its snapshot."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from proto.messages import (Batch, Credit, CreditRequest, PriorityUpdate, ReplayStats,
                            SampleRequest, TransitionChunk)
from proto.rejections import Rejections

from .rate_limiter import CreditLine, SampleToInsertRatio
from .settings import ReplaySettings
from .streams import Streams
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
        self._lock = threading.Lock()

    def insert(self, chunk: TransitionChunk, _where: str = "") -> None:
        with self._lock:
            continues = self.streams.accept(chunk.actor, chunk.incarnation, chunk.seq,
                                            chunk.policy_version)
            if continues is None:
                return
            self.table.add(chunk.actor, chunk.frames, chunk.first, chunk.actions, chunk.rewards,
                           chunk.terminals, chunk.epsilons, continues=continues)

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
            if self.credit_line.ahead_of(request.actor, now) and not self._sampling_held:
                self.table.waits["insert"] += 1
                return Credit(False)
            granted = self.table.can_insert(request.steps)
            self.credit_line.answered(request.actor, granted, now)
            return Credit(granted)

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
                               sampled_at_start=self.sampled_at_start)

    def save(self, path: Path) -> None:
        with self._lock:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.table.save(path, {"streams": self.streams.state()})

    def load(self, path: Path) -> None:
        """Restore a snapshot; SnapshotError names the fix where there is none to read."""
        if not path.is_file():
            raise SnapshotError(f"no replay snapshot at {path}; start without --resume, or "
                                f"pass the --run and --runs-dir of the run to continue")
        with self._lock:
            try:
                extra = self.table.load(path)
            except (ValueError, KeyError, OSError) as exc:
                raise SnapshotError(f"cannot resume from {path}: {exc}") from None
            self.inserted_at_start, self.sampled_at_start = self.table.inserted, self.table.sampled
            self.streams = Streams(extra["streams"])

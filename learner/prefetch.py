"""Batches requested from the replay ahead of the training loop, on a thread of their own:
each request to one replay shard, chosen in proportion to the shards' sizes."""
from __future__ import annotations

import dataclasses
import logging
import queue
import threading
from typing import Callable, NamedTuple

import numpy as np
import zenoh

from proto.keys import Keys
from proto.messages import MAX_BATCH, UNKNOWN_ACTION, Batch, SampleRequest, WireError, decode, encode
from proto.rejections import Rejections
from proto.schema import Array

from .settings import LearnerSettings

log = logging.getLogger("learner")

PER_TRANSITION = tuple(f.name for f in Batch.FIELDS
                       if isinstance(f.kind, Array) and f.kind.shape[0] == "n")
"""The Batch fields declared with one row per transition."""


def split(batch: Batch, size: int) -> list[Batch]:
    """``batch`` as consecutive batches of ``size`` transitions (the last may be shorter)."""
    if len(batch) <= size:
        return [batch]
    return [dataclasses.replace(batch, **{name: getattr(batch, name)[i:i + size]
                                          for name in PER_TRANSITION})
            for i in range(0, len(batch), size)]


class Drawn(NamedTuple):
    """A batch and the replay shard it came from (its priorities go back there)."""

    shard: int
    batch: Batch


def choose_shard(sizes: dict[int, int], rng: np.random.Generator) -> int | None:
    """A shard drawn in proportion to its size (uniformly while none holds anything), so
    that every transition stored is as likely to be sampled whichever shard holds it;
    None when no shard answers."""
    if not sizes:
        return None
    shards = sorted(sizes)
    weights = np.array([sizes[i] for i in shards], float)
    if weights.sum() <= 0:
        return shards[int(rng.integers(len(shards)))]
    return shards[int(rng.choice(len(shards), p=weights / weights.sum()))]


def batches_per_request(settings: LearnerSettings) -> int:
    """The settings' batches_per_request, as many as one request may hold (MAX_BATCH)."""
    return max(1, min(settings.batches_per_request, MAX_BATCH // settings.batch_size))


class Prefetcher:
    """Keeps up to ``prefetch`` batches requested ahead, on its own thread; each request
    draws ``batches_per_request`` of them at once."""

    RATE_LIMITED_WAIT_S = 0.005

    def __init__(self, session: zenoh.Session, keys: Keys, settings: LearnerSettings,
                 rejections: Rejections, sizes: Callable[[], dict[int, int]]) -> None:
        """``sizes()``: the size of each shard that answers (``FleetCounters.shard_sizes``)."""
        self.batches: queue.Queue[Drawn] = queue.Queue(maxsize=settings.prefetch)
        self.waiting_for_data = True
        self.rate_limited = 0  # requests the replay's rate limiter told to wait
        self._queriers = {i: session.declare_querier(keys.of_shard(i).sample, timeout=5.0)
                          for i in range(settings.replay_shards)}
        self._sizes = sizes
        self._rng = np.random.default_rng(settings.seed)
        self._batch_size = settings.batch_size
        self._request = encode(SampleRequest(settings.batch_size * batches_per_request(settings),
                                             settings.n_step))
        self._stop = threading.Event()
        self._n_actions = settings.n_actions
        self._rejections = rejections
        self._thread = threading.Thread(target=self._run, name="prefetch", daemon=True)
        self._thread.start()

    def next(self, timeout_s: float) -> Drawn | None:
        """The next batch, or None when none came within ``timeout_s``."""
        try:
            return self.batches.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        """Ends the thread and waits for it: one still inside a query when the process exits
        aborts it ("FATAL: exception not rethrown"), so this comes before the session closes."""
        self._stop.set()
        self._thread.join()

    def _fetch(self, shard: int) -> Batch | None:
        for reply in self._queriers[shard].get(payload=self._request):
            if reply.ok is None:
                continue
            try:
                batch = decode(reply.ok.payload, Batch)
                known = batch.next_actions[batch.next_actions != UNKNOWN_ACTION]
                if len(batch) and max(batch.actions.max(), known.max(initial=0)) >= self._n_actions:
                    raise WireError("bad_field_value", f"an action not below {self._n_actions}")
                return batch
            except WireError as exc:
                self._rejections.add(exc.reason, f"replay/{shard}/sample")
        return None

    def _run(self) -> None:
        answering = True
        while not self._stop.is_set():
            # A shard is drawn among those whose stats come; with none yet, any (a replay
            # answers a sample before its first stats).
            shard = choose_shard(self._sizes() or dict.fromkeys(self._queriers, 0), self._rng)
            if shard not in self._queriers:  # a shard beyond this learner's --replay-shards
                shard = int(self._rng.integers(len(self._queriers)))
            batch = self._fetch(shard)
            if (batch is not None) != answering:
                answering = batch is not None
                if answering:
                    log.info("the replay answers again: training goes on")
                else:
                    log.warning("no replay answers on replay/%d/sample: training pauses until "
                                "one does", shard)
            if batch is not None and batch.status == "rate_limited":
                self.rate_limited += 1
                self._stop.wait(self.RATE_LIMITED_WAIT_S)  # the actors are behind: let them insert
                continue
            if batch is None or len(batch) == 0:
                self.waiting_for_data = True
                self._stop.wait(0.2)  # no replay yet, or fewer transitions than its min size
                continue
            self.waiting_for_data = False
            for part in split(batch, self._batch_size):
                while not self._stop.is_set():
                    try:
                        self.batches.put(Drawn(shard, part), timeout=0.2)
                        break
                    except queue.Full:
                        pass

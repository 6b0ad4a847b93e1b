"""Batches requested from the replay ahead of the training loop, on a thread of their own."""
from __future__ import annotations

import dataclasses
import logging
import queue
import threading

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


def batches_per_request(settings: LearnerSettings) -> int:
    """The settings' batches_per_request, as many as one request may hold (MAX_BATCH)."""
    return max(1, min(settings.batches_per_request, MAX_BATCH // settings.batch_size))


class Prefetcher:
    """Keeps up to ``prefetch`` batches requested ahead, on its own thread; each request
    draws ``batches_per_request`` of them at once."""

    RATE_LIMITED_WAIT_S = 0.005

    def __init__(self, session: zenoh.Session, keys: Keys, settings: LearnerSettings,
                 rejections: Rejections) -> None:
        self.batches: queue.Queue[Batch] = queue.Queue(maxsize=settings.prefetch)
        self.waiting_for_data = True
        self.rate_limited = 0  # requests the replay's rate limiter told to wait
        self._querier = session.declare_querier(keys.sample, timeout=5.0)
        self._batch_size = settings.batch_size
        self._request = encode(SampleRequest(settings.batch_size * batches_per_request(settings),
                                             settings.n_step))
        self._stop = threading.Event()
        self._n_actions = settings.n_actions
        self._rejections = rejections
        self._thread = threading.Thread(target=self._run, name="prefetch", daemon=True)
        self._thread.start()

    def next(self, timeout_s: float) -> Batch | None:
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

    def _fetch(self) -> Batch | None:
        for reply in self._querier.get(payload=self._request):
            if reply.ok is None:
                continue
            try:
                batch = decode(reply.ok.payload, Batch)
                known = batch.next_actions[batch.next_actions != UNKNOWN_ACTION]
                if len(batch) and max(batch.actions.max(), known.max(initial=0)) >= self._n_actions:
                    raise WireError("bad_field_value", f"an action not below {self._n_actions}")
                return batch
            except WireError as exc:
                self._rejections.add(exc.reason, "replay/sample")
        return None

    def _run(self) -> None:
        answering = True
        while not self._stop.is_set():
            batch = self._fetch()
            if (batch is not None) != answering:
                answering = batch is not None
                if answering:
                    log.info("the replay answers again: training goes on")
                else:
                    log.warning("no replay answers on replay/sample: training pauses until one does")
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
                        self.batches.put(part, timeout=0.2)
                        break
                    except queue.Full:
                        pass

"""Rejected payloads, counted per reason, and the handlers that reject instead of raising."""
from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Callable

import zenoh

from .heap import release_free_memory
from .messages import WireError, decode

log = logging.getLogger("dino.transport")

_LARGE = 1 << 20  # a rejected payload this large has its heap handed back at once


class Rejections:
    """Counts rejected payloads per reason and logs them at a bounded rate."""

    def __init__(self, service: str, log_every_s: float = 5.0) -> None:
        self.counts: Counter[str] = Counter()
        self._service = service
        self._log_every_s = log_every_s
        self._last_log = 0.0
        self._lock = threading.Lock()

    def add(self, reason: str, where: str) -> None:
        with self._lock:
            self.counts[reason] += 1
            now = time.monotonic()
            if now - self._last_log >= self._log_every_s:
                self._last_log = now
                log.warning("%s rejected a payload on %s (%s); rejected so far: %s",
                            self._service, where, reason, dict(self.counts))

    def snapshot(self) -> dict:
        with self._lock:
            return dict(self.counts)


def defended(kind, handle: Callable, rejections: Rejections, with_payload: bool = False) -> Callable:
    """A Zenoh sample callback that decodes ``kind`` and never lets an exception out;
    ``with_payload``: the handler gets the payload's bytes too, ``handle(msg, where, payload)``.

    A message with an ``actor`` field must arrive on that actor's own key (its last part).
    """

    def callback(sample: zenoh.Sample) -> None:
        where = str(sample.key_expr)
        payload = sample.payload
        try:
            if with_payload and len(payload) <= kind.MAX_BYTES:  # decode copies no larger one
                payload = payload.to_bytes()
            msg = decode(payload, kind)
            if getattr(msg, "actor", None) not in (None, where.rsplit("/", 1)[-1]):
                raise WireError("wrong_actor", f"{msg.actor!r} on {where}")
        except WireError as exc:
            rejections.add(exc.reason, where)
            msg = None
        if msg is None:
            # Out of the except block, the copy that decode made (its traceback held it) is
            # freed: what a large one cost goes back now, not at the next trim.
            if len(sample.payload) > _LARGE:
                release_free_memory(now=True)
            return
        try:
            if with_payload:
                handle(msg, where, payload)
            else:
                handle(msg, where)
        except Exception:  # a bug in a handler must not kill the subscriber thread
            rejections.add("handler_error", where)
            log.exception("handler for %s failed", where)

    return callback

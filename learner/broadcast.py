"""The learner's weights on the wire: each new version broadcast, the latest answered."""
from __future__ import annotations

import logging
import time
from collections import deque
from pathlib import Path

import zenoh

from proto.keys import Keys
from proto.messages import encode, not_finite
from proto.network import QNetwork, to_weights
from proto.transport import MSGPACK, newest_publisher

from . import checkpoint

log = logging.getLogger("learner")

NOT_FINITE_LOG_EVERY_S = 10.0
RECENT = 4  # versions kept encoded, for an evaluation round to hold the ones it may play


class WeightsBroadcaster:
    """Publishes each new version and answers requests for the latest one.

    Weights with a NaN or an infinity (a diverged network) are never published, since
    every actor would refuse them: they are counted in ``not_finite`` and logged (at most
    once per ``NOT_FINITE_LOG_EVERY_S``), and the version stays the last one published.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, version: int, ckpt_dir: Path) -> None:
        self.version = version
        self.not_finite = 0
        self._ckpt_dir = ckpt_dir
        self._latest: bytes | None = None
        self._recent: deque[tuple[int, bytes]] = deque(maxlen=RECENT)
        self._last_warning = -NOT_FINITE_LOG_EVERY_S
        self._pub = newest_publisher(session, keys.weights)
        self._queryable = session.declare_queryable(keys.weights_latest, self._answer)

    def publish(self, net: QNetwork) -> None:
        """Broadcast ``net`` as the next version, if its weights are finite."""
        msg = to_weights(net, self.version + 1)
        bad = not_finite(msg.tensors)
        if bad:
            self.not_finite += 1
            now = time.monotonic()
            if now - self._last_warning >= NOT_FINITE_LOG_EVERY_S:
                self._last_warning = now
                log.warning("learner: weights v%d are not finite (NaN or infinity in %s: the "
                            "network diverged); not broadcast, actors keep v%d (%d such so far)",
                            msg.version, ", ".join(bad), self.version, self.not_finite)
            return
        self.version = msg.version
        checkpoint.record_version(self._ckpt_dir, self.version)
        payload = encode(msg)
        self._latest = payload
        self._recent.append((self.version, payload))
        self._pub.put(payload)

    def payload_of(self, version: int) -> bytes | None:
        """The encoded weights of ``version``, if it is one of the newest published."""
        return next((p for v, p in self._recent if v == version), None)

    def _answer(self, query: zenoh.Query) -> None:
        latest = self._latest
        if latest is not None:
            query.reply(query.key_expr, latest, encoding=MSGPACK)

"""The learner's weights on the wire: each new version broadcast, the latest answered."""
from __future__ import annotations

from pathlib import Path

import zenoh

from proto.keys import Keys
from proto.messages import encode
from proto.network import QNetwork, to_weights
from proto.transport import MSGPACK, newest_publisher

from . import checkpoint


class WeightsBroadcaster:
    """Publishes each new version and answers requests for the latest one."""

    def __init__(self, session: zenoh.Session, keys: Keys, version: int, ckpt_dir: Path) -> None:
        self.version = version
        self._ckpt_dir = ckpt_dir
        self._latest: bytes | None = None
        self._pub = newest_publisher(session, keys.weights)
        self._queryable = session.declare_queryable(keys.weights_latest, self._answer)

    def publish(self, net: QNetwork) -> None:
        self.version += 1
        checkpoint.record_version(self._ckpt_dir, self.version)
        payload = encode(to_weights(net, self.version))
        self._latest = payload
        self._pub.put(payload)

    def _answer(self, query: zenoh.Query) -> None:
        latest = self._latest
        if latest is not None:
            query.reply(query.key_expr, latest, encoding=MSGPACK)

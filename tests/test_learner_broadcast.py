"""The learner never broadcasts weights that are not finite (a diverged network): it logs
the version, counts it and keeps the last version published."""
import logging

import torch

from learner.broadcast import WeightsBroadcaster
from proto.keys import Keys
from proto.messages import Weights, decode
from proto.network import QNetwork


class _Publisher:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)


class _Session:
    def __init__(self) -> None:
        self.publisher = _Publisher()

    def declare_publisher(self, key, **_qos):
        return self.publisher

    def declare_queryable(self, key, handler):
        return handler


def test_weights_that_are_not_finite_are_logged_counted_and_not_broadcast(tmp_path, caplog):
    session = _Session()
    weights = WeightsBroadcaster(session, Keys("t"), 6, tmp_path)
    net = QNetwork(3, dueling=True)
    weights.publish(net)
    assert weights.version == 7 and weights.not_finite == 0
    with torch.no_grad():
        net.value.bias.fill_(float("nan"))
    with caplog.at_level(logging.WARNING, logger="learner"):
        weights.publish(net)
        weights.publish(net)
    assert weights.version == 7 and weights.not_finite == 2
    assert len(session.publisher.payloads) == 1
    assert decode(session.publisher.payloads[0], Weights).version == 7
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1  # one line per NOT_FINITE_LOG_EVERY_S
    assert "weights v8 are not finite" in warnings[0] and "value.bias" in warnings[0]
    with torch.no_grad():
        net.value.bias.zero_()
    weights.publish(net)
    assert weights.version == 8 and len(session.publisher.payloads) == 2

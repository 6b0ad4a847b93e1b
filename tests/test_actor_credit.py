"""The actor's insert credit over real Zenoh: asked ahead, held while the replay refuses."""
import threading
import time

import numpy as np
import pytest

from actor.chunks import ChunkStream, InsertCredit
from bench.common import random_chunks
from conftest import dino, wait_for
from proto.keys import Keys
from proto.messages import (FRAME_H, FRAME_W, Credit, CreditRequest, SampleRequest,
                            TransitionChunk, decode, encode)
from proto.transport import open_client
from replay.server import Replay
from replay.service import _queryable
from replay.settings import ReplaySettings


def _replay_answering(session, keys: Keys):
    """The replay's rate limiter behind the replay's own credit queryable, counting questions."""
    replay = Replay(ReplaySettings(capacity=1000, min_size=50, samples_per_insert=2,
                                   rate_tolerance=20, snapshot_interval_s=0))
    asked: list[CreditRequest] = []

    def credit(request: CreditRequest):
        asked.append(request)
        return replay.credit(request)

    session.declare_queryable(keys.credit, _queryable(replay, CreditRequest, credit))
    return replay, asked


@pytest.fixture
def sessions(router_endpoint):
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    try:
        with open_client(router_endpoint) as replay_side, open_client(router_endpoint) as actor_side:
            yield replay_side, actor_side
    finally:
        router.kill()
        router.communicate()


def test_the_answer_asked_ahead_is_used_and_a_refusal_holds_the_chunk(sessions):
    replay_side, actor_side = sessions
    keys = Keys("credit")
    replay, asked = _replay_answering(replay_side, keys)
    credit = InsertCredit(actor_side, keys, "a-0")
    stop = threading.Event()
    heard: list[Credit] = []  # every answer

    # One plain round trip to the replay, the yardstick of the waits below.
    started = time.monotonic()
    list(actor_side.get(keys.credit, payload=encode(CreditRequest("a-0", 1)), timeout=5))
    round_trip = time.monotonic() - started
    asked.clear()

    credit.ask(32)
    assert wait_for(lambda: asked, 5, 0.01), "the question goes out at once"
    time.sleep(max(0.2, 5 * round_trip))  # the actor plays its chunk meanwhile
    credit.wait(20, lambda: 0, stop, heard.append)
    assert asked == [CreditRequest("a-0", 32)], "the early answer serves: no second round trip"
    assert credit.waited_s < round_trip, "the answer was already there: no wait for it"

    chunks = random_chunks("a-0", 100, steps=10)
    while replay.credit(CreditRequest("a-0", 32)).granted:
        replay.insert(next(chunks))  # the actors run ahead of the learner
    credit.ask(32)

    def learner_catches_up():
        while replay.sample(SampleRequest(16)).status == "ok":
            pass

    threading.Timer(0.5, learner_catches_up).start()
    started = time.monotonic()
    credit.wait(32, lambda: 0, stop, heard.append)
    held = time.monotonic() - started
    assert held >= 0.45, "a refused chunk waits for the replay's grant"
    assert len(asked) > 4, "and asks again until granted"
    assert [a.granted for a in heard[-2:]] == [False, True], "each answer is heard"
    assert replay.stats().rate_limited["insert"] >= 2
    assert credit.waited_s >= 0.45


def test_without_a_replay_the_wait_ends_with_stop(sessions):
    _, actor_side = sessions
    credit = InsertCredit(actor_side, Keys("nobody"), "a-0")
    stop = threading.Event()
    heard: list[Credit] = []
    threading.Timer(0.5, stop.set).start()
    started = time.monotonic()
    credit.wait(32, lambda: 0, stop, heard.append)
    assert 0.45 <= time.monotonic() - started < 5
    assert heard == [], "no answer to hear"


def test_a_chunk_stream_sees_its_subscriber_and_publishes_in_order(sessions):
    replay_side, actor_side = sessions
    keys = Keys("stream")
    stream = ChunkStream(actor_side, keys, "a-0", 4, lambda: 7, None, threading.Event())
    assert not stream.matching(), "no replay yet"
    got: list[TransitionChunk] = []
    replay_side.declare_subscriber(keys.all_transitions,
                                   lambda sample: got.append(decode(sample.payload, TransitionChunk)))
    assert wait_for(stream.matching, 5, 0.01), "the replay's subscriber is seen"
    frame = np.zeros((FRAME_H, FRAME_W), np.uint8)
    for step in range(10):
        stream.add(frame + step, int(step == 0), 1, 0.5, 0, 0.1)
    stream.close()
    assert wait_for(lambda: len(got) == 3, 5, 0.01)
    assert [(c.actor, c.seq, len(c.first), c.policy_version) for c in got] == [
        ("a-0", 0, 4, 7), ("a-0", 1, 4, 7), ("a-0", 2, 2, 7)]
    assert [int(c.frames[0, 0, 0]) for c in got] == [0, 4, 8]
    assert stream.sent == 10

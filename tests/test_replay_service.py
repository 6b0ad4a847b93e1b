"""Replay bookkeeping, rate limiting, and snapshots through the real service."""
import signal
import time

import numpy as np
import pytest

from conftest import dino, wait_for
from proto.keys import Keys
from proto.messages import Credit, CreditRequest, ReplayStats, SampleRequest, Batch, decode, encode
from proto.transport import open_client
from replay.rate_limiter import SampleToInsertRatio
from replay.server import Replay
from replay.settings import ReplaySettings
from replay.streams import ActorStream, Take
from synthetic import SyntheticActor

STATS_KEY = Keys("r").replay_stats  # shard 0's


def test_sequence_accounting():
    s = ActorStream()
    assert s.accept(7, 0) is Take.STARTS  # the first chunk starts a stream: nothing to continue
    assert s.accept(7, 1) is Take.CONTINUES
    assert s.accept(7, 4) is Take.STARTS  # 2 and 3 lost
    assert s.lost == 2
    assert s.accept(7, 3) is Take.FILLS  # came late: no longer lost, counted out of order
    assert (s.lost, s.out_of_order, s.duplicated) == (1, 1, 0)
    assert s.accept(7, 4) is Take.DROP and s.accept(7, 1) is Take.DROP
    assert s.duplicated == 2
    assert s.accept(7, 5) is Take.CONTINUES


def test_a_restarted_actor_is_a_new_stream_not_a_duplicate():
    s = ActorStream()
    for seq in range(10):
        s.accept(100, seq)
    # The same id, restarted: its seq starts again at 0, and every chunk is stored.
    assert s.accept(200, 0) is Take.STARTS  # stored, but not a continuation of the old stream
    assert all(s.accept(200, seq) is Take.CONTINUES for seq in range(1, 10))
    assert (s.chunks, s.duplicated, s.lost, s.restarts) == (20, 0, 0, 1)
    assert s.accept(100, 10) is Take.DROP  # the old process's chunk, arriving late
    assert s.out_of_order == 1
    assert s.accept(300, 2) is Take.STARTS  # a new life whose first two chunks never arrived
    assert (s.lost, s.restarts) == (2, 2)


def test_rate_limiter_keeps_the_ratio_within_tolerance():
    r = SampleToInsertRatio(samples_per_insert=4, min_size=100, tolerance=10)
    assert not r.can_sample(size=99, inserted=99, sampled=0, n=1)
    assert r.can_insert(size=99, inserted=99, sampled=0, n=32)
    # At min size, diff = 400: samples may run 40 ahead, inserts 10 ahead.
    assert r.can_sample(100, 100, 0, 40) and not r.can_sample(100, 100, 0, 41)
    assert r.can_insert(100, 100, 0, 10) and not r.can_insert(100, 100, 0, 11)
    assert r.can_insert(100, 100, 400, 110)  # the learner caught up: room for more inserts
    off = SampleToInsertRatio(0, 100, 10)
    assert off.can_sample(100, 100, 10**9, 16) and off.can_insert(100, 10**9, 0, 32)


def test_rate_limiter_refuses_a_window_that_could_deadlock():
    from replay.rate_limiter import DeadlockRisk
    with pytest.raises(DeadlockRisk, match="--rate-tolerance 0.1 is too small"):
        SampleToInsertRatio(samples_per_insert=4, min_size=100, tolerance=0.1)
    SampleToInsertRatio(samples_per_insert=4, min_size=100, tolerance=1)  # the narrowest safe
    # A batch wider than the window still goes once the actors are held back.
    r = SampleToInsertRatio(samples_per_insert=1, min_size=10, tolerance=5)
    assert not r.can_insert(10, 15, 0, 1)
    assert r.can_sample(10, 15, 0, 64)


def test_replay_holds_actors_and_learner_to_the_ratio():
    replay = Replay(ReplaySettings(capacity=1000, min_size=50, samples_per_insert=2,
                                   rate_tolerance=20, snapshot_interval_s=0))
    from bench.common import random_chunks
    inserted = 0
    for chunk in random_chunks("a", 40, steps=10):
        if not replay.credit(CreditRequest("a", 10)).granted:
            break
        replay.insert(chunk)
        inserted = replay.inserted
    assert 50 <= inserted <= 50 + 20 + 10, "actors stop within the tolerance past min size"
    sampled = 0
    while (b := replay.sample(SampleRequest(16))).status == "ok":
        sampled += len(b)
    assert b.status == "rate_limited"
    # The ratio counts inserts past min size (as Reverb's SampleToInsertRatio does).
    assert abs(sampled - 2 * (inserted - 50)) <= 2 * 20 + 16
    assert replay.credit(CreditRequest("a", 10)).granted, "the learner caught up"
    assert replay.stats().rate_limited["insert"] >= 1 and replay.stats().rate_limited["sample"] == 1


def test_departed_actors_leave_the_stats_but_not_the_totals():
    replay = Replay(ReplaySettings(capacity=1000, min_size=50, samples_per_insert=0,
                                   snapshot_interval_s=0))
    from bench.common import random_chunks
    for actor in ("gone", "here"):
        for chunk in random_chunks(actor, 3, steps=10):
            replay.insert(chunk)
    replay.insert(next(random_chunks("gone", 1, steps=10)))  # seq 0 again: a duplicate
    replay.streams.by_actor["gone"].seen -= 61  # last heard from over a minute ago
    stats = replay.stats()
    assert set(stats.actors) == {"here"}
    assert stats.streams["chunks"] == 6 and stats.streams["duplicated"] == 1


def test_policy_lag_counts_live_actors_only():
    from learner.fleet import FleetCounters
    fleet = FleetCounters()
    fleet.alive = {"live"}
    fleet._on_replay(ReplayStats(0, 0, 0, 0, actors={"live": {"policy_version": 40},
                                                       "departed": {"policy_version": 2}}),
                     STATS_KEY)
    assert fleet.snapshot(weights_version=41)["policy_lag"] == 1


def test_a_restarted_replay_is_told_by_its_incarnation_and_its_loss_counted(tmp_path):
    from bench.common import random_chunks
    from learner.fleet import FleetCounters
    settings = ReplaySettings(capacity=1000, min_size=10, samples_per_insert=0, snapshot_interval_s=0)
    old = Replay(settings)
    chunks = random_chunks("a", 6, steps=10)
    for chunk in [next(chunks) for _ in range(3)]:
        old.insert(chunk)
    old.save(tmp_path / "replay.npz")
    kept = old.inserted
    for chunk in chunks:
        old.insert(chunk)  # 30 more, after the snapshot: lost with the restart
    fleet = FleetCounters()
    fleet._on_replay(old.stats(), STATS_KEY)
    new = Replay(settings)
    new.load(tmp_path / "replay.npz")
    restarted = new.stats()
    assert restarted.incarnation > old.stats().incarnation
    assert restarted.inserted_at_start == restarted.inserted == kept
    # Actors refill it before the learner hears it (a loaded machine): its counter is
    # past the old one, and the restart is still told and its loss counted.
    for chunk in random_chunks("b", 5, steps=10):
        new.insert(chunk)
    assert new.stats().inserted > old.stats().inserted
    fleet._on_replay(new.stats(), STATS_KEY)
    fleet._on_replay(old.stats(), STATS_KEY)  # the departed one's last stats, late: ignored
    row = fleet.snapshot(weights_version=1)
    lost = old.inserted - kept
    assert (row["replay_restarts"], row["replay_lost_transitions"]) == (1, lost) and lost > 0
    assert row["transitions"] == new.inserted + lost, "every transition accepted, stored or lost"
    # A restarted learner carries the counters on, the replay's incarnation with them.
    again = FleetCounters(fleet.carried())
    again._on_replay(new.stats(), STATS_KEY)
    assert again.snapshot(weights_version=1)["transitions"] == new.inserted + lost
    assert again.replay_counters.restarts == 1


def test_a_restarted_learner_waits_for_the_live_actors_own_versions():
    import threading

    from learner.fleet import FleetCounters
    from proto.messages import ActorStatus
    fleet = FleetCounters()
    fleet.alive = {"live"}
    # The replay's stats name the version of the actor's last chunk: one behind.
    fleet._on_replay(ReplayStats(0, 0, 0, 0, actors={"live": {"policy_version": 40}}), STATS_KEY)
    status = ActorStatus("live", 1, 100, 2, 41, 0.1, {}, 0.0)
    threading.Timer(0.3, fleet._on_status, (status, "")).start()
    started = time.monotonic()
    assert fleet.newest_policy_version(wait_s=5) == 41
    assert 0.25 < time.monotonic() - started < 4


def _stats(session, keys) -> ReplayStats | None:
    got = []
    sub = session.declare_subscriber(keys.replay_stats, lambda s: got.append(s.payload.to_bytes()))
    wait_for(lambda: got, 5, 0.1)
    sub.undeclare()
    return decode(got[-1], ReplayStats) if got else None


@pytest.mark.slow
def test_snapshot_on_sigterm_and_resume(tmp_path, router_endpoint):
    run, keys = "snap", Keys("snap")
    args = ["replay", "--router", router_endpoint, "--run", run, "--runs-dir", str(tmp_path),
            "--min-size", "10", "--samples-per-insert", "0"]
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino(*args, "--resume", "auto")  # nothing to resume yet: an empty replay
    try:
        with open_client(router_endpoint) as session:
            with SyntheticActor(router_endpoint, run, steps_per_s=2000) as actor:
                assert wait_for(lambda: (_stats(session, keys) or ReplayStats(0, 0, 0, 0)).size >= 500, 30)
            stats = wait_for(lambda: _stats(session, keys), 10)
            replay.send_signal(signal.SIGTERM)
            assert replay.wait(timeout=20) == 0
            assert (tmp_path / run / "replay" / "0" / "replay.npz").is_file()
            replay = dino(*args, "--resume")
            resumed = wait_for(lambda: _stats(session, keys), 30)
            assert resumed.size == stats.size and resumed.inserted == stats.inserted
            assert resumed.actors["syn-0"]["last_seq"] == actor.seq - 1
            replies = [r.ok for r in session.get(keys.sample, payload=encode(SampleRequest(8)), timeout=5) if r.ok]
            assert len(decode(replies[0].payload.to_bytes(), Batch)) == 8
    finally:
        for proc in (replay, router):
            if proc.poll() is None:
                proc.kill()
            proc.communicate()


def test_batches_cross_to_a_local_learner_through_shared_memory(tmp_path, router_endpoint):
    """A batch (1.4 MB) reaches a client on the same host as a reference to the replay's
    shared-memory pool, forwarded by the router; a small reply (credit) stays on TCP. The
    replay's first large messages go over TCP while Zenoh makes the pool (one, or a few on
    a loaded machine): once batches come through it, they keep coming through it."""
    run, keys = "shm", Keys("shm")
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino("replay", "--router", router_endpoint, "--run", run, "--runs-dir", str(tmp_path),
                  "--min-size", "100", "--samples-per-insert", "0", "--snapshot-interval-s", "0")
    try:
        with open_client(router_endpoint) as session, \
                SyntheticActor(router_endpoint, run, steps_per_s=2000):
            assert wait_for(lambda: (_stats(session, keys) or ReplayStats(0, 0, 0, 0)).size >= 200, 30)
            def batch():
                return next(r.ok for r in session.get(
                    keys.sample, payload=encode(SampleRequest(32, 3)), timeout=5) if r.ok)

            # Each reply is let go before the next: a reply held keeps its 1.4 MB of the pool.
            assert wait_for(lambda: batch().payload.as_shm() is not None, 10, every_s=0.1), \
                "no batch came through shared memory"
            assert all(batch().payload.as_shm() is not None for _ in range(3)), \
                "batches went back to TCP"
            last = decode(batch().payload, Batch)
            assert len(last) == 32 and last.frames.nbytes > 1 << 20
            credit = [r.ok for r in session.get(keys.credit, payload=encode(CreditRequest("syn-9", 32)),
                                                timeout=5) if r.ok]
            assert credit[0].payload.as_shm() is None and decode(credit[0].payload, Credit).granted
    finally:
        for proc in (replay, router):
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=20)


def test_resume_without_snapshot_is_one_clear_line(tmp_path, router_endpoint):
    proc = dino("replay", "--router", router_endpoint, "--run", "none", "--runs-dir",
                str(tmp_path), "--resume", env={"DINO_ROUTER_TIMEOUT_S": "2"})
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 1
    lines = out.strip().splitlines()
    assert len(lines) == 1 and "no replay snapshot" in lines[0] and "--resume" in lines[0]


def _first_in_line(replay: Replay, actor: str, steps: int) -> None:
    """Actor ``small``'s chunks of 10 fill the replay until the rate limiter refuses one; the
    learner makes room for one more of them; then ``actor``'s request of ``steps`` is
    refused: it is first in line."""
    from bench.common import random_chunks
    for chunk in random_chunks("small", 100, steps=10):
        if not replay.credit(CreditRequest("small", 10)).granted:
            break
        replay.insert(chunk)
    while not replay.credit(CreditRequest("small", 10)).granted:
        assert replay.sample(SampleRequest(16)).status == "ok"
    assert not replay.credit(CreditRequest(actor, steps)).granted
    assert replay.credit_line.first == actor


def test_credit_is_first_come_first_served_across_actors():
    """A large request refused first is granted before any later one of another actor, even
    small ones that would fit; its actor gone, it holds no one."""
    replay = Replay(ReplaySettings(capacity=5000, min_size=50, samples_per_insert=1,
                                   rate_tolerance=200, snapshot_interval_s=0))
    _first_in_line(replay, "big", 300)
    order = []
    while len(order) < 2:
        for actor, steps in (("small", 10), ("big", 300), ("small", 10)):
            if replay.credit(CreditRequest(actor, steps)).granted:
                order.append(actor)
                if actor == "big":
                    break  # the others may go from the next round on
        assert replay.sample(SampleRequest(16)).status == "ok"
    assert order[:2] == ["big", "small"], "no later request went before the first in line"

    # The first in line's actor stops asking: after stale_s the others go on without it.
    replay.credit_line.stale_s = 0.05
    _first_in_line(replay, "gone", 300)
    assert not replay.credit(CreditRequest("small", 10)).granted, "it fits, but waits"
    time.sleep(0.1)
    assert replay.credit(CreditRequest("small", 10)).granted, "a departed actor holds no one"
    assert replay.credit_line.first is None


def test_an_actor_that_asks_again_at_once_goes_after_those_waiting():
    """Granted, an actor asks ahead for its next chunk at once: refused, it waits behind the
    actors already waiting, even once its request fits first."""
    replay = Replay(ReplaySettings(capacity=5000, min_size=50, samples_per_insert=1,
                                   rate_tolerance=200, snapshot_interval_s=0))
    _first_in_line(replay, "a", 300)
    assert not replay.credit(CreditRequest("b", 300)).granted  # second in line
    while not replay.credit(CreditRequest("a", 300)).granted:
        assert not replay.credit(CreditRequest("b", 300)).granted
        assert replay.sample(SampleRequest(16)).status == "ok"
    assert replay.credit_line.first == "b"
    order = []
    while len(order) < 2:
        for actor in ("a", "b"):
            if replay.credit(CreditRequest(actor, 300)).granted:
                order.append(actor)
        assert replay.sample(SampleRequest(16)).status == "ok"
    assert order[:2] == ["b", "a"]


def test_a_request_wider_than_the_window_holds_no_one_once_the_learner_waits():
    replay = Replay(ReplaySettings(capacity=5000, min_size=50, samples_per_insert=1,
                                   rate_tolerance=20, snapshot_interval_s=0))
    _first_in_line(replay, "big", 1000)  # it never fits
    while replay.sample(SampleRequest(16)).status == "ok":
        assert not replay.credit(CreditRequest("small", 10)).granted
    assert replay.credit(CreditRequest("small", 10)).granted, "the learner waits: others go"
    assert replay.credit_line.first == "big"

"""At-least-once chunks, exactly-once storage, in-process: the actor's ChunkStream keeps what
the replay has not acknowledged and sends again what it lacks; the replay stores each
(actor, incarnation, seq) once, logs what it stores, and comes back from snapshot + log."""
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from actor.chunks import ChunkStream, InsertCredit, Unacked
from bench.common import random_chunks
from proto.keys import Keys
from proto.messages import Credit, CreditRequest, TransitionChunk, decode, encode
from replay import chunk_log
from replay.chunk_log import ChunkLog
from replay.server import Replay, SnapshotError
from replay.settings import ReplaySettings
from replay.streams import EVERY, ActorStream, Take

SETTINGS = ReplaySettings(capacity=5000, min_size=10, samples_per_insert=0)


def test_a_resend_is_told_from_a_duplicate_and_a_late_chunk_is_stored_once():
    s = ActorStream()
    assert s.accept(7, 0) is Take.STARTS and s.accept(7, 1) is Take.CONTINUES
    assert s.accept(7, 1, resent=True) is Take.DROP and s.accept(7, 1) is Take.DROP
    assert (s.resent, s.duplicated) == (1, 1)
    assert s.accept(7, 4) is Take.STARTS and s.lost == 2  # 2 and 3 skipped
    assert s.accept(7, 2, resent=True) is Take.FILLS  # sent again: stored on its own
    assert s.accept(7, 3) is Take.FILLS  # late, not resent: out of order, stored too
    assert (s.lost, s.recovered, s.out_of_order, s.chunks, s.last_seq) == (0, 1, 1, 5, 4)
    assert s.accept(7, 3, resent=True) is Take.DROP and s.resent == 2
    assert s.accept(7, 5, resent=True) is Take.CONTINUES and s.recovered == 2


def test_received_and_held_count_from_the_oldest_seq_the_actor_keeps():
    s = ActorStream()
    for seq in (0, 1, 2, 5, 6):  # 3 and 4 missing; 5 and 6 in flush 2, not yet on disk
        s.accept(9, seq, flush=1 if seq < 5 else 2)
    assert s.received(9, 0) == 3 and s.held(9, 0, durable=1) == 3
    assert s.received(9, 5) == 7, "below the actor's oldest, a gap is no longer its to fill"
    assert s.held(9, 5, durable=1) == 5 and s.held(9, 5, durable=2) == 7
    assert s.received(10, 4) == 4 == s.held(10, 4, 2), "a newer incarnation: nothing yet"
    assert s.received(8, 0) == EVERY == s.held(8, 0, 2), "a departed one: never taken"


def test_unacked_chunks_are_kept_within_their_limit_and_forgotten_once_held():
    kept = Unacked(limit=250)
    for seq in range(3):
        kept.keep(seq, {"seq": seq}, 100)
    assert (len(kept), kept.dropped, kept.oldest(3)) == (2, 1, 1), "the oldest given up"
    assert kept.due(2, after_s=60) == [], "just sent: its put may still be on its way"
    assert [c["seq"] for c in kept.due(2, after_s=0)] == [2]
    assert kept.due(1, after_s=60) == [] and [c["seq"] for c in kept.due(1, after_s=0)] == [1, 2]
    kept.forget_below(2)
    assert (len(kept), kept.bytes, kept.oldest(3)) == (1, 100, 2)
    kept.forget_below(3)
    assert kept.oldest(3) == 3 and kept.bytes == 0
    none = Unacked(limit=0)
    none.keep(0, {}, 10)
    assert (len(none), none.dropped) == (0, 0), "0 keeps none and counts none"


def test_the_chunk_log_reads_back_whole_records_and_drops_a_torn_tail(tmp_path):
    log = ChunkLog(tmp_path / "chunks.log")
    log.start("base-1")
    for payload in (b"one", b"two", b"three"):
        log.append(payload)
    log.write(log.take())
    assert chunk_log.read(log.path) == (
        "base-1", [b"one", b"two", b"three"], False, log.size)
    log.close()
    whole = log.path.read_bytes()
    log.path.write_bytes(whole[:-2])  # the process died writing the last record
    found = chunk_log.read(log.path)
    assert found.payloads == [b"one", b"two"] and found.torn
    log.path.write_bytes(whole[:-1] + bytes([whole[-1] ^ 1]))  # or it holds garbage
    assert chunk_log.read(log.path).payloads == [b"one", b"two"]
    log.resume(found.good_bytes)  # appends go on after the good part
    log.append(b"four")
    log.write(log.take())
    assert chunk_log.read(log.path)[1:3] == ([b"one", b"two", b"four"], False)
    assert chunk_log.read(tmp_path / "none.log").base is None


def _logged_replay(folder) -> Replay:
    replay = Replay(SETTINGS)
    replay.start_log(ChunkLog(folder / "chunks.log"))
    return replay


def _ack(replay: Replay, actor: str, incarnation: int, oldest: int = 0) -> Credit:
    return replay.credit(CreditRequest(actor, 32, incarnation, oldest))


def test_a_chunk_is_acknowledged_once_its_log_is_on_disk_and_comes_back_after_a_crash(tmp_path):
    replay = _logged_replay(tmp_path)
    chunks = list(random_chunks("a", 8))
    for c in chunks[:3]:
        replay.insert(c, "", encode(c))
    replay.save(tmp_path / "replay.npz")  # holds 0-2; the log starts again empty
    assert chunk_log.read(tmp_path / "chunks.log").payloads == []
    for c in chunks[3:6]:
        replay.insert(c, "", encode(c))
    assert (_ack(replay, "a", 0).received, _ack(replay, "a", 0).held) == (6, 3)
    replay.flush_log()
    assert _ack(replay, "a", 0).held == 6
    replay.insert(chunks[6])  # stored, in the log's memory only when the replay dies
    before = replay.stats()
    # kill -9: no snapshot, no flush. The new process reads the snapshot, then the log.
    again = Replay(SETTINGS)
    again.load(tmp_path / "replay.npz", ChunkLog(tmp_path / "chunks.log"))
    after = again.stats()
    assert after.log == {"chunks": 3, "torn": 0, "bytes": again.log.size}
    assert after.inserted_at_start == after.inserted == before.inserted - 31
    assert (_ack(again, "a", 0).received, _ack(again, "a", 0).held) == (6, 6)
    assert after.streams == {**before.streams, "chunks": 6}
    # The actor sends 6 again, then 7: both stored, in order; a resent 5 is dropped.
    for c in (chunks[5], chunks[6], chunks[7]):
        c.resent = c.seq < 7
        again.insert(c, "", encode(c))
    s = again.stats().streams
    assert (s["chunks"], s["resent"], s["recovered"], s["lost"], s["duplicated"]) == (8, 1, 1, 0, 0)
    replay.insert(chunks[7])
    assert again.inserted == replay.inserted, "the same transitions as without the crash"


def test_a_log_older_than_its_snapshot_is_not_read_again(tmp_path):
    replay = _logged_replay(tmp_path)
    for c in random_chunks("a", 2):
        replay.insert(c)
    replay.flush_log()
    stale = (tmp_path / "chunks.log").read_bytes()
    replay.save(tmp_path / "replay.npz")
    (tmp_path / "chunks.log").write_bytes(stale)  # killed between the snapshot and emptying the log
    again = Replay(SETTINGS)
    again.load(tmp_path / "replay.npz", ChunkLog(tmp_path / "chunks.log"))
    assert again.stats().log["chunks"] == 0 and again.inserted == replay.inserted
    with pytest.raises(SnapshotError, match="no replay snapshot"):
        Replay(SETTINGS).load(tmp_path / "none.npz", ChunkLog(tmp_path / "none.log"))


def test_a_log_alone_restores_a_replay_killed_before_its_first_snapshot(tmp_path):
    replay = _logged_replay(tmp_path)
    for c in random_chunks("a", 4):
        replay.insert(c)
    replay.flush_log()
    with open(tmp_path / "chunks.log", "ab") as f:
        f.write(b"\x10\x00\x00\x00torn")  # a record header, its payload cut off
    again = Replay(SETTINGS)
    again.load(tmp_path / "replay.npz", ChunkLog(tmp_path / "chunks.log"))
    assert again.inserted == replay.inserted and again.stats().log["torn"] == 1


class _Link:
    """The session between one actor's ChunkStream and InsertCredit and an in-process
    Replay: puts and credit questions are lost while ``down`` (the router or the replay
    away), which lasts until one question has gone unanswered; a question is answered
    after every put before it (Zenoh keeps one link's order)."""

    def __init__(self, replay: Replay) -> None:
        self.replay, self.down = replay, False

    def declare_publisher(self, key, **_):
        return self

    def declare_querier(self, key, **_):
        return self

    def put(self, payload: bytes) -> None:
        if not self.down:
            self.replay.insert(decode(payload, TransitionChunk), "", payload)

    def get(self, payload: bytes):
        if self.down:
            self.down = False
            return []
        answer = self.replay.credit(decode(payload, CreditRequest))
        return [SimpleNamespace(ok=SimpleNamespace(payload=encode(answer)))]


def test_every_chunk_is_stored_once_through_lost_puts_and_replay_crashes(tmp_path):
    rng = np.random.default_rng(3)
    link = _Link(_logged_replay(tmp_path))
    # This link delivers a put before the answer after it: what is lacking is sent again at once.
    stream = ChunkStream(link, Keys("t"), "a", 16, lambda: 1, InsertCredit(link, Keys("t"), "a"),
                         threading.Event(), keep_bytes=64 << 20, resend_after_s=0)
    frames = rng.integers(0, 255, (4000, 80, 80), np.uint8)
    for step in range(4000):
        if step in (1000, 1100, 1116):  # kill -9 of the router: what it held is gone
            link.down = True
        if step % 700 == 699:
            link.replay.flush_log()
        if step == 1500:
            link.replay.save(tmp_path / "replay.npz")
        if step in (2100, 3300):  # kill -9 of the replay, back from snapshot + log
            link.replay = Replay(SETTINGS)
            link.replay.load(tmp_path / "replay.npz", ChunkLog(tmp_path / "chunks.log"))
            link.down = True
        stream.add(frames[step], int(step % 500 == 0), 1, 0.1, 0, 0.1)
    stream.close(wait_s=0)
    s = link.replay.stats().streams
    assert stream.seq == 250 and stream.resent > 0
    assert (s["chunks"], s["lost"], s["duplicated"]) == (250, 0, 0), s
    assert s["recovered"] > 0 and link.replay.stats().actors["a"]["last_seq"] == 249
    # Every step is a transition but each episode's reset frame: nothing lost, none twice.
    assert link.replay.inserted == 4000 - 8


def test_an_actor_of_version_1_gets_a_credit_of_version_1():
    import msgpack
    replay = Replay(SETTINGS)
    request = replay.credit(decode(encode(CreditRequest("a", 32), version=1), CreditRequest))
    assert request == Credit(True, 0, 0)
    assert msgpack.unpackb(encode(request, version=1)) == {"t": "credit", "v": 1, "granted": True}

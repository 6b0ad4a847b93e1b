"""The replay service: the Zenoh wiring around ``server.Replay``."""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh

from proto.keys import Keys
from proto.runs import resumes
from proto.heap import release_free_memory, tune_heap
from proto.messages import (CreditRequest, PriorityUpdate, SampleRequest, TransitionChunk,
                            WireError, decode, encode)
from proto.rejections import defended
from proto.transport import MSGPACK, open_client, status_publisher

from .server import Replay
from .settings import ReplaySettings

log = logging.getLogger("replay")

SNAPSHOT_FILE = "replay.npz"


def _queryable(replay: Replay, kind, answer):
    """A queryable callback that decodes ``kind``, replies ``answer(msg)``, never raises."""

    def callback(query: zenoh.Query) -> None:
        where = str(query.key_expr)
        try:
            if query.payload is None:
                raise WireError("empty")
            reply = answer(decode(query.payload, kind))
            query.reply(query.key_expr, encode(reply), encoding=MSGPACK)
        except WireError as exc:
            replay.rejections.add(exc.reason, where)
            query.reply_err(f"rejected: {exc.reason}")
        except Exception:
            replay.rejections.add("handler_error", where)
            log.exception("query on %s failed", where)

    return callback


def run(settings: ReplaySettings, stop: threading.Event) -> None:
    tune_heap()
    keys = Keys(settings.run)
    replay = Replay(settings)
    snapshot = Path(settings.runs_dir) / settings.run / "replay" / SNAPSHOT_FILE
    if resumes(settings.resume, snapshot.is_file()):
        replay.load(snapshot)
        log.info("replay resumed %d transitions from %s", replay.table.size, snapshot)
    with open_client(settings.router, credentials=settings.credentials,
                     shm_pool=settings.shm_mb << 20) as session:
        session.declare_subscriber(keys.all_transitions,
                                   defended(TransitionChunk, replay.insert, replay.rejections))
        session.declare_subscriber(keys.priorities,
                                   defended(PriorityUpdate, replay.update_priorities, replay.rejections))
        session.declare_queryable(keys.sample, _queryable(replay, SampleRequest, replay.sample))
        session.declare_queryable(keys.credit, _queryable(replay, CreditRequest, replay.credit))
        stats_pub = status_publisher(session, keys.replay_stats)
        token = session.liveliness().declare_token(keys.alive("replay", "0"))
        log.info("replay up: run %s, capacity %d, %s sampling from %d transitions, "
                 "samples per insert %s", settings.run, settings.capacity,
                 "prioritized" if settings.prioritized else "uniform", settings.min_size,
                 settings.samples_per_insert if replay.table.limiter.enabled else "unlimited")
        next_snapshot = time.monotonic() + settings.snapshot_interval_s
        while not stop.wait(settings.stats_interval_s):
            stats_pub.put(encode(replay.stats()))
            release_free_memory()
            if settings.snapshot_interval_s > 0 and time.monotonic() >= next_snapshot:
                replay.save(snapshot)
                next_snapshot = time.monotonic() + settings.snapshot_interval_s
        token.undeclare()
    if settings.snapshot_interval_s > 0:
        replay.save(snapshot)
    s = replay.stats()
    log.info("replay stopped: %d stored, %d inserted, %d sampled; snapshot %s", s.size,
             s.inserted, s.sampled, snapshot if settings.snapshot_interval_s > 0 else "off")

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

from .chunk_log import ChunkLog
from .server import Replay
from .settings import ReplaySettings

log = logging.getLogger("replay")

SNAPSHOT_FILE = "replay.npz"
LOG_FILE = "chunks.log"


def _queryable(replay: Replay, kind, answer, version=lambda request: None):
    """A queryable callback that decodes ``kind``, replies ``answer(msg)`` (in the version
    ``version(msg)`` names, None: the newest), never raises."""

    def callback(query: zenoh.Query) -> None:
        where = str(query.key_expr)
        try:
            if query.payload is None:
                raise WireError("empty")
            request = decode(query.payload, kind)
            query.reply(query.key_expr, encode(answer(request), version(request)),
                        encoding=MSGPACK)
        except WireError as exc:
            replay.rejections.add(exc.reason, where)
            query.reply_err(f"rejected: {exc.reason}")
        except Exception:
            replay.rejections.add("handler_error", where)
            log.exception("query on %s failed", where)

    return callback


def shard_folder(settings: ReplaySettings) -> Path:
    """Where a shard keeps its snapshot and log: runs/<run>/replay/<shard>/."""
    return Path(settings.runs_dir) / settings.run / "replay" / str(settings.shard)


def run(settings: ReplaySettings, stop: threading.Event) -> None:
    tune_heap()
    if settings.shard >= settings.shards:
        raise ValueError(f"--shard {settings.shard} must be below --shards {settings.shards}")
    keys = Keys(settings.run, settings.shard)
    replay = Replay(settings)
    folder = shard_folder(settings)
    snapshot = folder / SNAPSHOT_FILE
    logged = settings.log_flush_s > 0 and settings.snapshot_interval_s > 0
    chunks = ChunkLog(folder / LOG_FILE) if logged else None
    if resumes(settings.resume, snapshot.is_file() or (logged and chunks.path.is_file())):
        replay.load(snapshot, chunks)
        log.info("replay resumed %d transitions from %s and %d chunks of its log "
                 "(%d torn records dropped)", replay.table.size, snapshot,
                 replay.log_counts["chunks"], replay.log_counts["torn"])
    elif logged:
        replay.start_log(chunks)
    with open_client(settings.router, credentials=settings.credentials,
                     shm_pool=settings.shm_mb << 20) as session:
        session.declare_subscriber(keys.all_transitions,
                                   defended(TransitionChunk, replay.insert, replay.rejections,
                                            with_payload=True))
        session.declare_subscriber(keys.priorities,
                                   defended(PriorityUpdate, replay.update_priorities, replay.rejections))
        session.declare_queryable(keys.sample, _queryable(replay, SampleRequest, replay.sample))
        # An actor that wants no acknowledgement (a version-1 one) reads version 1 only.
        session.declare_queryable(keys.credit, _queryable(
            replay, CreditRequest, replay.credit, lambda r: 1 if r.incarnation == 0 else None))
        stats_pub = status_publisher(session, keys.replay_stats)
        token = session.liveliness().declare_token(keys.alive("replay", str(settings.shard)))
        log.info("replay up: run %s, shard %d of %d, capacity %d, %s sampling from %d "
                 "transitions, samples per insert %s", settings.run, settings.shard,
                 settings.shards, settings.capacity,
                 "prioritized" if settings.prioritized else "uniform", settings.min_size,
                 settings.samples_per_insert if replay.table.limiter.enabled else "unlimited")
        _serve(settings, replay, snapshot, stats_pub, stop)
        token.undeclare()
    if settings.snapshot_interval_s > 0:
        replay.save(snapshot)
    s = replay.stats()
    log.info("replay stopped: %d stored, %d inserted, %d sampled; snapshot %s", s.size,
             s.inserted, s.sampled, snapshot if settings.snapshot_interval_s > 0 else "off")


def _serve(settings: ReplaySettings, replay: Replay, snapshot: Path, stats_pub, stop) -> None:
    """Until ``stop``: the log written every log_flush_s, the stats published every
    stats_interval_s, a snapshot every snapshot_interval_s or once the log is full."""
    now = time.monotonic()
    due = {"flush": now + settings.log_flush_s, "stats": now + settings.stats_interval_s,
           "snapshot": now + settings.snapshot_interval_s}
    if replay.log is None:
        del due["flush"]
    if settings.snapshot_interval_s <= 0:
        del due["snapshot"]
    while not stop.wait(max(0.0, min(due.values()) - time.monotonic())):
        now = time.monotonic()
        if "flush" in due and now >= due["flush"]:
            replay.flush_log()
            due["flush"] = now + settings.log_flush_s
        if now >= due["stats"]:
            stats_pub.put(encode(replay.stats()))
            release_free_memory()
            due["stats"] = now + settings.stats_interval_s
        full = replay.log is not None and replay.log.size > settings.log_max_mb << 20
        if "snapshot" in due and (now >= due["snapshot"] or full):
            replay.save(snapshot)
            due["snapshot"] = time.monotonic() + settings.snapshot_interval_s

"""The learner service: pulls batches from the replay, trains, broadcasts weights."""
from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
from pathlib import Path

import zenoh

from proto.keys import Keys
from proto.runs import resumes
from proto.messages import (MAX_BATCH, UNKNOWN_ACTION, Batch, PriorityUpdate, Progress,
                            SampleRequest, WireError, decode, encode)
from proto.network import QNetwork, to_weights
from proto.schema import Array
from proto.transport import (MSGPACK, Rejections, newest_publisher, open_client,
                             release_free_memory, reliable_publisher, status_publisher)

from . import checkpoint
from .metrics import MetricsLog
from .monitor import Monitor
from .settings import LearnerSettings, epsilon_at
from .trainer import Trainer, configure_torch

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


def run(settings: LearnerSettings, stop: threading.Event) -> None:
    configure_torch(settings)
    keys = Keys(settings.run)
    run_dir = Path(settings.runs_dir) / settings.run
    ckpt_dir = checkpoint.checkpoint_dir(settings.runs_dir, settings.run)
    trainer = Trainer(settings)
    resume = resumes(settings.resume, checkpoint.exists(ckpt_dir))
    restored = checkpoint.load(ckpt_dir, trainer) if resume else {}
    monitor = Monitor(restored.get("fleet"))
    with open_client(settings.router, credentials=settings.credentials,
                     shm_pool=settings.shm_mb << 20) as session:
        monitor.attach(session, keys)
        heard = monitor.newest_policy_version(wait_s=3.0)
        published = checkpoint.recorded_version(ckpt_dir)
        newest = max(heard, published, restored.get("weights_version", 0))
        if newest > restored.get("weights_version", 0):
            log.info("weights v%d are newer than the checkpoint's v%d (v%d recorded as "
                     "published, v%d the newest an actor acts with): versions go on from v%d",
                     newest, restored.get("weights_version", 0), published, heard, newest + 1)
        weights = WeightsBroadcaster(session, keys, newest, ckpt_dir)
        weights.publish(trainer.online)
        progress_pub = status_publisher(session, keys.progress)
        priorities_pub = reliable_publisher(session, keys.priorities)
        prefetch = Prefetcher(session, keys, settings, monitor.rejections)
        token = session.liveliness().declare_token(keys.alive("learner", "0"))

        def counters(loss: float | None) -> dict:
            fleet = monitor.snapshot(weights.version)
            return {**fleet, "updates": trainer.updates, "samples": trainer.samples,
                    "epsilon": epsilon_at(settings, fleet["env_steps"]), "loss": loss,
                    "q_values": trainer.last_q_mean if trainer.updates else None,
                    "weights_version": weights.version, "batch_wait_s": round(batch_wait_s, 3),
                    "waiting_for_data": prefetch.waiting_for_data,
                    "learner_rate_limited": prefetch.rate_limited,
                    "rejected": monitor.rejections.snapshot()}

        metrics = MetricsLog(run_dir, time.time())
        if not resume:
            metrics.settings(settings)
        log.info("learner %s: run %s, algo %s on %s, updates %d, weights v%d, log %s every %.0f s",
                 "resumed" if resume else "up", settings.run, settings.algo,
                 trainer.device, trainer.updates, weights.version, metrics.path,
                 settings.log_interval_s)

        def save_checkpoint() -> None:
            nonlocal next_checkpoint
            checkpoint.save(ckpt_dir, trainer, weights.version, monitor.carried())
            next_checkpoint = time.monotonic() + settings.checkpoint_interval_s

        next_checkpoint = time.monotonic() + settings.checkpoint_interval_s

        def log_window() -> None:
            metrics.record(time.time(), counters(loss_sum / loss_n if loss_n else None))
            metrics.episodes(monitor.take_new_episodes())
            release_free_memory()

        next_log = time.monotonic() + settings.log_interval_s
        next_progress = 0.0
        loss_sum, loss_n = 0.0, 0
        batch_wait_s = 0.0  # time the training loop spent waiting for a batch
        try:
            while not stop.is_set():
                waiting_since = time.monotonic()
                try:
                    batch = prefetch.batches.get(timeout=0.1)
                except queue.Empty:
                    batch = None
                batch_wait_s += time.monotonic() - waiting_since
                if batch is not None:
                    loss_sum += trainer.step(batch)
                    loss_n += 1
                    if batch.prioritized:
                        td = trainer.last_td.cpu().numpy()
                        priorities_pub.put(encode(PriorityUpdate(batch.ids,
                                                                 td + settings.priority_eps)))
                    if trainer.updates % settings.weights_every == 0:
                        weights.publish(trainer.online)
                    if trainer.updates % settings.checkpoint_every == 0:
                        save_checkpoint()
                now = time.monotonic()
                if settings.checkpoint_interval_s > 0 and now >= next_checkpoint and trainer.updates:
                    save_checkpoint()
                if now >= next_progress:
                    env_steps = monitor.env_steps()
                    if 0 < settings.total_env_steps <= env_steps:
                        log.info("learner: %d env steps, --total-env-steps %d reached", env_steps,
                                 settings.total_env_steps)
                        break
                    progress_pub.put(encode(Progress(env_steps, epsilon_at(settings, env_steps),
                                                     weights.version)))
                    next_progress = now + 1.0
                if now >= next_log:
                    log_window()
                    loss_sum, loss_n = 0.0, 0
                    next_log = now + settings.log_interval_s
        finally:
            prefetch.close()
        save_checkpoint()
        log_window()  # the last, shorter window
        token.undeclare()
        metrics.close()
        log.info("learner stopping after %d updates, weights v%d; checkpoint in %s",
                 trainer.updates, weights.version, ckpt_dir)

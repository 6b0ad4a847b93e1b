"""The learner service: pulls batches from the replay, trains, broadcasts weights."""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh

from proto.heap import release_free_memory, tune_heap
from proto.keys import Keys
from proto.messages import PriorityUpdate, Progress, encode
from proto.runs import resumes
from proto.transport import open_client, reliable_publisher, status_publisher

from . import checkpoint
from .broadcast import WeightsBroadcaster
from .evaluations import Evaluations, describe
from .fleet import FleetCounters
from .metrics import MetricsLog
from .prefetch import Drawn, Prefetcher
from .settings import LearnerSettings, epsilon_at
from .trainer import Trainer, configure_torch

log = logging.getLogger("learner")

BATCH_WAIT_S = 0.1  # the longest the loop waits for a batch before it looks at its schedule
PROGRESS_EVERY_S = 1.0


class Learner:
    """The learner's state on a session, and its training loop.

    Each pass of the loop trains on one batch (if one came) and then does whatever is due:
    a checkpoint, the progress message to the actors, a log window.
    """

    def __init__(self, settings: LearnerSettings, session: zenoh.Session, trainer: Trainer,
                 restored: dict, resumed: bool) -> None:
        self.settings = settings
        self.trainer = trainer
        self.resumed = resumed
        keys = Keys(settings.run)
        self.ckpt_dir = checkpoint.checkpoint_dir(settings.runs_dir, settings.run)
        self.fleet = FleetCounters(restored.get("fleet"))
        self.fleet.attach(session, keys)
        self.weights = WeightsBroadcaster(session, keys, self._first_version(restored),
                                          self.ckpt_dir)
        self.weights.publish(trainer.online)
        self.progress_pub = status_publisher(session, keys.progress)
        self.priorities_pubs = [reliable_publisher(session, keys.of_shard(i).priorities)
                                for i in range(settings.replay_shards)]
        self.prefetch = Prefetcher(session, keys, settings, self.fleet.rejections,
                                   self.fleet.shard_sizes)
        self.token = session.liveliness().declare_token(keys.alive("learner", "0"))
        run_dir = Path(settings.runs_dir) / settings.run
        self.evaluations = Evaluations(settings, run_dir, restored.get("evaluations"))
        self.evaluations.attach(session, keys, self.fleet.rejections)
        self.metrics = MetricsLog(run_dir, time.time())
        if not resumed:
            self.metrics.settings(settings)
        self.batch_wait_s = 0.0  # over the process's life: the loop's time waiting for batches
        self.loss_sum, self.loss_n = 0.0, 0  # over the current log window
        now = time.monotonic()
        self.next_checkpoint = now + settings.checkpoint_interval_s
        self.next_log = now + settings.log_interval_s
        self.next_progress = 0.0
        log.info("learner %s: run %s, algo %s on %s, updates %d, weights v%d, log %s every %.0f s",
                 "resumed" if resumed else "up", settings.run, settings.algo, trainer.device,
                 trainer.updates, self.weights.version, self.metrics.path,
                 settings.log_interval_s)

    def _first_version(self, restored: dict) -> int:
        """The version to count on from: the newest of the checkpoint's, the newest recorded as
        published and the newest any actor acts with, so that versions never go backwards or
        repeat within a run."""
        heard = self.fleet.newest_policy_version(wait_s=3.0)
        published = checkpoint.recorded_version(self.ckpt_dir)
        saved = restored.get("weights_version", 0)
        newest = max(heard, published, saved)
        if newest > saved:
            log.info("weights v%d are newer than the checkpoint's v%d (v%d recorded as "
                     "published, v%d the newest an actor acts with): versions go on from v%d",
                     newest, saved, published, heard, newest + 1)
        return newest

    def train(self, stop: threading.Event) -> None:
        """Train until ``stop`` is set or the env-step budget is spent; then checkpoint and
        write the last, shorter window."""
        s = self.settings
        try:
            while not stop.is_set():
                waiting_since = time.monotonic()
                drawn = self.prefetch.next(BATCH_WAIT_S)
                self.batch_wait_s += time.monotonic() - waiting_since
                if drawn is not None:
                    self._train_on(drawn)
                now = time.monotonic()
                if s.checkpoint_interval_s > 0 and now >= self.next_checkpoint and self.trainer.updates:
                    self._save_checkpoint()
                if now >= self.next_progress:
                    env_steps = self.fleet.env_steps()
                    if 0 < s.total_env_steps <= env_steps:
                        log.info("learner: %d env steps, --total-env-steps %d reached", env_steps,
                                 s.total_env_steps)
                        break
                    self.progress_pub.put(encode(Progress(env_steps, epsilon_at(s, env_steps),
                                                          self.weights.version)))
                    self.next_progress = now + PROGRESS_EVERY_S
                if self.evaluations.enabled:
                    self._evaluate(now)
                if now >= self.next_log:
                    self._log_window()
                    self.next_log = now + s.log_interval_s
        finally:
            self.prefetch.close()
        self._save_checkpoint()
        self._log_window()
        self.token.undeclare()
        self.metrics.close()
        log.info("learner stopping after %d updates, weights v%d; checkpoint in %s",
                 self.trainer.updates, self.weights.version, self.ckpt_dir)

    def _train_on(self, drawn: Drawn) -> None:
        """One gradient step; then the new priorities (to the shard the batch came from),
        weights and checkpoint it calls for."""
        s, trainer, batch = self.settings, self.trainer, drawn.batch
        self.loss_sum += trainer.step(batch)
        self.loss_n += 1
        if batch.prioritized:
            td = trainer.last_td.cpu().numpy()
            self.priorities_pubs[drawn.shard].put(encode(PriorityUpdate(batch.ids,
                                                                        td + s.priority_eps)))
        if trainer.updates % s.weights_every == 0:
            self.weights.publish(trainer.online)
        if trainer.updates % s.checkpoint_every == 0:
            self._save_checkpoint()

    def _evaluate(self, now: float) -> None:
        """Whatever the evaluation schedule calls for; a round answered is logged."""
        figures = self.evaluations.tick(now, self.fleet.alive_actors(), self.weights.version,
                                        self.weights.payload_of)
        if figures is not None:
            log.info(describe(figures, self.evaluations.best_dir))
            self.metrics.evaluation(figures, self.fleet.env_steps())

    def _save_checkpoint(self) -> None:
        checkpoint.save(self.ckpt_dir, self.trainer, self.weights.version, self.fleet.carried(),
                        self.evaluations.carried())
        self.next_checkpoint = time.monotonic() + self.settings.checkpoint_interval_s

    def _log_window(self) -> None:
        """The window's row, line and scalars, and the episodes that ended in it."""
        self.metrics.record(time.time(), self.counters())
        self.metrics.episodes(self.fleet.take_new_episodes())
        self.loss_sum, self.loss_n = 0.0, 0
        release_free_memory()

    def counters(self) -> dict:
        """The cumulative counters of the run as of now, and the window's mean loss."""
        fleet = self.fleet.snapshot(self.weights.version)
        trainer = self.trainer
        return {**fleet, "updates": trainer.updates, "samples": trainer.samples,
                "epsilon": epsilon_at(self.settings, fleet["env_steps"]),
                "loss": self.loss_sum / self.loss_n if self.loss_n else None,
                "q_values": trainer.last_q_mean if trainer.updates else None,
                "weights_version": self.weights.version,
                "weights_not_finite": self.weights.not_finite,
                "batch_wait_s": round(self.batch_wait_s, 3),
                "waiting_for_data": self.prefetch.waiting_for_data,
                "learner_rate_limited": self.prefetch.rate_limited,
                "rejected": self.fleet.rejections.snapshot(),
                **self.evaluations.counters()}


def run(settings: LearnerSettings, stop: threading.Event) -> None:
    tune_heap()
    configure_torch(settings)
    ckpt_dir = checkpoint.checkpoint_dir(settings.runs_dir, settings.run)
    trainer = Trainer(settings)
    resumed = resumes(settings.resume, checkpoint.exists(ckpt_dir))
    restored = checkpoint.load(ckpt_dir, trainer) if resumed else {}
    with open_client(settings.router, credentials=settings.credentials,
                     shm_pool=settings.shm_mb << 20) as session:
        Learner(settings, session, trainer, restored, resumed).train(stop)

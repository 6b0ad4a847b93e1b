"""The actor service: plays the game epsilon-greedily and publishes its experience."""
from __future__ import annotations

import logging
import os
import socket
import threading
import zlib

import numpy as np
import zenoh

from proto.architecture import WeightsMismatch, architecture_id, arrays, initial_parameters
from proto.keys import Keys, shard_of
from proto.messages import (ActorStatus, Episode, EvalRequest, Progress, WireError, Weights, decode,
                            encode)
from proto.heap import release_free_memory, tune_heap
from proto.rejections import Rejections, defended
from proto.transport import open_client, reliable_publisher, status_publisher

from .chunks import ChunkStream, InsertCredit
from .eval_rounds import EvalRounds
from .inference import GreedyQ
from .settings import ActorSettings

log = logging.getLogger("actor")


class EpsilonGreedy:
    """Epsilon-greedy over the newest weights received; weights arrive on Zenoh threads.

    It takes only weights of its own architecture (its action count, plain or dueling):
    any other is refused as ``wrong_arch`` and it keeps acting with what it had.
    """

    def __init__(self, n_actions: int, epsilon: float, rng: np.random.Generator,
                 dueling: bool = False) -> None:
        self.n_actions = n_actions
        # Random weights of this architecture until the first weights come.
        self.arch = architecture_id(n_actions, dueling)
        self.params = initial_parameters(n_actions, dueling, rng)
        self.greedy = GreedyQ(self.params)
        self.version = 0
        self.epsilon = epsilon
        self.rng = rng
        self.rejections = Rejections("actor")
        self._pending: Weights | None = None
        self._lock = threading.Lock()

    def offer(self, msg: Weights, where: str = "") -> None:
        if msg.arch != self.arch:
            self.rejections.add("wrong_arch", f"{where}: weights of {msg.arch}, this actor runs "
                                f"{self.arch} (--n-actions and --dueling must be the learner's)")
            return
        with self._lock:
            if msg.version > max(self.version, self._pending.version if self._pending else 0):
                self._pending = msg

    def on_progress(self, msg: Progress, _where: str = "") -> None:
        self.epsilon = msg.epsilon

    def refresh(self) -> None:
        """Switch to the newest weights offered, if any (on the acting thread)."""
        with self._lock:
            msg, self._pending = self._pending, None
        if msg is not None:
            try:
                params = arrays(msg)
            except WeightsMismatch as exc:
                self.rejections.add("wrong_arch", str(exc))
                return
            self.params, self.version = params, msg.version
            self.greedy = GreedyQ(params)

    def act(self, obs: np.ndarray) -> int:
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return self.greedy(obs)


def _fetch_latest(session: zenoh.Session, keys: Keys, policy: EpsilonGreedy) -> None:
    for reply in session.get(keys.weights_latest, timeout=3.0):
        if reply.ok is not None:
            try:
                policy.offer(decode(reply.ok.payload, Weights), keys.weights_latest)
            except WireError as exc:
                policy.rejections.add(exc.reason, keys.weights_latest)


def follow_learner(session: zenoh.Session, keys: Keys, policy: EpsilonGreedy) -> None:
    """Offer ``policy`` every weights broadcast, and follow the learner's epsilon."""
    session.declare_subscriber(keys.weights, defended(Weights, policy.offer, policy.rejections))
    session.declare_subscriber(keys.progress, defended(Progress, policy.on_progress, policy.rejections))


def run(settings: ActorSettings, stop: threading.Event) -> None:
    """The actor service: the browser's game, played epsilon-greedily."""
    from .env import ChromeDinoEnv  # here: an actor of another env needs no browser driver

    env = ChromeDinoEnv(frame_skip=settings.frame_skip, n_actions=settings.n_actions,
                        max_steps=settings.max_steps or None, transport=settings.transport)
    try:
        env.browser  # launch now: a missing browser fails before anything is published
        play(settings, env, stop)
    finally:
        env.close()


def play(settings: ActorSettings, env, stop: threading.Event,
         policy_type: type[EpsilonGreedy] = EpsilonGreedy) -> None:
    """Play ``env`` (the Gymnasium API of ChromeDinoEnv) as the actor ``settings`` names,
    with a policy of ``policy_type``, until ``stop``: everything an actor says and hears."""
    tune_heap()
    actor_id = settings.id or f"{socket.gethostname()}-{os.getpid()}"
    keys = Keys(settings.run, shard_of(actor_id, settings.replay_shards))
    seed = settings.seed if settings.seed >= 0 else zlib.crc32(actor_id.encode()) % (2**31)
    policy = policy_type(settings.n_actions, settings.epsilon, np.random.default_rng(seed),
                         settings.dueling)
    with open_client(settings.router, credentials=settings.credentials,
                     shm_pool=settings.shm_mb << 20) as session:
        _play(settings, actor_id, keys, seed, env, policy, session, stop)


def _play(settings: ActorSettings, actor_id: str, keys: Keys, seed: int, env,
          policy: EpsilonGreedy, session: zenoh.Session, stop: threading.Event) -> None:
    follow_learner(session, keys, policy)
    rounds = EvalRounds()
    session.declare_subscriber(keys.evaluate(actor_id),
                               defended(EvalRequest, rounds.offer, policy.rejections))
    credit = InsertCredit(session, keys, actor_id)
    episodes_pub = reliable_publisher(session, keys.episodes(actor_id))
    evaluations_pub = reliable_publisher(session, keys.evaluations(actor_id))
    status_pub = status_publisher(session, keys.actor_status(actor_id))
    token = session.liveliness().declare_token(keys.alive("actor", actor_id))
    _fetch_latest(session, keys, policy)
    policy.refresh()
    log.info("actor %s up: run %s, replay shard %d of %d, %s weights v%d", actor_id,
             settings.run, keys.shard, settings.replay_shards, policy.arch, policy.version)

    chunks = ChunkStream(session, keys, actor_id, settings.chunk_steps, lambda: policy.version,
                         credit, stop, settings.unacked_mb << 20)
    env_steps = episodes = 0

    def status() -> bytes:
        return encode(ActorStatus(actor_id, chunks.incarnation, env_steps + rounds.steps, episodes,
                                  policy.version, policy.epsilon, policy.rejections.snapshot(),
                                  credit.waited_s, chunks.unsent(), len(chunks.unacked),
                                  chunks.unacked.dropped))

    def heartbeat() -> None:
        # Its own thread: the status goes on while the actor waits for the rate limiter.
        while not stop.wait(1.0):
            status_pub.put(status())
            release_free_memory()  # what a rejected payload left in the heap goes back

    beat = threading.Thread(target=heartbeat, name="status", daemon=True)
    beat.start()

    def episode_ended(info: dict, truncated: bool) -> None:
        nonlocal episodes
        episodes += 1
        episodes_pub.put(encode(Episode(actor_id, info["score"], info["steps"], truncated,
                                        info["speed"], info.get("crashed_into", ""))))
        chunks.flush()

    obs, info = env.reset(seed=seed)
    chunks.add(obs[-1], 1, 0, 0.0, 0, policy.epsilon)
    while not stop.is_set():
        request = rounds.take()
        if request is not None:
            # The episode under way ends here, as truncated, and training starts a new one
            # after the round, from a seed of its own (not the round's last).
            if info["steps"]:
                episode_ended(info, True)
            result = rounds.play(request, env, policy, chunks, stop)
            if result is None:
                break
            evaluations_pub.put(encode(result))
            log.info("actor %s: evaluation round %d with weights v%d: scores %s", actor_id,
                     result.round, result.policy_version, result.scores.tolist())
            obs, info = env.reset(seed=int(policy.rng.integers(2**31 - 1)))
            chunks.add(obs[-1], 1, 0, 0.0, 0, policy.epsilon)
            continue
        policy.refresh()
        epsilon = policy.epsilon
        action = policy.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        env_steps += 1
        if info.get("browser_restarted"):
            log.warning("actor %s: the browser was restarted; episode truncated", actor_id)
        else:
            chunks.add(obs[-1], 0, action, reward, int(terminated), epsilon)
        if terminated or truncated:
            episode_ended(info, bool(truncated))
            obs, info = env.reset()
            chunks.add(obs[-1], 1, 0, 0.0, 0, policy.epsilon)
    beat.join()
    chunks.close()
    status_pub.put(status())  # after the tail went: nothing unsent
    token.undeclare()
    log.info("actor %s stopping after %d steps, %d episodes, %.1f s waiting for the replay",
             actor_id, env_steps, episodes, credit.waited_s)

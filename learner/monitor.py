"""What the learner hears from the actors and the replay, kept for its log."""
from __future__ import annotations

import threading
from collections import deque

import zenoh

from proto.keys import Keys
from proto.messages import ActorStatus, Episode, ReplayStats
from proto.transport import Rejections, defended


class Monitor:
    """Cumulative counters of the fleet: actor statuses, episodes, replay stats, liveness."""

    def __init__(self) -> None:
        self.rejections = Rejections("learner")
        self.actor_status: dict[str, ActorStatus] = {}
        self.alive: set[str] = set()
        self.episodes = 0
        self.recent_scores: deque[int] = deque(maxlen=10)
        self.score_max = 0
        self.replay: ReplayStats | None = None
        self._lock = threading.Lock()

    def attach(self, session: zenoh.Session, keys: Keys) -> None:
        session.declare_subscriber(keys.all_actor_status,
                                   defended(ActorStatus, self._on_status, self.rejections))
        session.declare_subscriber(keys.all_episodes,
                                   defended(Episode, self._on_episode, self.rejections))
        session.declare_subscriber(keys.replay_stats,
                                   defended(ReplayStats, self._on_replay, self.rejections))
        session.liveliness().declare_subscriber(keys.all_alive("actor"), self._on_token,
                                                history=True)

    def _on_status(self, msg: ActorStatus, _where: str) -> None:
        with self._lock:
            self.actor_status[msg.actor] = msg

    def _on_episode(self, msg: Episode, _where: str) -> None:
        with self._lock:
            self.episodes += 1
            self.recent_scores.append(msg.score)
            self.score_max = max(self.score_max, msg.score)

    def _on_replay(self, msg: ReplayStats, _where: str) -> None:
        with self._lock:
            self.replay = msg

    def _on_token(self, sample: zenoh.Sample) -> None:
        actor = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(actor)
            else:
                self.alive.discard(actor)

    def env_steps(self) -> int:
        """Environment steps of all actors that ever reported (stopped ones included)."""
        with self._lock:
            return sum(s.env_steps for s in self.actor_status.values())

    def snapshot(self) -> dict:
        with self._lock:
            replay = self.replay
            scores = list(self.recent_scores)
            return {
                "env_steps": sum(s.env_steps for s in self.actor_status.values()),
                "transitions": replay.inserted if replay else 0,
                "replay_size": replay.size if replay else 0,
                "replay_lost_chunks": sum(a.get("lost", 0) for a in replay.actors.values()) if replay else 0,
                "episodes": self.episodes,
                "score_mean10": sum(scores) / len(scores) if scores else None,
                "score_max": self.score_max,
                "actors_alive": len(self.alive),
                "actor_policy_versions": {k: s.policy_version for k, s in self.actor_status.items()},
            }
